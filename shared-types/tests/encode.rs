//! postcard encoding of records and policies: round trips, torn and mutated bytes.

use proptest::prelude::*;
use shared_types::encode::{self, DecodeError};
use shared_types::{EpisodeEnd, EpisodeRecord, PolicyHeader, PolicyMsg, Zeroed};

fn record(steps: u32, dx: u32, du: u32, seed: u64) -> Box<EpisodeRecord> {
    let mut r = EpisodeRecord::new_boxed();
    r.episode_id = seed;
    r.policy_id = seed + 1;
    r.request_id = 3;
    r.horizon = steps;
    r.steps = steps;
    r.dx = dx;
    r.du = du;
    r.end = EpisodeEnd::Complete as u32;
    r.deadline_misses = 2;
    let mut v = seed as f64;
    for t in 0..steps as usize {
        for j in 0..dx as usize {
            v = (v * 1.3 + 0.7) % 17.0;
            r.x[t][j] = v - 8.0;
        }
        for j in 0..du as usize {
            r.u[t][j] = -(t as f64) * 0.5 + j as f64;
            r.eps[t][j] = 0.1 * j as f64 - 0.3;
        }
        r.stamp_ns[t] = 1_000_000 * t as u64 + seed;
    }
    r
}

#[test]
fn episode_round_trips_bit_exactly() {
    let r = record(100, 7, 2, 11);
    let mut buf = vec![0u8; encode::episode_encoded_max(100, 7, 2)];
    let n = encode::encode_episode(&r, &mut buf).unwrap().len();
    assert!(
        n < 100 * 8 * 12,
        "only the used rows are written: {n} bytes"
    );
    let mut back = EpisodeRecord::new_boxed();
    back.x[500][3] = 9.0; // stale data beyond steps must be cleared
    assert_eq!(encode::decode_episode(&buf[..n], &mut back), Ok(n));
    assert_eq!(*back, *r);
}

#[test]
fn policy_round_trips_bit_exactly() {
    let mut p = PolicyMsg::new_boxed();
    p.reset(PolicyHeader {
        token: 5,
        policy_id: 9,
        condition: 1,
        horizon: 50,
        dx: 12,
        du: 6,
        dt: 0.01,
    });
    for t in 0..50 {
        for i in 0..6 {
            p.set_noise_chol(t, i, i, 1.0 + i as f64);
            for j in 0..12 {
                p.set_feedback(t, i, j, (t * 7 + i * 3 + j) as f64 * 1e-3);
            }
        }
        p.x_hat[t][11] = -(t as f64);
    }
    let mut buf = vec![0u8; encode::policy_encoded_max(50, 12, 6)];
    let n = encode::encode_policy(&p, &mut buf).unwrap().len();
    let mut back = PolicyMsg::new_boxed();
    assert_eq!(encode::decode_policy(&buf[..n], &mut back), Ok(n));
    assert_eq!(*back, *p);
}

#[test]
fn torn_record_is_detected_at_every_cut() {
    let r = record(20, 4, 2, 1);
    let mut buf = vec![0u8; encode::episode_encoded_max(20, 4, 2)];
    let n = encode::encode_episode(&r, &mut buf).unwrap().len();
    let mut back = EpisodeRecord::new_boxed();
    for cut in 0..n {
        assert!(
            encode::decode_episode(&buf[..cut], &mut back).is_err(),
            "cut at {cut} of {n}"
        );
    }
}

#[test]
fn too_small_buffer_is_an_error() {
    let r = record(20, 4, 2, 1);
    let mut buf = vec![0u8; 100];
    assert!(encode::encode_episode(&r, &mut buf).is_err());
}

#[test]
fn oversized_dimensions_are_rejected_not_written() {
    let r = record(2, 4, 2, 1);
    let mut buf = vec![0u8; encode::episode_encoded_max(2, 4, 2)];
    let n = encode::encode_episode(&r, &mut buf).unwrap().len();
    // Byte 0 is the version; flip it.
    let mut bad = buf[..n].to_vec();
    bad[0] = 9;
    let mut back = EpisodeRecord::new_boxed();
    assert_eq!(
        encode::decode_episode(&bad, &mut back),
        Err(DecodeError::Version { got: 9 })
    );
}

/// The record's bytes, for a bit-for-bit comparison (NaN payloads and padding-free layout
/// included).
fn bytes_of(r: &EpisodeRecord) -> &[u8] {
    // SAFETY: `EpisodeRecord` is `#[repr(C)]` integers and floats without padding (its size is
    // pinned in the crate), so every byte is initialised.
    unsafe {
        std::slice::from_raw_parts(
            (r as *const EpisodeRecord).cast::<u8>(),
            size_of::<EpisodeRecord>(),
        )
    }
}

fn encoded(r: &EpisodeRecord) -> Vec<u8> {
    let mut buf = vec![0u8; encode::episode_encoded_max(r.steps(), r.dx(), r.du())];
    let n = encode::encode_episode(r, &mut buf).unwrap().len();
    buf.truncate(n);
    buf
}

#[test]
fn steps_beyond_the_horizon_are_refused_with_a_named_error() {
    // Two encodings that differ only in the horizon (20 and 19, one varint byte each) locate the
    // horizon's byte; a record of 20 steps then gets a horizon of 19.
    let mut a = record(19, 4, 2, 1);
    a.horizon = 20;
    let mut b = record(19, 4, 2, 1);
    b.horizon = 19;
    let (ea, eb) = (encoded(&a), encoded(&b));
    let at: Vec<usize> = (0..ea.len()).filter(|&i| ea[i] != eb[i]).collect();
    assert_eq!(at.len(), 1, "one byte holds the horizon");
    let mut bad = encoded(&record(20, 4, 2, 1));
    assert_eq!(bad[at[0]], 20);
    bad[at[0]] = 19;
    let mut back = EpisodeRecord::new_boxed();
    assert_eq!(
        encode::decode_episode(&bad, &mut back),
        Err(DecodeError::StepsBeyondHorizon {
            steps: 20,
            horizon: 19
        })
    );
    let e = encode::decode_episode(&bad, &mut back)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("steps") && e.contains("20") && e.contains("19"),
        "{e}"
    );
    // Nor is such a record ever written.
    let mut c = record(20, 4, 2, 1);
    c.horizon = 19;
    let mut buf = vec![0u8; encode::episode_encoded_max(20, 4, 2)];
    assert_eq!(
        encode::encode_episode(&c, &mut buf).unwrap_err(),
        encode::EncodeError::DimensionOutOfRange
    );
}

#[test]
fn a_failed_decode_leaves_the_record_bit_identical() {
    let good = encoded(&record(20, 4, 2, 1));
    // The caller's record holds another episode (more steps, other dimensions, a NaN payload).
    let mut before = record(50, 7, 3, 99);
    before.x[3][1] = f64::from_bits(0x7ff8_dead_beef_0001);
    let mut rec = EpisodeRecord::new_boxed();
    *rec = *before;
    let mut errors = 0;
    let mut check = |bytes: &[u8], what: &str| {
        if encode::decode_episode(bytes, &mut rec).is_err() {
            errors += 1;
            assert!(
                bytes_of(&rec) == bytes_of(&before),
                "{what}: the record was changed by a failed decode"
            );
        } else {
            *rec = *before;
        }
    };
    for cut in 0..good.len() {
        check(&good[..cut], &format!("cut at {cut}"));
    }
    for i in 0..good.len() {
        let mut bad = good.clone();
        bad[i] ^= 1 << (i % 8);
        check(&bad, &format!("bit {} of byte {i} flipped", i % 8));
    }
    assert!(errors > good.len(), "{errors} failed decodes");
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    #[test]
    fn random_bytes_never_panic_the_decoders(bytes in proptest::collection::vec(any::<u8>(), 0..2048)) {
        let mut r = EpisodeRecord::new_boxed();
        let _ = encode::decode_episode(&bytes, &mut r);
        let mut p = PolicyMsg::new_boxed();
        let _ = encode::decode_policy(&bytes, &mut p);
    }

    #[test]
    fn mutated_records_decode_or_fail_cleanly(
        steps in 1u32..30, dx in 1u32..32, du in 1u32..8, seed in 0u64..1000,
        flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..8),
    ) {
        let r = record(steps, dx, du, seed);
        let mut buf = vec![0u8; encode::episode_encoded_max(steps as usize, dx as usize, du as usize)];
        let n = encode::encode_episode(&r, &mut buf).unwrap().len();
        let mut bytes = buf[..n].to_vec();
        for (pos, val) in flips {
            let i = pos % bytes.len();
            bytes[i] ^= val | 1;
        }
        let mut back = EpisodeRecord::new_boxed();
        if let Ok(used) = encode::decode_episode(&bytes, &mut back) {
            prop_assert!(used <= bytes.len());
            prop_assert!(back.steps() <= shared_types::MAX_T && back.dx() <= 32 && back.du() <= 8);
        }
    }
}
