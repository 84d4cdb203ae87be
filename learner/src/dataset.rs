//! The append-only dataset of episode records: framed, checksummed, and self-repairing.
//!
//! The file starts with its header, `b"ALDS"` and the format version [`DATASET_VERSION`] (u32
//! LE); a file of another version (or one without the header: version 1) is refused, naming both
//! versions, and left as it is. Then come the frames. A frame is `b"ALEP"`, the payload length (u32 LE), the CRC-32 of the payload (u32 LE), then the
//! payload: an [`EpisodeRecord`] in the postcard encoding of `shared_types::encode`. Frames are
//! only ever appended and each append is flushed to disk (`fsync`) before it counts.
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
/// version (u32 LE), then the frames. Bump it when the file header, the frames or the record
/// encoding (`shared_types::encode::FORMAT_VERSION`) change.
pub const DATASET_VERSION: u32 = 2;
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
        }
    }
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
fn frame_at(bytes: &[u8], pos: usize, scratch: &mut EpisodeRecord) -> Result<(usize, usize), bool> {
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
        Ok(n) if n == len => Ok((start, start + len)),
        _ => Err(false),
    }
}

/// What a scan of the file's bytes found: the intact episodes, their byte ranges, the damage.
struct Scan {
    episodes: Vec<Episode>,
    good: Vec<(usize, usize)>,
    report: OpenReport,
}

fn scan(bytes: &[u8], start: usize) -> Scan {
    let mut scratch = EpisodeRecord::new_boxed();
    let mut report = OpenReport::default();
    let mut episodes = Vec::new();
    let mut good: Vec<(usize, usize)> = Vec::new();
    let mut pos = start;
    while pos < bytes.len() {
        match frame_at(bytes, pos, &mut scratch) {
            Ok((_, end)) => {
                episodes.push(Episode::from_record(&scratch));
                good.push((pos, end));
                pos = end;
            }
            Err(truncated) => {
                // Resynchronise on the next marker that starts a valid frame.
                let next = (pos + 1..bytes.len().saturating_sub(3)).find(|&p| {
                    &bytes[p..p + 4] == MAGIC && frame_at(bytes, p, &mut scratch).is_ok()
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
/// file: a new dataset).
fn check_header(path: &Path, bytes: &[u8]) -> Result<usize, DatasetError> {
    if bytes.is_empty() {
        return Ok(0);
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
    if found != DATASET_VERSION {
        return Err(DatasetError::Version {
            path: path.to_path_buf(),
            found,
            supported: DATASET_VERSION,
        });
    }
    Ok(FILE_HEADER)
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
    /// A file of another format version is an error ([`DatasetError::Version`]).
    pub fn read(path: &Path) -> Result<(Vec<Episode>, OpenReport), DatasetError> {
        let bytes = read_all(path)?;
        let s = scan(&bytes, check_header(path, &bytes)?);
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
        check_header(path, &head).map(|_| ())
    }

    /// Opens (or creates) the dataset, repairing what a crash or a bad disk left, and loads it.
    ///
    /// Whenever bytes are dropped (damage, or a torn tail that might be a complete frame with a
    /// flipped length), the original is first copied beside the file, so nothing stored is lost.
    /// A file of another format version, or one that is not a dataset, is an error and is left as
    /// it is; a new (or empty) file gets the header of [`DATASET_VERSION`].
    pub fn open(path: &Path) -> Result<(Self, OpenReport), DatasetError> {
        let bytes = read_all(path)?;
        let start = check_header(path, &bytes)?;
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
        } = scan(&bytes, start);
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
        assert_eq!(DATASET_VERSION, 2);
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
        newer[4..8].copy_from_slice(&3u32.to_le_bytes());
        for (bytes, found) in [(old, 1), (newer, 3)] {
            std::fs::write(&p, &bytes).unwrap();
            for e in [
                Dataset::open(&p).map(|_| ()).unwrap_err(),
                Dataset::read(&p).map(|_| ()).unwrap_err(),
            ] {
                assert!(
                    matches!(e, DatasetError::Version { found: f, supported: 2, .. } if f == found),
                    "{e}"
                );
                assert!(
                    e.to_string().contains(&format!(
                        "dataset {}: format version {found}, this learner reads version 2",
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
