//! The bodies of the fuzz targets (feature `fuzz-bodies`, std only): one place for what each
//! target checks, run by the cargo-fuzz targets in `fuzz/` (libFuzzer, nightly flags, by hand) and
//! by the stable harness `tests/fuzz_targets.rs` (the committed corpus, then random and mutated
//! inputs for a bounded time, in CI).
//!
//! Each body takes arbitrary bytes and must end in an error or a value, never a panic; a panic
//! (an `assert!` here, or one inside the code under test) is the finding. Each target keeps its
//! large payloads between runs (they are megabytes: allocating them per input is most of the time).

use crate::encode::{
    decode_episode, decode_policy, encode_episode, encode_policy, episode_encoded_max,
    policy_encoded_max,
};
use crate::{EpisodeRecord, MAX_DU, MAX_DX, PolicyLimits, PolicyMsg, Zeroed};

/// The fuzz targets, by the names of `fuzz/fuzz_targets/*.rs` and of their corpus folders.
pub const TARGETS: [&str; 3] = ["policy_decode", "episode_decode", "policy_image"];

/// What a receiver does with a policy: validate it against limits taken from the policy itself (so
/// the dimension checks pass and the deeper checks run), and if it is accepted, evaluate the
/// control law at the first, a middle, the last and an out-of-range step. Returns whether it was
/// accepted.
pub fn receive(p: &PolicyMsg, max_gain: f64) -> bool {
    let limits = PolicyLimits::shape_only(p.token, p.dx, p.du, max_gain);
    let accepted = p.validate(&limits, None).is_ok();
    if accepted {
        let (x, eps) = ([0.5; MAX_DX], [0.1; MAX_DU]);
        let mut u = [0.0; MAX_DU];
        for t in [0, p.steps() / 2, p.steps(), usize::MAX] {
            p.control(t, &x, &eps, &mut u);
        }
    }
    accepted
}

/// `policy_decode`: bytes → [`decode_policy`]; on success [`receive`], and re-encoding gives an
/// equal policy, bit for bit.
pub struct PolicyDecode {
    p: Box<PolicyMsg>,
    back: Box<PolicyMsg>,
}

impl Default for PolicyDecode {
    fn default() -> Self {
        Self {
            p: PolicyMsg::new_boxed(),
            back: PolicyMsg::new_boxed(),
        }
    }
}

impl PolicyDecode {
    /// One input.
    pub fn run(&mut self, data: &[u8]) {
        let (p, back) = (&mut *self.p, &mut *self.back);
        let Ok(used) = decode_policy(data, p) else {
            return;
        };
        assert!(used <= data.len());
        let _ = receive(p, 1e6);
        let mut buf = vec![0u8; policy_encoded_max(p.steps(), p.dx as usize, p.du as usize)];
        let n = encode_policy(p, &mut buf)
            .expect("a decoded policy re-encodes")
            .len();
        assert_eq!(decode_policy(&buf[..n], back), Ok(n));
        // Bit-exact (NaN payloads included): the decoded copy encodes to the same bytes.
        let mut again = vec![0u8; buf.len()];
        let m = encode_policy(back, &mut again).expect("re-encodes").len();
        assert_eq!(&again[..m], &buf[..n]);
    }
}

/// `episode_decode`: bytes → [`decode_episode`]; on success `is_clean`, and re-encoding gives an
/// equal record, bit for bit; on an error the record is left as it was.
pub struct EpisodeDecode {
    r: Box<EpisodeRecord>,
    back: Box<EpisodeRecord>,
}

impl Default for EpisodeDecode {
    fn default() -> Self {
        Self {
            r: EpisodeRecord::new_boxed(),
            back: EpisodeRecord::new_boxed(),
        }
    }
}

impl EpisodeDecode {
    /// One input.
    pub fn run(&mut self, data: &[u8]) {
        let (r, back) = (&mut *self.r, &mut *self.back);
        let Ok(used) = decode_episode(data, r) else {
            return;
        };
        assert!(used <= data.len());
        assert!(r.steps <= r.horizon, "a decoded record has steps ≤ horizon");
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
        // A failed decode leaves the record as it was: the cut bytes change nothing in `back`.
        if n > 0 {
            let (steps, end, row) = (back.steps, back.end, back.x[0]);
            assert!(decode_episode(&buf[..n - 1], back).is_err());
            assert_eq!(
                (back.steps, back.end, back.x[0].map(f64::to_bits)),
                (steps, end, row.map(f64::to_bits))
            );
        }
    }
}

/// `policy_image`: an arbitrary byte image of the policy payload as it lies in shared memory (what
/// a buggy or hostile publisher could put there; the input at the start, then repeated, so a
/// short input still fills the used rows of a large policy): [`receive`] with unbounded gains.
pub struct PolicyImage {
    p: Box<PolicyMsg>,
}

impl Default for PolicyImage {
    fn default() -> Self {
        Self {
            p: PolicyMsg::new_boxed(),
        }
    }
}

impl PolicyImage {
    /// One input.
    pub fn run(&mut self, data: &[u8]) {
        if data.is_empty() {
            return;
        }
        let p = &mut *self.p;
        let size = size_of::<PolicyMsg>();
        // SAFETY: the slice covers exactly the payload, which is `#[repr(C)]` integers and floats
        // only, so every byte pattern written through it is a valid value.
        let bytes =
            unsafe { core::slice::from_raw_parts_mut((p as *mut PolicyMsg).cast::<u8>(), size) };
        for chunk in bytes.chunks_mut(data.len()) {
            chunk.copy_from_slice(&data[..chunk.len()]);
        }
        let _ = receive(p, f64::MAX);
    }
}
