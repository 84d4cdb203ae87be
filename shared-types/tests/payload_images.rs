//! Arbitrary byte images of the link payloads (what a buggy or hostile publisher could leave in
//! shared memory), and mutated valid ones: every check and accessor the receivers run on them
//! gives a verdict, never a panic, and what it accepts is within bounds.

use proptest::prelude::*;
use shared_types::encode;
use shared_types::{
    ControlKind, ControlRequest, ControllerMode, EpisodeRecord, MAX_DU, MAX_DX, MAX_T,
    PolicyHeader, PolicyLimits, PolicyMsg, PolicyRejected, StatusMsg, Zeroed,
};

/// Fills `v`'s bytes with `bytes` repeated (a short pattern still reaches every field).
fn image<T: Zeroed>(bytes: &[u8]) -> Box<T> {
    let mut v = T::new_boxed();
    if bytes.is_empty() {
        return v;
    }
    let dst = (&mut *v as *mut T).cast::<u8>();
    for i in 0..size_of::<T>() {
        // SAFETY: `i < size_of::<T>()`; the payloads are `#[repr(C)]` integers and floats only,
        // so every byte pattern is a valid value (the premise of zero-copy shared memory).
        unsafe { dst.add(i).write(bytes[i % bytes.len()]) };
    }
    v
}

/// Overwrites bytes of `v` at `flips` (offset modulo `len` bytes from the start).
fn flip<T>(v: &mut T, len: usize, flips: &[(usize, u8)]) {
    let dst = (v as *mut T).cast::<u8>();
    for &(pos, val) in flips {
        let i = pos % len.min(size_of::<T>());
        // SAFETY: in bounds (above); any byte pattern is a valid value (see `image`).
        unsafe { *dst.add(i) ^= val | 1 };
    }
}

fn limits(p: &PolicyMsg) -> PolicyLimits {
    PolicyLimits {
        token: p.token,
        dx: p.dx,
        du: p.du,
        horizon: None,
        dt_ns: None,
        max_feedback: 1e3,
        max_feedforward: 1e3,
        ..PolicyLimits::shape_only(0, 0, 0, 0.0)
    }
}

fn valid_policy(horizon: u32, dx: u32, du: u32) -> Box<PolicyMsg> {
    let mut p = PolicyMsg::new_boxed();
    p.reset(PolicyHeader {
        token: 7,
        policy_id: 3,
        condition: 0,
        horizon,
        dx,
        du,
        dt: 0.05,
    });
    for t in 0..horizon as usize {
        for i in 0..du as usize {
            p.set_noise_chol(t, i, i, 0.5);
            for j in 0..dx as usize {
                p.set_feedback(t, i, j, 0.01 * (i + j) as f64);
            }
        }
    }
    p
}

/// What a receiver does with a policy: validate it, and if accepted, run the control law.
fn receive(p: &PolicyMsg) -> Result<(), PolicyRejected> {
    p.validate(&limits(p), Some(1))?;
    assert!(p.dx as usize <= MAX_DX && p.du as usize <= MAX_DU && p.steps() <= MAX_T);
    let (x, eps) = ([0.25; MAX_DX], [0.5; MAX_DU]);
    let mut u = [0.0; MAX_DU];
    for t in [0, p.steps() / 2, p.steps(), usize::MAX] {
        p.control(t, &x, &eps, &mut u);
    }
    Ok(())
}

#[test]
fn the_valid_policy_of_these_tests_is_accepted() {
    assert_eq!(receive(&valid_policy(20, 6, 2)), Ok(()));
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    #[test]
    fn an_arbitrary_policy_image_is_judged_without_panic(
        bytes in proptest::collection::vec(any::<u8>(), 1..512),
    ) {
        let p: Box<PolicyMsg> = image(&bytes);
        if let Err(e) = receive(&p) {
            // The reason travels on the status service and must decode back to itself.
            let (code, a, b) = e.to_wire();
            prop_assert_eq!(PolicyRejected::from_wire(code, a, b), Some(e));
            prop_assert!(!e.to_string().is_empty());
        }
    }

    #[test]
    fn a_mutated_valid_policy_is_judged_without_panic(
        horizon in 1u32..40, dx in 1u32..=32, du in 1u32..=8,
        flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..16),
    ) {
        let mut p = valid_policy(horizon, dx, du);
        // The header and the first rows, where a torn write or a stray pointer would land.
        flip(&mut *p, 64 * 1024, &flips);
        let _ = receive(&p);
    }

    #[test]
    fn an_arbitrary_episode_image_has_bounded_accessors_and_encodes_or_is_refused(
        bytes in proptest::collection::vec(any::<u8>(), 1..512),
    ) {
        let r: Box<EpisodeRecord> = image(&bytes);
        prop_assert!(r.steps() <= MAX_T && r.dx() <= MAX_DX && r.du() <= MAX_DU);
        let _ = r.is_clean();
        let mut buf = vec![0u8; encode::episode_encoded_max(r.steps(), r.dx(), r.du())];
        match encode::encode_episode(&r, &mut buf) {
            Ok(out) => {
                let n = out.len();
                let mut back = EpisodeRecord::new_boxed();
                // A header with an unknown end code is refused on the way back in.
                if let Ok(m) = encode::decode_episode(&buf[..n], &mut back) {
                    prop_assert_eq!(m, n);
                    prop_assert_eq!((back.episode_id, back.steps, back.dx), (r.episode_id, r.steps, r.dx));
                }
            }
            Err(e) => prop_assert_eq!(e, encode::EncodeError::DimensionOutOfRange),
        }
    }

    #[test]
    fn arbitrary_request_and_status_images_decode_their_codes_or_refuse_them(
        bytes in proptest::collection::vec(any::<u8>(), 1..256),
    ) {
        let r: Box<ControlRequest> = image(&bytes);
        if let Some(k) = ControlKind::from_u32(r.kind) {
            prop_assert_eq!(k as u32, r.kind);
        }
        let s: Box<StatusMsg> = image(&bytes);
        if let Some(m) = ControllerMode::from_u32(s.mode) {
            prop_assert_eq!(m as u32, s.mode);
        }
        if let Some(e) = s.last_reject() {
            prop_assert_eq!(e.code(), s.last_reject_code);
            prop_assert!(!e.to_string().is_empty());
        }
    }

    #[test]
    fn an_arbitrary_policy_image_encodes_or_is_refused_and_decodes_back(
        bytes in proptest::collection::vec(any::<u8>(), 1..256),
    ) {
        let mut p: Box<PolicyMsg> = image(&bytes);
        // Keep the dimensions small enough to encode quickly, as a publisher would send.
        p.horizon %= 64;
        let mut buf = vec![0u8; encode::policy_encoded_max(p.steps(), (p.dx as usize).min(MAX_DX), (p.du as usize).min(MAX_DU))];
        if let Ok(out) = encode::encode_policy(&p, &mut buf) {
            let n = out.len();
            let mut back = PolicyMsg::new_boxed();
            prop_assert_eq!(encode::decode_policy(&buf[..n], &mut back), Ok(n));
            let _ = receive(&back);
        }
    }
}
