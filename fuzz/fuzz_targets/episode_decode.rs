//! Random bytes to the episode-record decoder (the dataset's frame payloads): errors, never a
//! panic; a record that decodes re-encodes to an equal record.
#![no_main]

use std::cell::RefCell;

use libfuzzer_sys::fuzz_target;
use shared_types::encode::{decode_episode, encode_episode, episode_encoded_max};
use shared_types::{EpisodeRecord, Zeroed};

thread_local! {
    // The decoded record and its round trip (allocated once, not per run).
    static BUFFERS: RefCell<(Box<EpisodeRecord>, Box<EpisodeRecord>)> =
        RefCell::new((EpisodeRecord::new_boxed(), EpisodeRecord::new_boxed()));
}

fuzz_target!(|data: &[u8]| BUFFERS.with_borrow_mut(|(r, back)| {
    let Ok(used) = decode_episode(data, r) else {
        return;
    };
    assert!(used <= data.len());
    let _ = r.is_clean();
    let mut buf = vec![0u8; episode_encoded_max(r.steps(), r.dx(), r.du())];
    let n = encode_episode(r, &mut buf)
        .expect("a decoded record re-encodes")
        .len();
    assert_eq!(decode_episode(&buf[..n], back), Ok(n));
    // Bit-exact (NaN payloads included): the decoded copy encodes to the same bytes.
    let mut again = vec![0u8; buf.len()];
    let m = encode_episode(back, &mut again).expect("re-encodes").len();
    assert_eq!(&again[..m], &buf[..n]);
}));
