//! An arbitrary byte image of the policy payload as it lies in shared memory (what a buggy or
//! hostile publisher could put there): validation rejects it or accepts it, never panics, and the
//! control law of an accepted one never panics either. The body is
//! `shared_types::fuzz_bodies::PolicyImage` (the stable harness in CI runs the same).
#![no_main]

use std::cell::RefCell;

use libfuzzer_sys::fuzz_target;
use shared_types::fuzz_bodies::PolicyImage;

thread_local! {
    static BODY: RefCell<PolicyImage> = RefCell::new(PolicyImage::default());
}

fuzz_target!(|data: &[u8]| BODY.with_borrow_mut(|b| b.run(data)));
