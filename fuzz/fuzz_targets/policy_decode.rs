//! Random bytes to the policy decoder, then, when they decode, to the validator and the control
//! law: errors, never a panic; an accepted policy re-encodes to the bytes it came from. The body is
//! `shared_types::fuzz_bodies::PolicyDecode` (the stable harness in CI runs the same).
#![no_main]

use std::cell::RefCell;

use libfuzzer_sys::fuzz_target;
use shared_types::fuzz_bodies::PolicyDecode;

thread_local! {
    static BODY: RefCell<PolicyDecode> = RefCell::new(PolicyDecode::default());
}

fuzz_target!(|data: &[u8]| BODY.with_borrow_mut(|b| b.run(data)));
