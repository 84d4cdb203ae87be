//! The call log: one JSON line per call received, written with one `write` before the call
//! returns (no buffer), so a test can prove what reached "the arm" even if the caller is killed.

use std::fmt::Write as _;
use std::fs::File;
use std::io::Write as _;
use std::path::Path;

/// An argument of a call, as logged.
#[derive(Debug, Clone, Default)]
pub struct Args {
    /// The first `joints` floats of an array argument (in or out).
    pub values: Option<Vec<f32>>,
    /// An int or float argument.
    pub arg: Option<f64>,
    /// A firmware event.
    pub event: Option<&'static str>,
}

/// The open log (or none).
#[derive(Debug, Default)]
pub struct CallLog {
    file: Option<File>,
}

/// CLOCK_MONOTONIC [ns].
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    (ts.tv_sec as u64).saturating_mul(1_000_000_000) + ts.tv_nsec as u64
}

fn push_f32(s: &mut String, v: f32) {
    if v.is_finite() {
        let _ = write!(s, "{v}");
    } else if v.is_nan() {
        s.push_str("\"NaN\"");
    } else if v > 0.0 {
        s.push_str("\"inf\"");
    } else {
        s.push_str("\"-inf\"");
    }
}

impl CallLog {
    /// No log.
    pub const fn none() -> CallLog {
        CallLog { file: None }
    }

    /// Appends to `path` (created if missing).
    pub fn open(path: &Path) -> std::io::Result<CallLog> {
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)?;
        Ok(CallLog { file: Some(file) })
    }

    /// Whether a file is open.
    pub fn is_open(&self) -> bool {
        self.file.is_some()
    }

    /// Writes one line (errors writing the log are ignored: the call itself goes on).
    #[allow(clippy::too_many_arguments)]
    pub fn write(&mut self, seq: u64, period: u64, call: &str, ret: i32, mode: &str, args: &Args) {
        let Some(file) = &mut self.file else {
            return;
        };
        let mut s = String::with_capacity(160);
        let _ = write!(
            s,
            "{{\"seq\":{seq},\"period\":{period},\"t_ns\":{},\"call\":\"{call}\",\"ret\":{ret},\"mode\":\"{mode}\"",
            monotonic_ns()
        );
        if let Some(e) = args.event {
            let _ = write!(s, ",\"event\":\"{e}\"");
        }
        if let Some(a) = args.arg {
            s.push_str(",\"arg\":");
            if a.is_finite() {
                let _ = write!(s, "{a}");
            } else {
                push_f32(&mut s, a as f32);
            }
        }
        if let Some(v) = &args.values {
            s.push_str(",\"values\":[");
            for (i, x) in v.iter().enumerate() {
                if i > 0 {
                    s.push(',');
                }
                push_f32(&mut s, *x);
            }
            s.push(']');
        }
        s.push_str("}\n");
        let _ = file.write_all(s.as_bytes());
    }
}
