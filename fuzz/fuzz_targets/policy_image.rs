//! An arbitrary byte image of the policy payload as it lies in shared memory (what a buggy or
//! hostile publisher could put there): validation rejects it or accepts it, never panics, and the
//! control law of an accepted one never panics either.
#![no_main]

use std::cell::RefCell;

use libfuzzer_sys::fuzz_target;
use shared_types::{PolicyMsg, Zeroed};

mod receive;

thread_local! {
    // One 3 MB payload for every run (allocating and zeroing it per run is most of the time).
    static POLICY: RefCell<Box<PolicyMsg>> = RefCell::new(PolicyMsg::new_boxed());
}

fuzz_target!(|data: &[u8]| {
    if data.is_empty() {
        return;
    }
    POLICY.with_borrow_mut(|p| {
        let size = size_of::<PolicyMsg>();
        // SAFETY: the slice covers exactly the payload, which is `#[repr(C)]` integers and floats
        // only, so every byte pattern written through it is a valid value.
        let bytes = unsafe {
            std::slice::from_raw_parts_mut((&mut **p as *mut PolicyMsg).cast::<u8>(), size)
        };
        // The input at the start (the header), then repeated: a short input still fills the used
        // rows of a large policy.
        for chunk in bytes.chunks_mut(data.len()) {
            chunk.copy_from_slice(&data[..chunk.len()]);
        }
        receive::receive(p, f64::MAX);
    });
});
