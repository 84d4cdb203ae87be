//! Random bytes to the episode-record decoder (the dataset's frame payloads): errors, never a
//! panic; a record that decodes re-encodes to an equal record. The body is
//! `shared_types::fuzz_bodies::EpisodeDecode` (the stable harness in CI runs the same).
#![no_main]

use std::cell::RefCell;

use libfuzzer_sys::fuzz_target;
use shared_types::fuzz_bodies::EpisodeDecode;

thread_local! {
    static BODY: RefCell<EpisodeDecode> = RefCell::new(EpisodeDecode::default());
}

fuzz_target!(|data: &[u8]| BODY.with_borrow_mut(|b| b.run(data)));
