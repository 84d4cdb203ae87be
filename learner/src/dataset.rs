//! The append-only dataset of episode records: framed, checksummed, and self-repairing.
//!
//! The file starts with its header, `b"ALDS"` and the format version [`DATASET_VERSION`] (u32
//! LE); a file of another version (or one without the header: version 1) is refused, naming both
//! versions, and left as it is. Then come the frames. A frame is `b"ALEP"`, the payload length (u32 LE), the CRC-32 of the payload (u32 LE), then the
//! payload: an [`EpisodeRecord`] in the postcard encoding of `shared_types::encode`, then (from
//! version 3) the record's per-step plan ids ([`encode_plan_ids`]: which policy produced each
//! action, 0 = the episode's policy, else the MPC plan's id). Frames are only ever appended and
//! each append is flushed to disk (`fsync`) before it counts.
//!
//! Version 2 files (before the plan ids) are read by [`Dataset::read`] (`learner report`,
//! `export`, the comparison) with every plan id 0 — what ran then was always the episode's
//! policy —, but refused by [`Dataset::open`] (a run or a resume appends, and one file holds one
//! version).
//!
//! On open the file is scanned frame by frame:
//! - a torn tail (a frame cut short by a crash) is reported and cut off; every complete frame is
//!   kept;
//! - a damaged frame in the middle (bad CRC, or bytes that do not decode) is reported and skipped:
//!   the scan resynchronises on the next frame marker, so the intact frames after it are kept too.
//!   Before the file is rewritten without the damage, the original is kept beside it as
//!   `<name>.damaged-<unix time>`, so nothing that was stored is lost.

use std::fs::{File, OpenOptions};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

use nalgebra::DVector;
use shared_types::encode::{decode_episode, encode_episode, episode_encoded_max};
use shared_types::{EpisodeRecord, Zeroed};

/// The format version of the dataset this learner writes, and the only one it reads.
///
/// 1: frames only, no file header (before 2026-12-25). 2: the file header `b"ALDS"` + this
/// version (u32 LE), then the frames. 3: each frame's payload ends with the record's per-step
/// plan ids and plan count ([`encode_plan_ids`]). Bump it when the file header, the frames or the
/// record encoding (`shared_types::encode::FORMAT_VERSION`) change.
pub const DATASET_VERSION: u32 = 3;
/// The older version [`Dataset::read`] still reads (its plan ids read as 0).
pub const DATASET_VERSION_WITHOUT_PLANS: u32 = 2;
/// The file header's magic.
const FILE_MAGIC: &[u8; 4] = b"ALDS";
/// The file header's length: the magic and the version.
const FILE_HEADER: usize = 8;
const MAGIC: &[u8; 4] = b"ALEP";
const HEADER: usize = 12;
/// The largest payload a frame may claim (a full 1000×32 episode is about 0.5 MB).
const MAX_PAYLOAD: usize = 4 << 20;

/// Dataset failures.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// An I/O error on the dataset file.
    #[error("dataset {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The file is of another format version than this learner reads (it is left as it is).
    #[error(
        "dataset {path}: format version {found}, this learner reads version {supported}; use the \
         learner that wrote it, or start a new run directory"
    )]
    Version {
        /// The file.
        path: PathBuf,
        /// Its version (1 for a file without the header: those written before versions were).
        found: u32,
        /// The version this learner reads and writes ([`DATASET_VERSION`]).
        supported: u32,
    },
    /// The file is not a dataset: it starts with neither the header nor a frame (it is left as
    /// it is).
    #[error("dataset {path}: not an episode dataset (it starts with {start:02x?}, not \"ALDS\")")]
    NotADataset {
        /// The file.
        path: PathBuf,
        /// Its first bytes.
        start: Vec<u8>,
    },
    /// A record could not be encoded (its dimensions are out of range).
    #[error("dataset {path}: cannot encode episode {episode_id}: {reason}")]
    Encode {
        /// The file.
        path: PathBuf,
        /// The episode.
        episode_id: u64,
        /// Why.
        reason: String,
    },
}

/// One episode in the learner's own (heap, dynamic-size) form.
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    /// Episode id (unique over the run).
    pub episode_id: u64,
    /// The policy that ran.
    pub policy_id: u64,
    /// The control request it answered.
    pub request_id: u64,
    /// The condition.
    pub condition: u32,
    /// How it ended (`shared_types::EpisodeEnd` as u32).
    pub end: u32,
    /// Whether it is fit for learning ([`EpisodeRecord::is_clean`]).
    pub clean: bool,
    /// Deadline misses during the episode.
    pub deadline_misses: u32,
    /// Commands clamped during the episode.
    pub clamp_events: u32,
    /// Safety event bits.
    pub safety_events: u32,
    /// The noise seed.
    pub noise_seed: u64,
    /// States `x_t`, T × dX.
    pub x: Vec<DVector<f64>>,
    /// Actions `u_t`, T × dU.
    pub u: Vec<DVector<f64>>,
    /// Noise `ε_t`, T × dU.
    pub eps: Vec<DVector<f64>>,
    /// Which policy produced `u_t`, T entries: 0 = the episode's policy (`policy_id`), else the
    /// id of the MPC plan whose gains ran at step `t`.
    pub plan_id: Vec<u64>,
    /// Plans that produced at least one step's action.
    pub plans_applied: u32,
}

impl Episode {
    /// Copies the used part of a record.
    pub fn from_record(r: &EpisodeRecord) -> Self {
        let (steps, dx, du) = (r.steps(), r.dx(), r.du());
        Self {
            episode_id: r.episode_id,
            policy_id: r.policy_id,
            request_id: r.request_id,
            condition: r.condition,
            end: r.end,
            clean: r.is_clean(),
            deadline_misses: r.deadline_misses,
            clamp_events: r.clamp_events,
            safety_events: r.safety_events,
            noise_seed: r.noise_seed,
            x: (0..steps)
                .map(|t| DVector::from_column_slice(&r.x[t][..dx]))
                .collect(),
            u: (0..steps)
                .map(|t| DVector::from_column_slice(&r.u[t][..du]))
                .collect(),
            eps: (0..steps)
                .map(|t| DVector::from_column_slice(&r.eps[t][..du]))
                .collect(),
            plan_id: r.plan_id[..steps].to_vec(),
            plans_applied: r.plans_applied,
        }
    }

    /// Whether any step ran on an MPC plan's gains.
    pub fn planned(&self) -> bool {
        self.plan_id.iter().any(|&p| p != 0)
    }
}

/// Appends LEB128 `v` to `out`.
fn put_varint(out: &mut Vec<u8>, mut v: u64) {
    loop {
        let b = (v & 0x7f) as u8;
        v >>= 7;
        if v == 0 {
            out.push(b);
            return;
        }
        out.push(b | 0x80);
    }
}

/// The LEB128 value at `bytes[*pos..]`, advancing `pos`; `None` when malformed or cut short.
fn take_varint(bytes: &[u8], pos: &mut usize) -> Option<u64> {
    let mut v = 0u64;
    for shift in (0..64).step_by(7) {
        let b = *bytes.get(*pos)?;
        *pos += 1;
        v |= u64::from(b & 0x7f) << shift;
        if b & 0x80 == 0 {
            return Some(v);
        }
    }
    None
}

/// The plan-id trailer of a version-3 frame, appended to `out`: `plans_applied`, then the number
/// of ids `n` (the record's steps, or 0 when every id is 0: an episode of its policy alone), then
/// the `n` ids, each an LEB128 varint (postcard's encoding of `(u32, Vec<u64>)`).
pub fn encode_plan_ids(r: &EpisodeRecord, out: &mut Vec<u8>) {
    let ids = &r.plan_id[..r.steps()];
    put_varint(out, u64::from(r.plans_applied));
    if ids.iter().all(|&p| p == 0) {
        put_varint(out, 0);
    } else {
        put_varint(out, ids.len() as u64);
        for &p in ids {
            put_varint(out, p);
        }
    }
}

/// Reads the trailer of [`encode_plan_ids`] from `bytes` into `r` (every id 0 when `n` is 0);
/// returns the bytes used, `None` when it is malformed or does not fit the record's steps.
pub fn decode_plan_ids(bytes: &[u8], r: &mut EpisodeRecord) -> Option<usize> {
    let mut pos = 0;
    let applied = u32::try_from(take_varint(bytes, &mut pos)?).ok()?;
    let n = usize::try_from(take_varint(bytes, &mut pos)?).ok()?;
    if n != 0 && n != r.steps() {
        return None;
    }
    r.plan_id.fill(0);
    for t in 0..n {
        r.plan_id[t] = take_varint(bytes, &mut pos)?;
    }
    r.plans_applied = applied;
    Some(pos)
}

/// What opening the dataset found.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct OpenReport {
    /// Intact frames.
    pub frames: usize,
    /// Bytes of a torn tail that were cut off.
    pub torn_tail_bytes: usize,
    /// Byte ranges `(start, end)` of damaged data that were skipped.
    pub damaged: Vec<(usize, usize)>,
    /// Where the original was kept before a repair, if one was needed.
    pub backup: Option<PathBuf>,
}

impl OpenReport {
    /// Whether anything had to be repaired.
    pub fn repaired(&self) -> bool {
        self.torn_tail_bytes > 0 || !self.damaged.is_empty()
    }
}

/// The append-only dataset.
#[derive(Debug)]
pub struct Dataset {
    path: PathBuf,
    file: File,
    episodes: Vec<Episode>,
    buf: Vec<u8>,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> DatasetError + '_ {
    move |source| DatasetError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// The payload range of the frame at `pos`, decoded into `scratch`; `Err(true)` when the bytes end
/// inside the frame (a torn tail), `Err(false)` when it is not a valid frame.
fn frame_at(
    bytes: &[u8],
    pos: usize,
    scratch: &mut EpisodeRecord,
    version: u32,
) -> Result<(usize, usize), bool> {
    let Some(head) = bytes.get(pos..pos + HEADER) else {
        return Err(true);
    };
    if &head[..4] != MAGIC {
        return Err(false);
    }
    let len = u32::from_le_bytes([head[4], head[5], head[6], head[7]]) as usize;
    let crc = u32::from_le_bytes([head[8], head[9], head[10], head[11]]);
    if len > MAX_PAYLOAD {
        return Err(false);
    }
    let start = pos + HEADER;
    let Some(payload) = bytes.get(start..start + len) else {
        return Err(true);
    };
    if crc32fast::hash(payload) != crc {
        return Err(false);
    }
    match decode_episode(payload, scratch) {
        Ok(n) if version == DATASET_VERSION_WITHOUT_PLANS && n == len => {
            scratch.plan_id.fill(0);
            scratch.plans_applied = 0;
            Ok((start, start + len))
        }
        Ok(n) if version != DATASET_VERSION_WITHOUT_PLANS => {
            match decode_plan_ids(&payload[n..], scratch) {
                Some(m) if n + m == len => Ok((start, start + len)),
                _ => Err(false),
            }
        }
        _ => Err(false),
    }
}

/// What a scan of the file's bytes found: the intact episodes, their byte ranges, the damage.
struct Scan {
    episodes: Vec<Episode>,
    good: Vec<(usize, usize)>,
    report: OpenReport,
}

fn scan(bytes: &[u8], start: usize, version: u32) -> Scan {
    let mut scratch = EpisodeRecord::new_boxed();
    let mut report = OpenReport::default();
    let mut episodes = Vec::new();
    let mut good: Vec<(usize, usize)> = Vec::new();
    let mut pos = start;
    while pos < bytes.len() {
        match frame_at(bytes, pos, &mut scratch, version) {
            Ok((_, end)) => {
                episodes.push(Episode::from_record(&scratch));
                good.push((pos, end));
                pos = end;
            }
            Err(truncated) => {
                // Resynchronise on the next marker that starts a valid frame.
                let next = (pos + 1..bytes.len().saturating_sub(3)).find(|&p| {
                    &bytes[p..p + 4] == MAGIC && frame_at(bytes, p, &mut scratch, version).is_ok()
                });
                match next {
                    Some(p) => {
                        report.damaged.push((pos, p));
                        pos = p;
                    }
                    None => {
                        if truncated && report.damaged.is_empty() {
                            report.torn_tail_bytes = bytes.len() - pos;
                        } else {
                            report.damaged.push((pos, bytes.len()));
                        }
                        break;
                    }
                }
            }
        }
    }
    report.frames = episodes.len();
    Scan {
        episodes,
        good,
        report,
    }
}

/// The file header of this version.
fn file_header() -> [u8; FILE_HEADER] {
    let mut h = [0u8; FILE_HEADER];
    h[..4].copy_from_slice(FILE_MAGIC);
    h[4..].copy_from_slice(&DATASET_VERSION.to_le_bytes());
    h
}

/// Where the frames of a dataset's bytes start: after the file header when there is one (of any
/// version), else at 0 (a version-1 file). For readers that walk the frames themselves
/// (`learner::compare`); [`Dataset::read`] also checks the version.
pub fn frames_start(bytes: &[u8]) -> usize {
    if bytes.len() >= FILE_HEADER && &bytes[..4] == FILE_MAGIC {
        FILE_HEADER
    } else {
        0
    }
}

/// Checks the file header of a dataset's bytes; returns where the frames start (0 for an empty
/// file: a new dataset) and the file's version. `read_old`: version 2 is accepted too.
fn check_header(path: &Path, bytes: &[u8], read_old: bool) -> Result<(usize, u32), DatasetError> {
    if bytes.is_empty() {
        return Ok((0, DATASET_VERSION));
    }
    let found = if bytes.len() >= FILE_HEADER && &bytes[..4] == FILE_MAGIC {
        u32::from_le_bytes([bytes[4], bytes[5], bytes[6], bytes[7]])
    } else if bytes.len() >= 4 && &bytes[..4] == MAGIC {
        1
    } else {
        return Err(DatasetError::NotADataset {
            path: path.to_path_buf(),
            start: bytes[..bytes.len().min(8)].to_vec(),
        });
    };
    if found != DATASET_VERSION && !(read_old && found == DATASET_VERSION_WITHOUT_PLANS) {
        return Err(DatasetError::Version {
            path: path.to_path_buf(),
            found,
            supported: DATASET_VERSION,
        });
    }
    Ok((FILE_HEADER, found))
}

/// The version in a dataset's file header (1 without one), for readers that walk the frames
/// themselves (`learner::compare`).
pub fn file_version(bytes: &[u8]) -> u32 {
    if bytes.len() >= FILE_HEADER && &bytes[..4] == FILE_MAGIC {
        u32::from_le_bytes([bytes[4], bytes[5], bytes[6], bytes[7]])
    } else {
        1
    }
}

fn read_all(path: &Path) -> Result<Vec<u8>, DatasetError> {
    let mut bytes = Vec::new();
    if path.exists() {
        File::open(path)
            .and_then(|mut f| f.read_to_end(&mut bytes))
            .map_err(io(path))?;
    }
    Ok(bytes)
}

impl std::fmt::Display for OpenReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} intact episodes", self.frames)?;
        if self.torn_tail_bytes > 0 {
            write!(
                f,
                "; a torn last frame ({} bytes) left out",
                self.torn_tail_bytes
            )?;
        }
        if !self.damaged.is_empty() {
            write!(f, "; damaged bytes skipped:")?;
            for (s, e) in &self.damaged {
                write!(f, " {s}..{e}")?;
            }
        }
        if let Some(b) = &self.backup {
            write!(f, "; the original is kept as {}", b.display())?;
        }
        Ok(())
    }
}

impl Dataset {
    /// Reads the intact episodes without changing the file (for readers such as `learner export`
    /// and `learner report`, which may run while a run appends): damage and a torn tail are
    /// reported, not repaired.
    ///
    /// A file of another format version is an error ([`DatasetError::Version`]), but for version
    /// 2 ([`DATASET_VERSION_WITHOUT_PLANS`]), whose plan ids read as 0.
    pub fn read(path: &Path) -> Result<(Vec<Episode>, OpenReport), DatasetError> {
        let bytes = read_all(path)?;
        let (start, version) = check_header(path, &bytes, true)?;
        let s = scan(&bytes, start, version);
        Ok((s.episodes, s.report))
    }

    /// Checks the file's header only (its first bytes): `Ok` for a dataset of this version, or
    /// none yet; the errors of [`Dataset::open`] otherwise. Nothing is written.
    pub fn check_version(path: &Path) -> Result<(), DatasetError> {
        let mut head = Vec::with_capacity(FILE_HEADER);
        match File::open(path) {
            Ok(f) => {
                f.take(FILE_HEADER as u64)
                    .read_to_end(&mut head)
                    .map_err(io(path))?;
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(io(path)(e)),
        }
        check_header(path, &head, false).map(|_| ())
    }

    /// Opens (or creates) the dataset, repairing what a crash or a bad disk left, and loads it.
    ///
    /// Whenever bytes are dropped (damage, or a torn tail that might be a complete frame with a
    /// flipped length), the original is first copied beside the file, so nothing stored is lost.
    /// A file of another format version, or one that is not a dataset, is an error and is left as
    /// it is; a new (or empty) file gets the header of [`DATASET_VERSION`].
    pub fn open(path: &Path) -> Result<(Self, OpenReport), DatasetError> {
        let bytes = read_all(path)?;
        let (start, version) = check_header(path, &bytes, false)?;
        if start == 0 {
            // A new dataset: its header, written whole (by rename) so a crash leaves none or all.
            let tmp = path.with_extension("dat.tmp");
            let mut out = File::create(&tmp).map_err(io(&tmp))?;
            out.write_all(&file_header()).map_err(io(&tmp))?;
            out.sync_all().map_err(io(&tmp))?;
            std::fs::rename(&tmp, path).map_err(io(path))?;
        }
        let Scan {
            episodes,
            good,
            mut report,
        } = scan(&bytes, start, version);
        if report.repaired() {
            let stamp = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_secs());
            let backup = path.with_extension(format!("dat.damaged-{stamp}"));
            std::fs::copy(path, &backup).map_err(io(path))?;
            report.backup = Some(backup);
        }
        if !report.damaged.is_empty() {
            // Rewrite only the intact frames (atomically, by rename).
            let tmp = path.with_extension("dat.tmp");
            let mut out = File::create(&tmp).map_err(io(&tmp))?;
            out.write_all(&file_header()).map_err(io(&tmp))?;
            for (s, e) in &good {
                out.write_all(&bytes[*s..*e]).map_err(io(&tmp))?;
            }
            out.sync_all().map_err(io(&tmp))?;
            std::fs::rename(&tmp, path).map_err(io(path))?;
        } else if report.torn_tail_bytes > 0 {
            let f = OpenOptions::new()
                .write(true)
                .open(path)
                .map_err(io(path))?;
            f.set_len((bytes.len() - report.torn_tail_bytes) as u64)
                .map_err(io(path))?;
            f.sync_all().map_err(io(path))?;
        }
        let file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(io(path))?;
        Ok((
            Self {
                path: path.to_path_buf(),
                file,
                episodes,
                buf: Vec::new(),
            },
            report,
        ))
    }

    /// Appends a record and flushes it to disk; it is in [`Dataset::episodes`] after.
    pub fn append(&mut self, rec: &EpisodeRecord) -> Result<(), DatasetError> {
        let need = episode_encoded_max(rec.steps(), rec.dx(), rec.du());
        self.buf.resize(HEADER + need, 0);
        let n = encode_episode(rec, &mut self.buf[HEADER..])
            .map_err(|e| DatasetError::Encode {
                path: self.path.clone(),
                episode_id: rec.episode_id,
                reason: e.to_string(),
            })?
            .len();
        self.buf.truncate(HEADER + n);
        encode_plan_ids(rec, &mut self.buf);
        let n = self.buf.len() - HEADER;
        let crc = crc32fast::hash(&self.buf[HEADER..HEADER + n]);
        self.buf[..4].copy_from_slice(MAGIC);
        self.buf[4..8].copy_from_slice(&(n as u32).to_le_bytes());
        self.buf[8..12].copy_from_slice(&crc.to_le_bytes());
        self.file
            .write_all(&self.buf[..HEADER + n])
            .map_err(io(&self.path))?;
        self.file.sync_data().map_err(io(&self.path))?;
        self.episodes.push(Episode::from_record(rec));
        Ok(())
    }

    /// Every stored episode, in the order stored.
    pub fn episodes(&self) -> &[Episode] {
        &self.episodes
    }

    /// Whether the episode of a request is already stored (so a replayed record is not stored
    /// twice). Keyed by the request too: a restarted controller may count episodes from 1 again.
    pub fn contains(&self, request_id: u64, episode_id: u64) -> bool {
        self.episodes
            .iter()
            .any(|e| e.request_id == request_id && e.episode_id == episode_id)
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared_types::EpisodeEnd;

    fn rec(id: u64) -> Box<EpisodeRecord> {
        let mut r = EpisodeRecord::new_boxed();
        r.episode_id = id;
        r.policy_id = 1;
        r.horizon = 10;
        r.steps = 10;
        r.dx = 3;
        r.du = 2;
        r.end = EpisodeEnd::Complete as u32;
        for t in 0..10 {
            r.x[t][0] = id as f64 + t as f64;
            r.u[t][1] = -(t as f64);
        }
        r
    }

    /// A fresh directory and the dataset path in it; the directory is removed when the returned
    /// guard drops, pass or fail.
    fn tmp(name: &str) -> (tempfile::TempDir, PathBuf) {
        let d = tempfile::Builder::new()
            .prefix(&format!("armlearn_ds_{name}_"))
            .tempdir()
            .unwrap();
        let p = d.path().join("episodes.dat");
        (d, p)
    }

    #[test]
    fn appended_episodes_survive_a_reopen() {
        let (_dir, p) = tmp("reopen");
        {
            let (mut ds, r) = Dataset::open(&p).unwrap();
            assert_eq!(r, OpenReport::default());
            for i in 0..5 {
                ds.append(&rec(i)).unwrap();
            }
        }
        let (ds, r) = Dataset::open(&p).unwrap();
        assert_eq!(r.frames, 5);
        assert!(!r.repaired());
        assert_eq!(ds.episodes()[3].x[2][0], 5.0);
        assert!(ds.contains(0, 4) && !ds.contains(0, 5) && !ds.contains(1, 4));
    }

    #[test]
    fn torn_tail_is_cut_and_the_rest_kept() {
        let (_dir, p) = tmp("torn");
        {
            let (mut ds, _) = Dataset::open(&p).unwrap();
            for i in 0..3 {
                ds.append(&rec(i)).unwrap();
            }
        }
        let full = std::fs::metadata(&p).unwrap().len();
        let f = OpenOptions::new().write(true).open(&p).unwrap();
        f.set_len(full - 17).unwrap();
        let (mut ds, r) = Dataset::open(&p).unwrap();
        assert_eq!(r.frames, 2);
        assert!(r.torn_tail_bytes > 0 && r.damaged.is_empty());
        assert!(r.backup.is_some(), "the cut bytes are kept");
        ds.append(&rec(9)).unwrap();
        drop(ds);
        let (ds, r) = Dataset::open(&p).unwrap();
        assert!(!r.repaired());
        let ids: Vec<u64> = ds.episodes().iter().map(|e| e.episode_id).collect();
        assert_eq!(ids, vec![0, 1, 9]);
    }

    #[test]
    fn flipped_bit_in_the_middle_loses_only_that_frame_and_keeps_a_backup() {
        let (_dir, p) = tmp("flip");
        {
            let (mut ds, _) = Dataset::open(&p).unwrap();
            for i in 0..4 {
                ds.append(&rec(i)).unwrap();
            }
        }
        let mut bytes = std::fs::read(&p).unwrap();
        let frame = bytes.len() / 4;
        bytes[frame + frame / 2] ^= 0x10; // inside frame 1
        std::fs::write(&p, &bytes).unwrap();
        let (ds, r) = Dataset::open(&p).unwrap();
        let ids: Vec<u64> = ds.episodes().iter().map(|e| e.episode_id).collect();
        assert_eq!(ids, vec![0, 2, 3]);
        assert_eq!(r.damaged.len(), 1);
        let backup = r.backup.unwrap();
        assert_eq!(
            std::fs::read(backup).unwrap(),
            bytes,
            "the original is kept byte for byte"
        );
    }

    #[test]
    fn reading_reports_damage_and_leaves_the_file_as_it_is() {
        let (_dir, p) = tmp("read");
        {
            let (mut ds, _) = Dataset::open(&p).unwrap();
            for i in 0..3 {
                ds.append(&rec(i)).unwrap();
            }
        }
        let mut bytes = std::fs::read(&p).unwrap();
        bytes.truncate(bytes.len() - 5);
        std::fs::write(&p, &bytes).unwrap();
        let (eps, r) = Dataset::read(&p).unwrap();
        assert_eq!(eps.len(), 2);
        assert!(r.torn_tail_bytes > 0 && r.backup.is_none());
        assert!(r.to_string().contains("2 intact episodes"), "{r}");
        assert_eq!(
            std::fs::read(&p).unwrap(),
            bytes,
            "a reader changes nothing"
        );
    }

    #[test]
    fn garbage_file_opens_empty_without_panic() {
        let (_dir, p) = tmp("garbage");
        let mut bytes = file_header().to_vec();
        bytes.extend_from_slice(b"ALEPnot a frame at all \x00\x01\x02");
        std::fs::write(&p, &bytes).unwrap();
        let (ds, r) = Dataset::open(&p).unwrap();
        assert_eq!(ds.episodes().len(), 0);
        assert!(r.repaired());
    }

    #[test]
    fn a_new_dataset_starts_with_its_header_and_version() {
        let (_dir, p) = tmp("header");
        {
            let (mut ds, _) = Dataset::open(&p).unwrap();
            ds.append(&rec(1)).unwrap();
        }
        let bytes = std::fs::read(&p).unwrap();
        assert_eq!(&bytes[..4], b"ALDS");
        assert_eq!(bytes[4..8], DATASET_VERSION.to_le_bytes());
        assert_eq!(DATASET_VERSION, 3);
        assert_eq!(&bytes[8..12], MAGIC);
    }

    /// A dataset of another version (or none: version 1) is refused by `open` and `read`, naming
    /// the file and both versions, and the file is left byte for byte.
    #[test]
    fn another_version_is_refused_naming_both_and_left_as_it_is() {
        let (_dir, p) = tmp("version");
        {
            let (mut ds, _) = Dataset::open(&p).unwrap();
            for i in 0..3 {
                ds.append(&rec(i)).unwrap();
            }
        }
        let current = std::fs::read(&p).unwrap();
        // Version 1: the same frames without the file header, as the learner wrote before.
        let old = current[FILE_HEADER..].to_vec();
        let mut newer = current.clone();
        newer[4..8].copy_from_slice(&4u32.to_le_bytes());
        for (bytes, found) in [(old, 1), (newer, 4)] {
            std::fs::write(&p, &bytes).unwrap();
            for e in [
                Dataset::open(&p).map(|_| ()).unwrap_err(),
                Dataset::read(&p).map(|_| ()).unwrap_err(),
            ] {
                assert!(
                    matches!(e, DatasetError::Version { found: f, supported: 3, .. } if f == found),
                    "{e}"
                );
                assert!(
                    e.to_string().contains(&format!(
                        "dataset {}: format version {found}, this learner reads version 3",
                        p.display()
                    )),
                    "{e}"
                );
            }
            assert_eq!(std::fs::read(&p).unwrap(), bytes, "left as it is");
            let siblings = std::fs::read_dir(p.parent().unwrap()).unwrap().count();
            assert_eq!(siblings, 1, "no backup, no temporary file");
        }
        // The current version opens with its three episodes.
        std::fs::write(&p, &current).unwrap();
        let (ds, r) = Dataset::open(&p).unwrap();
        assert_eq!((ds.episodes().len(), r.repaired()), (3, false));
    }

    /// The frames of a version-2 file: the records without their plan ids.
    fn version_2_file(records: &[Box<EpisodeRecord>]) -> Vec<u8> {
        let mut bytes = FILE_MAGIC.to_vec();
        bytes.extend_from_slice(&DATASET_VERSION_WITHOUT_PLANS.to_le_bytes());
        for r in records {
            let mut buf = vec![0u8; episode_encoded_max(r.steps(), r.dx(), r.du())];
            let payload = encode_episode(r, &mut buf).unwrap();
            bytes.extend_from_slice(MAGIC);
            bytes.extend_from_slice(&(payload.len() as u32).to_le_bytes());
            bytes.extend_from_slice(&crc32fast::hash(payload).to_le_bytes());
            bytes.extend_from_slice(payload);
        }
        bytes
    }

    /// Version 2 (before the plan ids): read with every plan id 0, refused for appending.
    #[test]
    fn a_version_2_dataset_reads_with_plan_id_0_and_is_not_appended_to() {
        let (_dir, p) = tmp("v2");
        let mut r1 = rec(1);
        // What a version-2 learner never wrote: it is not in the frame, so it reads as 0.
        r1.plan_id[3] = 9;
        let bytes = version_2_file(&[rec(0), r1]);
        std::fs::write(&p, &bytes).unwrap();
        let (eps, report) = Dataset::read(&p).unwrap();
        assert_eq!((eps.len(), report.repaired()), (2, false));
        assert!(eps.iter().all(|e| e.plan_id == vec![0; 10] && !e.planned()));
        assert_eq!(eps[1].x[2][0], 3.0);
        let e = Dataset::open(&p).map(|_| ()).unwrap_err().to_string();
        assert!(
            e.contains("format version 2, this learner reads version 3"),
            "{e}"
        );
        assert_eq!(std::fs::read(&p).unwrap(), bytes, "left as it is");
    }

    /// The per-step plan ids and the plan count survive the file; a policy-only episode stores
    /// one byte for its ids.
    #[test]
    fn plan_ids_survive_a_reopen() {
        let (_dir, p) = tmp("plans");
        let mut planned = rec(2);
        for t in 1..10 {
            planned.plan_id[t] = 100 + t as u64 / 3;
        }
        planned.plans_applied = 4;
        {
            let (mut ds, _) = Dataset::open(&p).unwrap();
            ds.append(&rec(1)).unwrap();
            ds.append(&planned).unwrap();
            assert_eq!(ds.episodes()[1].plan_id[9], 103);
        }
        let (ds, r) = Dataset::open(&p).unwrap();
        assert!(!r.repaired());
        let e = &ds.episodes()[1];
        assert_eq!(e.plan_id[..], planned.plan_id[..10]);
        assert_eq!((e.plans_applied, e.planned()), (4, true));
        assert_eq!(ds.episodes()[0].plan_id, vec![0; 10]);
        let mut a = Vec::new();
        encode_plan_ids(&rec(1), &mut a);
        assert_eq!(a, vec![0, 0]);
        // A trailer whose count is not the steps' is refused.
        let mut b = Vec::new();
        encode_plan_ids(&planned, &mut b);
        let mut short = rec(3);
        short.steps = 5;
        assert_eq!(decode_plan_ids(&b, &mut short), None);
        assert_eq!(decode_plan_ids(&b[..b.len() - 1], &mut rec(3)), None);
    }

    #[test]
    fn a_file_that_is_not_a_dataset_is_refused_and_left_as_it_is() {
        let (_dir, p) = tmp("notds");
        std::fs::write(&p, b"PK\x03\x04 a zip file").unwrap();
        let e = Dataset::open(&p).map(|_| ()).unwrap_err().to_string();
        assert!(e.contains("not an episode dataset"), "{e}");
        assert!(e.contains(&p.display().to_string()), "{e}");
        assert_eq!(std::fs::read(&p).unwrap(), b"PK\x03\x04 a zip file");
    }
}
