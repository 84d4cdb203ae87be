//! Comparing two run directories of `learner demo`, bit for bit: the first difference, in the
//! order the run made it, or "identical".
//!
//! A lockstep run (`learner demo --clock sim`) is fixed by its seed, so two runs of one seed, or a
//! run and its `learner replay`, must store the same bits. What is compared:
//!
//! - `episodes.dat`: every episode record, frame by frame — its header fields, then per step the
//!   stamp, `x`, `u` and `eps` (the exploration noise);
//! - every file under `policies/`: decoded, so a difference names the step and the field (`K`,
//!   `k`, `x_hat`, `u_hat`, `L`); a file that does not decode is compared byte by byte (the
//!   trust `token` is compared too: a lockstep demo derives it from the seed);
//! - `metrics.jsonl` line by line and key by key, `checkpoint.json` key path by key path, and
//!   `summary.json`, all but the keys that measure time (the learner's CPU time, the wall time).
//!
//! Not compared: what measures or describes the machine rather than the run (`timings.jsonl`,
//! logs, `run.json`, the controller's and the plant's summaries), and what is drawn from the
//! compared files (`report.md`, plots). A file present in one directory and missing in the other is
//! a difference. Floats compare by their bits (`f64::to_bits`: `-0.0` differs from `0.0`, and two
//! NaNs of other payloads differ), and a difference prints both values in full (`{:?}`, the
//! shortest text that reads back to the same bits).
//!
//! "The order the run made them": each difference found gets the iteration it belongs to (a
//! policy `itNNN_*` is made before iteration NNN's episodes, which come before that iteration's
//! metrics lines; the checkpoint is the last iteration's, the summary comes last) and the earliest
//! is reported, since it is the cause the later ones follow from.

use std::fmt;
use std::path::{Path, PathBuf};

use serde_json::Value;
use shared_types::encode::{decode_episode, decode_policy};
use shared_types::{EpisodeRecord, PolicyMsg, Zeroed};

use crate::rundir::MEASURED_SUMMARY_KEYS;

/// The keys of a `metrics.jsonl` line that measure time, not results: the lines of run
/// directories of before `timings.jsonl` carry them.
const MEASURED_METRICS_KEYS: &[&str] = &["fit_ms", "update_ms", "wall_s"];

/// The marker that starts a frame of `episodes.dat` (see [`crate::dataset`]).
const FRAME_MAGIC: &[u8; 4] = b"ALEP";
/// A frame's header: the marker, the payload's length (u32 LE) and its CRC-32 (u32 LE).
const FRAME_HEADER: usize = 12;

/// A comparison that could not be made.
#[derive(Debug, thiserror::Error)]
pub enum CompareError {
    /// A file or directory that is there could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
}

/// What two identical run directories hold (counted in the first).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Counts {
    /// Episodes in `episodes.dat`.
    pub episodes: usize,
    /// Files under `policies/`.
    pub policies: usize,
    /// Lines of `metrics.jsonl`.
    pub metric_lines: usize,
}

/// The outcome of [`compare_run_dirs`].
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    /// No difference in anything compared.
    Identical(Counts),
    /// The first difference.
    Differs(Box<Difference>),
}

/// Where in a file a [`Difference`] is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Place {
    /// The file as a whole (present in one directory only, or a count).
    File,
    /// An episode of `episodes.dat`.
    Episode {
        /// The iteration it ran in (of the policy that ran it; `None` if no policy file holds
        /// that policy id).
        iteration: Option<usize>,
        /// Its condition.
        condition: u32,
        /// Its id.
        episode_id: u64,
        /// The control request it answered.
        request_id: u64,
        /// The step, for a difference in a row (`None`: in the header).
        step: Option<usize>,
    },
    /// A decoded policy: the step, for a difference in a row (`None`: in the header).
    Policy {
        /// The step.
        step: Option<usize>,
    },
    /// A line of `metrics.jsonl` (1-based), with the iteration and condition it names.
    Line {
        /// The line number (1-based).
        line: usize,
        /// Its `iteration`, if it has one.
        iteration: Option<u64>,
        /// Its `condition`, if it has one.
        condition: Option<u64>,
    },
    /// A byte offset (a file compared as bytes).
    Byte(usize),
}

/// The first difference between two run directories.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Difference {
    /// The file, relative to the run directory (`episodes.dat`, `policies/it003_c0.policy`).
    pub file: String,
    /// Where in it.
    pub place: Place,
    /// What differs: a field (`x[5]`, `K[1,4]`, `end`), a key path (`kl`,
    /// `conditions[0].eta`), or `file`, `episodes`, `lines` for a count.
    pub what: String,
    /// Its value in the recorded run.
    pub recorded: String,
    /// Its value in the replayed run.
    pub replayed: String,
}

impl fmt::Display for Difference {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.file)?;
        match &self.place {
            Place::File => {}
            Place::Episode {
                iteration,
                condition,
                episode_id,
                request_id,
                step,
            } => {
                if let Some(i) = iteration {
                    write!(f, ", iteration {i}")?;
                }
                write!(
                    f,
                    ", condition {condition}, episode {episode_id} (request {request_id})"
                )?;
                if let Some(t) = step {
                    write!(f, ", step {t}")?;
                }
            }
            Place::Policy { step } => {
                if let Some(t) = step {
                    write!(f, ", step {t}")?;
                }
            }
            Place::Line {
                line,
                iteration,
                condition,
            } => {
                write!(f, " line {line}")?;
                match (iteration, condition) {
                    (Some(i), Some(c)) => write!(f, " (iteration {i}, condition {c})")?,
                    (Some(i), None) => write!(f, " (iteration {i})")?,
                    _ => {}
                }
            }
            Place::Byte(offset) => write!(f, ", byte {offset}")?,
        }
        write!(
            f,
            ": {} recorded {} replayed {}",
            self.what, self.recorded, self.replayed
        )
    }
}

impl fmt::Display for Counts {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} episodes, {} policies, {} metric lines",
            self.episodes, self.policies, self.metric_lines
        )
    }
}

impl fmt::Display for Outcome {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Identical(c) => write!(f, "identical: {c}"),
            Self::Differs(d) => d.fmt(f),
        }
    }
}

/// When the run made what a difference is in: (iteration, phase, condition, sequence); the
/// phases of an iteration are its policies (0), episodes (1), metrics (2), checkpoint (3), and
/// the summary (4) comes after every iteration.
type Order = (usize, u8, usize, usize);

/// Compares the run directory `recorded` with `replayed` and returns the first difference in the
/// order the run made them, or what both hold.
pub fn compare_run_dirs(recorded: &Path, replayed: &Path) -> Result<Outcome, CompareError> {
    let dirs = [recorded, replayed];
    let mut found: Vec<(Order, Difference)> = Vec::new();
    let (policies, iteration_of) = compare_policies(dirs, &mut found)?;
    let episodes = compare_episodes(dirs, &iteration_of, &mut found)?;
    let metric_lines = compare_metrics(dirs, &mut found)?;
    compare_json_file(dirs, "checkpoint.json", &[], &mut found)?;
    compare_json_file(dirs, "summary.json", MEASURED_SUMMARY_KEYS, &mut found)?;
    Ok(match found.into_iter().min_by_key(|(o, _)| *o) {
        Some((_, d)) => Outcome::Differs(Box::new(d)),
        None => Outcome::Identical(Counts {
            episodes,
            policies,
            metric_lines,
        }),
    })
}

/// The file's bytes, `None` if it is not there.
fn read_opt(path: &Path) -> Result<Option<Vec<u8>>, CompareError> {
    match std::fs::read(path) {
        Ok(b) => Ok(Some(b)),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(source) => Err(CompareError::Io {
            path: path.to_path_buf(),
            source,
        }),
    }
}

/// Both directories' copies of `name`; `Err` with the difference when only one has it.
#[allow(clippy::type_complexity)]
fn read_pair(
    dirs: [&Path; 2],
    name: &str,
) -> Result<Result<Option<[Vec<u8>; 2]>, Difference>, CompareError> {
    let a = read_opt(&dirs[0].join(name))?;
    let b = read_opt(&dirs[1].join(name))?;
    Ok(match (a, b) {
        (Some(a), Some(b)) => Ok(Some([a, b])),
        (None, None) => Ok(None),
        (a, _) => Err(missing(name, a.is_some())),
    })
}

/// `name` is in one directory only.
fn missing(name: &str, in_recorded: bool) -> Difference {
    let (p, m) = ("present".to_string(), "missing".to_string());
    let (recorded, replayed) = if in_recorded { (p, m) } else { (m, p) };
    Difference {
        file: name.to_string(),
        place: Place::File,
        what: "file".into(),
        recorded,
        replayed,
    }
}

/// The first byte at which `a` and `b` differ (they do).
fn byte_difference(file: &str, a: &[u8], b: &[u8]) -> Difference {
    let at = a
        .iter()
        .zip(b)
        .position(|(x, y)| x != y)
        .unwrap_or(a.len().min(b.len()));
    let show = |s: &[u8]| match s.get(at) {
        Some(v) => format!("{v:#04x}"),
        None => format!("end of file ({} bytes)", s.len()),
    };
    Difference {
        file: file.to_string(),
        place: Place::Byte(at),
        what: "byte".into(),
        recorded: show(a),
        replayed: show(b),
    }
}

/// A float as text that tells it from any other float of other bits.
fn float_pair(a: f64, b: f64) -> Option<(String, String)> {
    if a.to_bits() == b.to_bits() {
        return None;
    }
    let (sa, sb) = (format!("{a:?}"), format!("{b:?}"));
    Some(if sa == sb {
        (
            format!("{sa} (bits {:#018x})", a.to_bits()),
            format!("{sb} (bits {:#018x})", b.to_bits()),
        )
    } else {
        (sa, sb)
    })
}

/// A field that differs: what, recorded, replayed.
type Field = (String, String, String);

fn int_field<T: PartialEq + fmt::Display>(what: &str, a: T, b: T) -> Option<Field> {
    (a != b).then(|| (what.to_string(), a.to_string(), b.to_string()))
}

fn float_field(what: impl FnOnce() -> String, a: f64, b: f64) -> Option<Field> {
    float_pair(a, b).map(|(x, y)| (what(), x, y))
}

/// The first differing element of two float rows.
fn row_field(name: &str, a: &[f64], b: &[f64]) -> Option<Field> {
    a.iter()
        .zip(b)
        .enumerate()
        .find_map(|(i, (x, y))| float_field(|| format!("{name}[{i}]"), *x, *y))
}

/// The first differing element of two packed column-major `rows`×`cols` matrices.
fn matrix_field(name: &str, a: &[f64], b: &[f64], rows: usize) -> Option<Field> {
    a.iter().zip(b).enumerate().find_map(|(n, (x, y))| {
        float_field(|| format!("{name}[{},{}]", n % rows, n / rows), *x, *y)
    })
}

// ---------------------------------------------------------------------------------------------
// Policies.

/// The iteration and condition of a policy file's name (`itNNN_cC[.refusedP].policy`).
fn policy_order(name: &str) -> Option<(usize, usize)> {
    let rest = name.strip_prefix("it")?;
    let (it, rest) = rest.split_once("_c")?;
    let c: String = rest.chars().take_while(char::is_ascii_digit).collect();
    Some((it.parse().ok()?, c.parse().ok()?))
}

fn list_files(dir: &Path) -> Result<Vec<String>, CompareError> {
    let io = |source| CompareError::Io {
        path: dir.to_path_buf(),
        source,
    };
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(vec![]),
        Err(e) => return Err(io(e)),
    };
    let mut names = Vec::new();
    for e in entries {
        let e = e.map_err(io)?;
        if e.file_type().map_err(io)?.is_file() {
            names.push(e.file_name().to_string_lossy().into_owned());
        }
    }
    names.sort();
    Ok(names)
}

fn decode_policy_file(bytes: &[u8]) -> Option<Box<PolicyMsg>> {
    let mut p = PolicyMsg::new_boxed();
    match decode_policy(bytes, &mut p) {
        Ok(n) if n == bytes.len() => Some(p),
        _ => None,
    }
}

/// The first difference between two decoded policies: the step (`None` for the header) and the
/// field.
fn policy_difference(a: &PolicyMsg, b: &PolicyMsg) -> Option<(Option<usize>, Field)> {
    let header = int_field("token", a.token, b.token)
        .or_else(|| int_field("policy_id", a.policy_id, b.policy_id))
        .or_else(|| int_field("created_ns", a.created_ns, b.created_ns))
        .or_else(|| float_field(|| "dt".into(), a.dt, b.dt))
        .or_else(|| int_field("condition", a.condition, b.condition))
        .or_else(|| int_field("horizon", a.horizon, b.horizon))
        .or_else(|| int_field("dx", a.dx, b.dx))
        .or_else(|| int_field("du", a.du, b.du));
    if let Some(f) = header {
        return Some((None, f));
    }
    let (dx, du) = (a.dx as usize, a.du as usize);
    (0..a.steps()).find_map(|t| {
        matrix_field(
            "K",
            &a.feedback[t][..du * dx],
            &b.feedback[t][..du * dx],
            du,
        )
        .or_else(|| row_field("k", &a.feedforward[t][..du], &b.feedforward[t][..du]))
        .or_else(|| row_field("x_hat", &a.x_hat[t][..dx], &b.x_hat[t][..dx]))
        .or_else(|| row_field("u_hat", &a.u_hat[t][..du], &b.u_hat[t][..du]))
        .or_else(|| {
            matrix_field(
                "L",
                &a.noise_chol[t][..du * du],
                &b.noise_chol[t][..du * du],
                du,
            )
        })
        .map(|f| (Some(t), f))
    })
}

/// Compares `policies/`; returns the files in the recorded one and the iteration of each policy
/// id it holds.
fn compare_policies(
    dirs: [&Path; 2],
    found: &mut Vec<(Order, Difference)>,
) -> Result<(usize, std::collections::HashMap<u64, usize>), CompareError> {
    let names = [
        list_files(&dirs[0].join("policies"))?,
        list_files(&dirs[1].join("policies"))?,
    ];
    let mut all: Vec<&String> = names[0].iter().chain(&names[1]).collect();
    all.sort();
    all.dedup();
    let mut iteration_of = std::collections::HashMap::new();
    for (seq, name) in all.into_iter().enumerate() {
        let file = format!("policies/{name}");
        let (it, c) = policy_order(name).unwrap_or((usize::MAX, 0));
        let order = (it, 0, c, seq);
        let [a, b] = match read_pair(dirs, &file)? {
            Ok(Some(pair)) => pair,
            Ok(None) => continue,
            Err(d) => {
                found.push((order, d));
                continue;
            }
        };
        let (pa, pb) = (decode_policy_file(&a), decode_policy_file(&b));
        if let Some(p) = &pa {
            iteration_of.entry(p.policy_id).or_insert(it);
        }
        if a == b {
            continue;
        }
        match (pa, pb) {
            (Some(pa), Some(pb)) => {
                if let Some((step, (what, recorded, replayed))) = policy_difference(&pa, &pb) {
                    found.push((
                        order,
                        Difference {
                            file,
                            place: Place::Policy { step },
                            what,
                            recorded,
                            replayed,
                        },
                    ));
                }
            }
            _ => found.push((order, byte_difference(&file, &a, &b))),
        }
    }
    Ok((names[0].len(), iteration_of))
}

// ---------------------------------------------------------------------------------------------
// Episodes.

/// The whole frames of an `episodes.dat` as byte ranges (frame header included; after the file
/// header), up to the first that is not whole.
fn frames(bytes: &[u8]) -> Vec<std::ops::Range<usize>> {
    let mut out = Vec::new();
    let mut pos = crate::dataset::frames_start(bytes);
    while let Some(head) = bytes.get(pos..pos + FRAME_HEADER) {
        if &head[..4] != FRAME_MAGIC {
            break;
        }
        let len = u32::from_le_bytes([head[4], head[5], head[6], head[7]]) as usize;
        let end = pos + FRAME_HEADER + len;
        if end > bytes.len() {
            break;
        }
        out.push(pos..end);
        pos = end;
    }
    out
}

/// Decodes a frame into `rec`: the record, then (dataset version 3 on) its plan ids.
fn decode_frame(bytes: &[u8], frame: &std::ops::Range<usize>, rec: &mut EpisodeRecord) -> bool {
    let payload = &bytes[frame.start + FRAME_HEADER..frame.end];
    let with_plans =
        crate::dataset::file_version(bytes) > crate::dataset::DATASET_VERSION_WITHOUT_PLANS;
    match decode_episode(payload, rec) {
        Ok(n) if !with_plans => {
            rec.plan_id.fill(0);
            rec.plans_applied = 0;
            n == payload.len()
        }
        Ok(n) => matches!(
            crate::dataset::decode_plan_ids(&payload[n..], rec),
            Some(m) if n + m == payload.len()
        ),
        Err(_) => false,
    }
}

/// The first difference between two episode records: the step (`None` for the header) and the
/// field.
fn episode_difference(a: &EpisodeRecord, b: &EpisodeRecord) -> Option<(Option<usize>, Field)> {
    let header = int_field("episode_id", a.episode_id, b.episode_id)
        .or_else(|| int_field("policy_id", a.policy_id, b.policy_id))
        .or_else(|| int_field("request_id", a.request_id, b.request_id))
        .or_else(|| int_field("condition", a.condition, b.condition))
        .or_else(|| int_field("noise_seed", a.noise_seed, b.noise_seed))
        .or_else(|| int_field("start_ns", a.start_ns, b.start_ns))
        .or_else(|| int_field("horizon", a.horizon, b.horizon))
        .or_else(|| int_field("dx", a.dx, b.dx))
        .or_else(|| int_field("du", a.du, b.du));
    if let Some(f) = header {
        return Some((None, f));
    }
    let (dx, du) = (a.dx(), a.du());
    let rows = (0..a.steps().min(b.steps())).find_map(|t| {
        int_field("stamp_ns", a.stamp_ns[t], b.stamp_ns[t])
            .or_else(|| row_field("x", &a.x[t][..dx], &b.x[t][..dx]))
            .or_else(|| row_field("u", &a.u[t][..du], &b.u[t][..du]))
            .or_else(|| row_field("eps", &a.eps[t][..du], &b.eps[t][..du]))
            .or_else(|| int_field("plan_id", a.plan_id[t], b.plan_id[t]))
            .map(|f| (Some(t), f))
    });
    // The counters and how it ended follow from the rows; a shorter episode shows at its end.
    rows.or_else(|| {
        int_field("steps", a.steps, b.steps)
            .or_else(|| int_field("end", a.end, b.end))
            .or_else(|| int_field("deadline_misses", a.deadline_misses, b.deadline_misses))
            .or_else(|| int_field("safety_events", a.safety_events, b.safety_events))
            .or_else(|| int_field("clamp_events", a.clamp_events, b.clamp_events))
            .or_else(|| int_field("limit_events", a.limit_events, b.limit_events))
            .or_else(|| int_field("plans_applied", a.plans_applied, b.plans_applied))
            .map(|f| (Some(a.steps().min(b.steps())), f))
    })
}

/// Compares `episodes.dat`; returns the episodes of the recorded one.
fn compare_episodes(
    dirs: [&Path; 2],
    iteration_of: &std::collections::HashMap<u64, usize>,
    found: &mut Vec<(Order, Difference)>,
) -> Result<usize, CompareError> {
    const FILE: &str = "episodes.dat";
    let [a, b] = match read_pair(dirs, FILE)? {
        Ok(Some(pair)) => pair,
        Ok(None) => return Ok(0),
        Err(d) => {
            found.push(((0, 1, 0, 0), d));
            return Ok(0);
        }
    };
    let (fa, fb) = (frames(&a), frames(&b));
    if a == b {
        return Ok(fa.len());
    }
    let (mut ra, mut rb) = (EpisodeRecord::new_boxed(), EpisodeRecord::new_boxed());
    // The iteration of the episode's policy names it; one whose policy no file holds (a policy
    // stored under another id) is ordered after the episodes before it.
    let mut iteration = None;
    for (n, (xa, xb)) in fa.iter().zip(&fb).enumerate() {
        let (ok_a, ok_b) = (decode_frame(&a, xa, &mut ra), decode_frame(&b, xb, &mut rb));
        let labelled = ok_a
            .then(|| iteration_of.get(&ra.policy_id).copied())
            .flatten();
        iteration = labelled.or(iteration);
        if a[xa.clone()] == b[xb.clone()] {
            continue;
        }
        let order = (iteration.unwrap_or(usize::MAX), 1, ra.condition as usize, n);
        let diff = match (ok_a && ok_b)
            .then(|| episode_difference(&ra, &rb))
            .flatten()
        {
            Some((step, (what, recorded, replayed))) => Difference {
                file: FILE.into(),
                place: Place::Episode {
                    iteration: labelled,
                    condition: ra.condition,
                    episode_id: ra.episode_id,
                    request_id: ra.request_id,
                    step,
                },
                what,
                recorded,
                replayed,
            },
            // Not decodable, or equal decoded: the bytes say where.
            None => byte_difference(FILE, &a, &b),
        };
        found.push((order, diff));
        return Ok(fa.len());
    }
    let order = (
        iteration.unwrap_or(usize::MAX),
        1,
        usize::MAX,
        fa.len().min(fb.len()),
    );
    let diff = if fa.len() != fb.len() {
        Difference {
            file: FILE.into(),
            place: Place::File,
            what: "episodes".into(),
            recorded: fa.len().to_string(),
            replayed: fb.len().to_string(),
        }
    } else {
        // Same whole frames; bytes after them (a torn tail) differ.
        byte_difference(FILE, &a, &b)
    };
    found.push((order, diff));
    Ok(fa.len())
}

// ---------------------------------------------------------------------------------------------
// JSON files.

/// A JSON value in a difference's message: a scalar in full, a container by its size.
fn show(v: &Value) -> String {
    match v {
        Value::Number(n) if !(n.is_u64() || n.is_i64()) => n
            .as_f64()
            .map_or_else(|| n.to_string(), |f| format!("{f:?}")),
        Value::Array(a) => format!("an array of {}", a.len()),
        Value::Object(o) => format!("an object of {} keys", o.len()),
        other => other.to_string(),
    }
}

/// Whether two JSON numbers are the same: integers exactly, floats by their bits.
fn same_number(a: &serde_json::Number, b: &serde_json::Number) -> bool {
    let int = |n: &serde_json::Number| n.is_u64() || n.is_i64();
    if int(a) && int(b) {
        return a == b;
    }
    match (a.as_f64(), b.as_f64()) {
        (Some(x), Some(y)) => x.to_bits() == y.to_bits() && int(a) == int(b),
        _ => a == b,
    }
}

/// The first difference between two JSON values: its key path, recorded, replayed. Keys of an
/// object in `skip` are left out (at this level only).
fn json_difference(a: &Value, b: &Value, path: &str, skip: &[&str]) -> Option<Field> {
    let join = |k: &str| {
        if path.is_empty() {
            k.to_string()
        } else {
            format!("{path}.{k}")
        }
    };
    let here = || {
        if path.is_empty() {
            "(the whole file)".to_string()
        } else {
            path.to_string()
        }
    };
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            for (k, va) in x {
                if skip.contains(&k.as_str()) {
                    continue;
                }
                match y.get(k) {
                    Some(vb) => {
                        if let Some(d) = json_difference(va, vb, &join(k), &[]) {
                            return Some(d);
                        }
                    }
                    None => return Some((join(k), show(va), "missing".into())),
                }
            }
            y.iter()
                .find(|(k, _)| !x.contains_key(*k) && !skip.contains(&k.as_str()))
                .map(|(k, vb)| (join(k), "missing".into(), show(vb)))
        }
        (Value::Array(x), Value::Array(y)) => x
            .iter()
            .zip(y)
            .enumerate()
            .find_map(|(i, (va, vb))| json_difference(va, vb, &format!("{path}[{i}]"), &[]))
            .or_else(|| {
                (x.len() != y.len()).then(|| {
                    (
                        format!("{} length", here()),
                        x.len().to_string(),
                        y.len().to_string(),
                    )
                })
            }),
        (Value::Number(x), Value::Number(y)) => {
            (!same_number(x, y)).then(|| (here(), show(a), show(b)))
        }
        _ => (a != b).then(|| (here(), show(a), show(b))),
    }
}

/// Compares one line of text as JSON (as text when either side is not JSON).
fn line_difference(a: &str, b: &str, skip: &[&str]) -> Option<Field> {
    match (
        serde_json::from_str::<Value>(a),
        serde_json::from_str::<Value>(b),
    ) {
        (Ok(x), Ok(y)) => {
            json_difference(&x, &y, "", skip).map(|(k, r, p)| (format!("key {k}"), r, p))
        }
        _ => (a != b).then(|| ("text".to_string(), format!("{a:?}"), format!("{b:?}"))),
    }
}

/// Compares `metrics.jsonl`; returns the lines of the recorded one.
fn compare_metrics(
    dirs: [&Path; 2],
    found: &mut Vec<(Order, Difference)>,
) -> Result<usize, CompareError> {
    const FILE: &str = "metrics.jsonl";
    let [a, b] = match read_pair(dirs, FILE)? {
        Ok(Some(pair)) => pair,
        Ok(None) => return Ok(0),
        Err(d) => {
            found.push(((0, 2, 0, 0), d));
            return Ok(0);
        }
    };
    let (a, b) = (String::from_utf8_lossy(&a), String::from_utf8_lossy(&b));
    let lines = |t: &str| -> Vec<String> {
        t.lines()
            .filter(|l| !l.trim().is_empty())
            .map(str::to_string)
            .collect()
    };
    let (la, lb) = (lines(&a), lines(&b));
    let key = |l: &str, k: &str| {
        serde_json::from_str::<Value>(l)
            .ok()
            .and_then(|v| v.get(k).and_then(Value::as_u64))
    };
    let mut last = 0;
    for n in 0..la.len().max(lb.len()) {
        let line = la.get(n).or(lb.get(n)).map_or("", String::as_str);
        let (iteration, condition) = (key(line, "iteration"), key(line, "condition"));
        let order = (
            iteration.map_or(last, |i| i as usize),
            2,
            condition.unwrap_or(0) as usize,
            n,
        );
        last = order.0;
        let field = match (la.get(n), lb.get(n)) {
            (Some(x), Some(y)) => line_difference(x, y, MEASURED_METRICS_KEYS),
            (Some(_), None) => Some(("line".into(), "present".into(), "missing".into())),
            (None, _) => Some(("line".into(), "missing".into(), "present".into())),
        };
        if let Some((what, recorded, replayed)) = field {
            found.push((
                order,
                Difference {
                    file: FILE.into(),
                    place: Place::Line {
                        line: n + 1,
                        iteration,
                        condition,
                    },
                    what,
                    recorded,
                    replayed,
                },
            ));
            break;
        }
    }
    Ok(la.len())
}

/// Compares a JSON file key path by key path, `skip` its top-level keys left out.
fn compare_json_file(
    dirs: [&Path; 2],
    file: &str,
    skip: &[&str],
    found: &mut Vec<(Order, Difference)>,
) -> Result<(), CompareError> {
    let [a, b] = match read_pair(dirs, file)? {
        Ok(Some(pair)) => pair,
        Ok(None) => return Ok(()),
        Err(d) => {
            found.push((json_order(file, None), d));
            return Ok(());
        }
    };
    let parsed = (
        serde_json::from_slice::<Value>(&a),
        serde_json::from_slice::<Value>(&b),
    );
    let order = json_order(file, parsed.0.as_ref().ok());
    let diff = match parsed {
        (Ok(x), Ok(y)) => {
            json_difference(&x, &y, "", skip).map(|(what, recorded, replayed)| Difference {
                file: file.into(),
                place: Place::File,
                what: format!("key {what}"),
                recorded,
                replayed,
            })
        }
        _ => (a != b).then(|| byte_difference(file, &a, &b)),
    };
    found.extend(diff.map(|d| (order, d)));
    Ok(())
}

/// When the run wrote a JSON file: the checkpoint after its last iteration, the summary last.
fn json_order(file: &str, v: Option<&Value>) -> Order {
    if file == "checkpoint.json" {
        let next = v
            .and_then(|v| v.get("next_iteration"))
            .and_then(Value::as_u64)
            .unwrap_or(0) as usize;
        (next.saturating_sub(1), 3, 0, 0)
    } else {
        (usize::MAX, 4, 0, 0)
    }
}
