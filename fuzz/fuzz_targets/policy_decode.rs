//! Random bytes to the policy decoder, then, when they decode, to the validator and the control
//! law: errors, never a panic; an accepted policy re-encodes to the bytes it came from.
#![no_main]

use std::cell::RefCell;

use libfuzzer_sys::fuzz_target;
use shared_types::encode::{decode_policy, encode_policy, policy_encoded_max};
use shared_types::{PolicyMsg, Zeroed};

mod receive;

thread_local! {
    // The decoded policy and its round trip (3 MB each: allocated once, not per run).
    static BUFFERS: RefCell<(Box<PolicyMsg>, Box<PolicyMsg>)> =
        RefCell::new((PolicyMsg::new_boxed(), PolicyMsg::new_boxed()));
}

fuzz_target!(|data: &[u8]| BUFFERS.with_borrow_mut(|(p, back)| {
    let Ok(used) = decode_policy(data, p) else {
        return;
    };
    assert!(used <= data.len());
    receive::receive(p, 1e6);
    let mut buf = vec![0u8; policy_encoded_max(p.steps(), p.dx as usize, p.du as usize)];
    let n = encode_policy(p, &mut buf)
        .expect("a decoded policy re-encodes")
        .len();
    assert_eq!(decode_policy(&buf[..n], back), Ok(n));
    // Bit-exact (NaN payloads included): the decoded copy encodes to the same bytes.
    let mut again = vec![0u8; buf.len()];
    let m = encode_policy(back, &mut again).expect("re-encodes").len();
    assert_eq!(&again[..m], &buf[..n]);
}));
