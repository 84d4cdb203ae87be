//! postcard encoding of everything that goes to disk, allocation-free and in place.
//!
//! The large payloads ([`EpisodeRecord`], [`PolicyMsg`]) are written with only their used rows, so
//! a 100-step 7-state episode takes a few kB, not 400 kB. The format is exactly postcard's encoding
//! of `(Header, [Row])`, with a sequence length before the rows and before each row's vectors; it
//! is written and read piece by piece so that decoding fills an existing record in place (the
//! structs are megabytes: too large to return by value on a small stack).
//!
//! Decoding checks every length against the bounds and the header before it writes, so random or
//! mutated bytes give a [`DecodeError`], never a panic or an out-of-bounds write.

use core::fmt;

use serde::{Deserialize, Serialize};

use crate::{EpisodeRecord, MAX_DU, MAX_DX, MAX_T, PolicyMsg};

/// Format version written first in every encoded record.
pub const FORMAT_VERSION: u8 = 1;

/// Encoding failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EncodeError {
    /// The output buffer is too small; `needed` bytes is an upper bound.
    BufferTooSmall {
        /// An upper bound of the bytes needed.
        needed: usize,
    },
    /// The record's own dimensions exceed the bounds, or its steps its horizon (it was never
    /// valid).
    DimensionOutOfRange,
}

impl fmt::Display for EncodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::BufferTooSmall { needed } => {
                write!(f, "output buffer too small (needs up to {needed} bytes)")
            }
            Self::DimensionOutOfRange => f.write_str("record dimensions exceed the bounds"),
        }
    }
}
impl core::error::Error for EncodeError {}

/// Decoding failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DecodeError {
    /// The bytes end early (a torn write).
    Truncated,
    /// Unknown format version.
    Version {
        /// The byte found.
        got: u8,
    },
    /// A field is malformed (bad varint, bad enum value).
    Malformed {
        /// Which field.
        field: &'static str,
    },
    /// The record claims more recorded steps than its horizon.
    StepsBeyondHorizon {
        /// The steps found.
        steps: u32,
        /// The horizon found.
        horizon: u32,
    },
    /// A dimension or length exceeds the bounds or disagrees with the header.
    Length {
        /// Which field.
        field: &'static str,
        /// The length found.
        got: usize,
        /// The length allowed or expected.
        expected: usize,
    },
}

impl fmt::Display for DecodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Truncated => f.write_str("truncated record"),
            Self::Version { got } => write!(
                f,
                "unknown format version {got} (expected {FORMAT_VERSION})"
            ),
            Self::Malformed { field } => write!(f, "malformed field `{field}`"),
            Self::StepsBeyondHorizon { steps, horizon } => {
                write!(
                    f,
                    "field `steps`: {steps} steps beyond the horizon of {horizon}"
                )
            }
            Self::Length {
                field,
                got,
                expected,
            } => {
                write!(
                    f,
                    "field `{field}`: length {got}, expected at most / exactly {expected}"
                )
            }
        }
    }
}
impl core::error::Error for DecodeError {}

#[derive(Serialize, Deserialize)]
struct EpisodeHead {
    version: u8,
    episode_id: u64,
    policy_id: u64,
    request_id: u64,
    start_ns: u64,
    noise_seed: u64,
    condition: u32,
    horizon: u32,
    steps: u32,
    dx: u32,
    du: u32,
    end: u32,
    deadline_misses: u32,
    safety_events: u32,
    clamp_events: u32,
    limit_events: u32,
}

#[derive(Serialize, Deserialize)]
struct PolicyHead {
    version: u8,
    token: u64,
    policy_id: u64,
    created_ns: u64,
    dt: f64,
    condition: u32,
    horizon: u32,
    dx: u32,
    du: u32,
}

struct Writer<'a> {
    buf: &'a mut [u8],
    pos: usize,
}

impl Writer<'_> {
    fn put<T: Serialize>(&mut self, v: &T, needed: usize) -> Result<(), EncodeError> {
        let rest = self
            .buf
            .get_mut(self.pos..)
            .ok_or(EncodeError::BufferTooSmall { needed })?;
        let n = postcard::to_slice(v, rest)
            .map_err(|_| EncodeError::BufferTooSmall { needed })?
            .len();
        self.pos += n;
        Ok(())
    }
    fn put_vec(&mut self, v: &[f64], needed: usize) -> Result<(), EncodeError> {
        self.put(&v.len(), needed)?;
        for x in v {
            self.put(x, needed)?;
        }
        Ok(())
    }
}

#[derive(Clone, Copy)]
struct Reader<'a> {
    buf: &'a [u8],
    start: usize,
}

impl<'a> Reader<'a> {
    fn take<T: Deserialize<'a>>(&mut self, field: &'static str) -> Result<T, DecodeError> {
        if self.buf.is_empty() {
            return Err(DecodeError::Truncated);
        }
        match postcard::take_from_bytes::<T>(self.buf) {
            Ok((v, rest)) => {
                self.buf = rest;
                Ok(v)
            }
            Err(postcard::Error::DeserializeUnexpectedEnd) => Err(DecodeError::Truncated),
            Err(_) => Err(DecodeError::Malformed { field }),
        }
    }
    fn take_len(&mut self, field: &'static str, exactly: usize) -> Result<(), DecodeError> {
        let n: usize = self.take(field)?;
        if n != exactly {
            return Err(DecodeError::Length {
                field,
                got: n,
                expected: exactly,
            });
        }
        Ok(())
    }
    fn take_vec(&mut self, field: &'static str, out: &mut [f64]) -> Result<(), DecodeError> {
        self.take_len(field, out.len())?;
        for v in out.iter_mut() {
            *v = self.take(field)?;
        }
        Ok(())
    }
    /// Checks a vector of `n` values without storing it.
    fn skip_vec(&mut self, field: &'static str, n: usize) -> Result<(), DecodeError> {
        self.take_len(field, n)?;
        for _ in 0..n {
            let _: f64 = self.take(field)?;
        }
        Ok(())
    }
    fn consumed(&self, total: usize) -> usize {
        total - self.buf.len() - self.start
    }
}

fn check_dim(field: &'static str, got: u32, max: usize) -> Result<usize, DecodeError> {
    let g = got as usize;
    if g > max {
        Err(DecodeError::Length {
            field,
            got: g,
            expected: max,
        })
    } else {
        Ok(g)
    }
}

/// Upper bound of the encoded size of an episode record with these dimensions.
pub fn episode_encoded_max(steps: usize, dx: usize, du: usize) -> usize {
    // Header ≤ 1 + 5·10 + 10·5 bytes; each f64 is 8 bytes; each length ≤ 10; stamps ≤ 10.
    101 + 10 + steps * (3 * 10 + 8 * (dx + 2 * du) + 10)
}

/// Encodes an episode record (used rows only) into `buf`; returns the bytes written.
pub fn encode_episode<'b>(
    rec: &EpisodeRecord,
    buf: &'b mut [u8],
) -> Result<&'b mut [u8], EncodeError> {
    if rec.steps as usize > MAX_T
        || rec.horizon as usize > MAX_T
        || rec.steps > rec.horizon
        || rec.dx as usize > MAX_DX
        || rec.du as usize > MAX_DU
    {
        return Err(EncodeError::DimensionOutOfRange);
    }
    let (steps, dx, du) = (rec.steps(), rec.dx(), rec.du());
    let needed = episode_encoded_max(steps, dx, du);
    let head = EpisodeHead {
        version: FORMAT_VERSION,
        episode_id: rec.episode_id,
        policy_id: rec.policy_id,
        request_id: rec.request_id,
        start_ns: rec.start_ns,
        noise_seed: rec.noise_seed,
        condition: rec.condition,
        horizon: rec.horizon,
        steps: rec.steps,
        dx: rec.dx,
        du: rec.du,
        end: rec.end,
        deadline_misses: rec.deadline_misses,
        safety_events: rec.safety_events,
        clamp_events: rec.clamp_events,
        limit_events: rec.limit_events,
    };
    let mut w = Writer { buf, pos: 0 };
    w.put(&head, needed)?;
    w.put(&steps, needed)?;
    for t in 0..steps {
        w.put_vec(&rec.x[t][..dx], needed)?;
        w.put_vec(&rec.u[t][..du], needed)?;
        w.put_vec(&rec.eps[t][..du], needed)?;
        w.put(&rec.stamp_ns[t], needed)?;
    }
    let n = w.pos;
    Ok(&mut w.buf[..n])
}

/// Decodes an episode record into `rec` (rows beyond `steps` are zeroed); returns the bytes used.
///
/// Everything is checked before anything is written: on an error `rec` is left exactly as it was.
/// The rows are read twice (a checking pass, then a writing pass), so no second record (0.4 MB)
/// is needed on the stack or the heap.
pub fn decode_episode(bytes: &[u8], rec: &mut EpisodeRecord) -> Result<usize, DecodeError> {
    let mut r = Reader {
        buf: bytes,
        start: 0,
    };
    let head: EpisodeHead = r.take("header")?;
    if head.version != FORMAT_VERSION {
        return Err(DecodeError::Version { got: head.version });
    }
    let steps = check_dim("steps", head.steps, MAX_T)?;
    check_dim("horizon", head.horizon, MAX_T)?;
    if head.steps > head.horizon {
        return Err(DecodeError::StepsBeyondHorizon {
            steps: head.steps,
            horizon: head.horizon,
        });
    }
    let dx = check_dim("dx", head.dx, MAX_DX)?;
    let du = check_dim("du", head.du, MAX_DU)?;
    if crate::EpisodeEnd::from_u32(head.end).is_none() {
        return Err(DecodeError::Malformed { field: "end" });
    }
    r.take_len("rows", steps)?;
    // The checking pass: every row's lengths and values, nothing stored.
    let rows = r;
    for _ in 0..steps {
        r.skip_vec("x", dx)?;
        r.skip_vec("u", du)?;
        r.skip_vec("eps", du)?;
        let _: u64 = r.take("stamp_ns")?;
    }
    let used = r.consumed(bytes.len());
    // The writing pass over the same bytes, which the checking pass accepted.
    let mut r = rows;
    rec.episode_id = head.episode_id;
    rec.policy_id = head.policy_id;
    rec.request_id = head.request_id;
    rec.start_ns = head.start_ns;
    rec.noise_seed = head.noise_seed;
    rec.condition = head.condition;
    rec.horizon = head.horizon;
    rec.steps = head.steps;
    rec.dx = head.dx;
    rec.du = head.du;
    rec.end = head.end;
    rec.deadline_misses = head.deadline_misses;
    rec.safety_events = head.safety_events;
    rec.clamp_events = head.clamp_events;
    rec.limit_events = head.limit_events;
    for t in 0..MAX_T {
        if t < steps {
            r.take_vec("x", &mut rec.x[t][..dx])?;
            r.take_vec("u", &mut rec.u[t][..du])?;
            r.take_vec("eps", &mut rec.eps[t][..du])?;
            rec.stamp_ns[t] = r.take("stamp_ns")?;
            rec.x[t][dx..].fill(0.0);
            rec.u[t][du..].fill(0.0);
            rec.eps[t][du..].fill(0.0);
        } else {
            rec.x[t].fill(0.0);
            rec.u[t].fill(0.0);
            rec.eps[t].fill(0.0);
            rec.stamp_ns[t] = 0;
        }
    }
    Ok(used)
}

/// Upper bound of the encoded size of a policy with these dimensions.
pub fn policy_encoded_max(horizon: usize, dx: usize, du: usize) -> usize {
    70 + 10 + horizon * (5 * 10 + 8 * (du * dx + du + dx + du + du * du))
}

/// Encodes a policy (used rows only) into `buf`; returns the bytes written.
pub fn encode_policy<'b>(p: &PolicyMsg, buf: &'b mut [u8]) -> Result<&'b mut [u8], EncodeError> {
    if p.horizon as usize > MAX_T || p.dx as usize > MAX_DX || p.du as usize > MAX_DU {
        return Err(EncodeError::DimensionOutOfRange);
    }
    let (t_n, dx, du) = (p.horizon as usize, p.dx as usize, p.du as usize);
    let needed = policy_encoded_max(t_n, dx, du);
    let head = PolicyHead {
        version: FORMAT_VERSION,
        token: p.token,
        policy_id: p.policy_id,
        created_ns: p.created_ns,
        dt: p.dt,
        condition: p.condition,
        horizon: p.horizon,
        dx: p.dx,
        du: p.du,
    };
    let mut w = Writer { buf, pos: 0 };
    w.put(&head, needed)?;
    w.put(&t_n, needed)?;
    for t in 0..t_n {
        w.put_vec(&p.feedback[t][..du * dx], needed)?;
        w.put_vec(&p.feedforward[t][..du], needed)?;
        w.put_vec(&p.x_hat[t][..dx], needed)?;
        w.put_vec(&p.u_hat[t][..du], needed)?;
        w.put_vec(&p.noise_chol[t][..du * du], needed)?;
    }
    let n = w.pos;
    Ok(&mut w.buf[..n])
}

/// Decodes a policy into `p` (unused entries zeroed); returns the bytes used. The result is not
/// validated: call [`PolicyMsg::validate`].
pub fn decode_policy(bytes: &[u8], p: &mut PolicyMsg) -> Result<usize, DecodeError> {
    let mut r = Reader {
        buf: bytes,
        start: 0,
    };
    let head: PolicyHead = r.take("header")?;
    if head.version != FORMAT_VERSION {
        return Err(DecodeError::Version { got: head.version });
    }
    let t_n = check_dim("horizon", head.horizon, MAX_T)?;
    let dx = check_dim("dx", head.dx, MAX_DX)?;
    let du = check_dim("du", head.du, MAX_DU)?;
    r.take_len("rows", t_n)?;
    p.reset(crate::PolicyHeader {
        token: head.token,
        policy_id: head.policy_id,
        condition: head.condition,
        horizon: head.horizon,
        dx: head.dx,
        du: head.du,
        dt: head.dt,
    });
    p.created_ns = head.created_ns;
    for t in 0..t_n {
        r.take_vec("feedback", &mut p.feedback[t][..du * dx])?;
        r.take_vec("feedforward", &mut p.feedforward[t][..du])?;
        r.take_vec("x_hat", &mut p.x_hat[t][..dx])?;
        r.take_vec("u_hat", &mut p.u_hat[t][..du])?;
        r.take_vec("noise_chol", &mut p.noise_chol[t][..du * du])?;
    }
    Ok(r.consumed(bytes.len()))
}
