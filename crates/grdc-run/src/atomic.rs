//! Crash-safe file and directory publication.
//!
//! Every file a run directory holds is written either by [`atomic_write`] (whole-file
//! replacement: a temporary file in the same directory, `fsync`, `rename`, `fsync` of the
//! directory) or appended line by line by the metrics logger. Checkpoints are whole
//! directories published by [`CheckpointStore`]: they are written into
//! `checkpoints/<step>.tmp/` and renamed to `checkpoints/<step>/` once complete, so a reader
//! never sees a half-written checkpoint and a crash leaves at most a stale `.tmp` directory,
//! which the next writer removes.
//!
//! Every checkpoint also holds `checksums.json`, written last by [`CheckpointWriter::commit`]:
//! the size and CRC32C of every other file of the checkpoint. [`CheckpointReader`] checks each
//! file it reads against it, so a flipped byte anywhere in a checkpoint (a tensor's data, a
//! digit of `trainer.json`) is refused, naming the file and both checksums.

use std::collections::BTreeMap;
use std::fs::{self, File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// Errors of atomic writes and checkpoint handling.
#[derive(Debug, thiserror::Error)]
pub enum AtomicError {
    /// An I/O operation on `path` failed.
    #[error("{op} {path}: {source}")]
    Io {
        /// What was attempted (`write`, `rename`, …).
        op: &'static str,
        /// The path concerned.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// `checkpoints/<step>/` already exists.
    #[error("checkpoint {path} already exists")]
    CheckpointExists {
        /// The existing directory.
        path: PathBuf,
    },
    /// A file name inside a checkpoint is not a plain relative name.
    #[error("invalid file name {name:?} inside checkpoint {dir}")]
    BadName {
        /// The checkpoint directory.
        dir: PathBuf,
        /// The rejected name.
        name: String,
    },
    /// A checkpoint file's content differs from what `checksums.json` recorded when the
    /// checkpoint was written.
    #[error(
        "{path}: damaged: its content has {found}, but {expected} was recorded in {CHECKSUMS_FILE} \
         when the checkpoint was written"
    )]
    ChecksumMismatch {
        /// The damaged file.
        path: PathBuf,
        /// The size and checksum recorded (`N bytes, crc32c 0x…`).
        expected: String,
        /// The size and checksum of the content read.
        found: String,
    },
    /// `checksums.json` of a checkpoint is unreadable, or does not list a file.
    #[error("{path}: {message}")]
    BadChecksums {
        /// The `checksums.json` concerned.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// `checkpoints/best.json` is not valid.
    #[error("{path}: {message}")]
    BadBestMarker {
        /// The marker file.
        path: PathBuf,
        /// The parse error.
        message: String,
    },
}

fn io(op: &'static str, path: &Path) -> impl FnOnce(std::io::Error) -> AtomicError + use<> {
    let path = path.to_path_buf();
    move |source| AtomicError::Io { op, path, source }
}

/// Replace `path` by `bytes` atomically: a reader sees either the old or the new content,
/// never a mixture, and after return the new content survives a power loss.
///
/// Writes `.<name>.tmp-<pid>` in the same directory, `fsync`s it, renames it over `path`
/// and `fsync`s the directory. The parent directory must exist. A `path` that is a device,
/// FIFO or socket (`--out /dev/stdout`, `/dev/null`) cannot be replaced and is written to
/// instead; renaming over it would put a plain file in its place.
pub fn atomic_write(path: &Path, bytes: &[u8]) -> Result<(), AtomicError> {
    if let Ok(meta) = fs::metadata(path)
        && !meta.is_file()
        && !meta.is_dir()
    {
        let mut f = OpenOptions::new().write(true).open(path).map_err(io("open", path))?;
        return f.write_all(bytes).map_err(io("write", path));
    }
    let dir = parent_dir(path);
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    {
        let mut f = File::create(&tmp).map_err(io("create", &tmp))?;
        f.write_all(bytes).map_err(io("write", &tmp))?;
        f.sync_all().map_err(io("fsync", &tmp))?;
    }
    fs::rename(&tmp, path).map_err(io("rename", path))?;
    sync_dir(&dir)
}

/// Remove the temporary files an [`atomic_write`] in `dir` left when its process died before
/// the rename (`.<name>.tmp-<pid>`); other files stay. A `dir` that does not exist is fine.
pub fn remove_stale_temp_files(dir: &Path) -> Result<(), AtomicError> {
    let Ok(entries) = fs::read_dir(dir) else { return Ok(()) };
    for entry in entries {
        let entry = entry.map_err(io("read_dir", dir))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        let stale = name.starts_with('.')
            && name.rsplit_once(".tmp-").is_some_and(|(stem, pid)| {
                stem.len() > 1 && !pid.is_empty() && pid.chars().all(|c| c.is_ascii_digit())
            });
        if stale && entry.path().is_file() {
            fs::remove_file(entry.path()).map_err(io("remove stale", &entry.path()))?;
        }
    }
    Ok(())
}

/// Remove the temporary files of [`atomic_write`]s in `dir` whose process is gone (no
/// `/proc/<pid>`): what a killed `grdc report`, `replay` or `analyse` left. Files of a writer
/// that is still running stay, so two commands writing into one directory do not disturb each
/// other. Where `/proc` does not exist nothing is removed.
pub fn remove_dead_temp_files(dir: &Path) -> Result<(), AtomicError> {
    if !Path::new("/proc/self").exists() {
        return Ok(());
    }
    let Ok(entries) = fs::read_dir(dir) else { return Ok(()) };
    for entry in entries {
        let entry = entry.map_err(io("read_dir", dir))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        let pid =
            name.strip_prefix('.').and_then(|n| n.rsplit_once(".tmp-")).and_then(|(stem, pid)| {
                (!stem.is_empty() && !pid.is_empty() && pid.chars().all(|c| c.is_ascii_digit()))
                    .then_some(pid)
            });
        let Some(pid) = pid else { continue };
        let alive = Path::new("/proc").join(pid).exists();
        if !alive && entry.path().is_file() {
            fs::remove_file(entry.path()).map_err(io("remove stale", &entry.path()))?;
        }
    }
    Ok(())
}

/// `fsync` a directory so that renames and creations inside it are durable.
pub fn sync_dir(dir: &Path) -> Result<(), AtomicError> {
    // Opening a directory read-only and calling fsync is the POSIX way; on platforms where
    // directories cannot be opened this is a no-op.
    match File::open(dir) {
        Ok(f) => match f.sync_all() {
            Ok(()) => Ok(()),
            // Some file systems refuse fsync on directories; durability then rests on them.
            Err(e) if e.kind() == std::io::ErrorKind::InvalidInput => Ok(()),
            Err(e) if e.raw_os_error() == Some(21) => Ok(()),
            Err(source) => Err(AtomicError::Io { op: "fsync", path: dir.to_path_buf(), source }),
        },
        Err(_) => Ok(()),
    }
}

fn parent_dir(path: &Path) -> PathBuf {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// The best checkpoint so far, recorded in `checkpoints/best.json`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BestMarker {
    /// Env step of the best checkpoint.
    pub env_step: u64,
    /// Its score (the evaluation metric that selected it; higher is better).
    pub score: f64,
}

/// Retention policy of [`CheckpointStore::retain`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Retention {
    /// Keep the `keep_last` newest checkpoints (at least one is always kept).
    pub keep_last: usize,
    /// Also keep the checkpoint named in `best.json`.
    pub keep_best: bool,
}

impl Default for Retention {
    fn default() -> Self {
        Self { keep_last: 3, keep_best: true }
    }
}

/// The `checkpoints/` directory of a run: one sub-directory per env step.
#[derive(Debug, Clone)]
pub struct CheckpointStore {
    dir: PathBuf,
}

const TMP_SUFFIX: &str = ".tmp";
const BEST_FILE: &str = "best.json";

impl CheckpointStore {
    /// The store rooted at `dir` (created if missing).
    pub fn open(dir: impl Into<PathBuf>) -> Result<Self, AtomicError> {
        let dir = dir.into();
        fs::create_dir_all(&dir).map_err(io("create_dir", &dir))?;
        Ok(Self { dir })
    }

    /// The root directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Path of the published checkpoint of `env_step`.
    pub fn path(&self, env_step: u64) -> PathBuf {
        self.dir.join(env_step.to_string())
    }

    /// Start writing the checkpoint of `env_step` into `<step>.tmp/`; a stale temporary
    /// directory of an earlier crash is removed first.
    pub fn begin(&self, env_step: u64) -> Result<CheckpointWriter, AtomicError> {
        let final_dir = self.path(env_step);
        if final_dir.exists() {
            return Err(AtomicError::CheckpointExists { path: final_dir });
        }
        let tmp = self.dir.join(format!("{env_step}{TMP_SUFFIX}"));
        if tmp.exists() {
            fs::remove_dir_all(&tmp).map_err(io("remove stale", &tmp))?;
        }
        fs::create_dir(&tmp).map_err(io("create_dir", &tmp))?;
        Ok(CheckpointWriter { tmp, final_dir, root: self.dir.clone(), sums: Checksums::default() })
    }

    /// Published checkpoint steps, ascending (temporary and foreign entries are ignored).
    pub fn list(&self) -> Result<Vec<u64>, AtomicError> {
        let mut steps = Vec::new();
        for entry in fs::read_dir(&self.dir).map_err(io("read_dir", &self.dir))? {
            let entry = entry.map_err(io("read_dir", &self.dir))?;
            let name = entry.file_name();
            let Some(name) = name.to_str() else { continue };
            if let Ok(step) = name.parse::<u64>()
                && entry.path().is_dir()
            {
                steps.push(step);
            }
        }
        steps.sort_unstable();
        Ok(steps)
    }

    /// The newest published checkpoint.
    pub fn latest(&self) -> Result<Option<u64>, AtomicError> {
        Ok(self.list()?.last().copied())
    }

    /// Remove temporary directories left by a crash.
    pub fn clean_stale(&self) -> Result<(), AtomicError> {
        for entry in fs::read_dir(&self.dir).map_err(io("read_dir", &self.dir))? {
            let entry = entry.map_err(io("read_dir", &self.dir))?;
            let path = entry.path();
            if path.is_dir() && path.to_string_lossy().ends_with(TMP_SUFFIX) {
                fs::remove_dir_all(&path).map_err(io("remove stale", &path))?;
            }
        }
        Ok(())
    }

    /// Record `marker` as the best checkpoint (atomically).
    pub fn set_best(&self, marker: BestMarker) -> Result<(), AtomicError> {
        let path = self.dir.join(BEST_FILE);
        let text = serde_json::to_string_pretty(&marker).map_err(|e| {
            AtomicError::BadBestMarker { path: path.clone(), message: e.to_string() }
        })?;
        atomic_write(&path, text.as_bytes())
    }

    /// Remove the record of a best checkpoint (none has been evaluated yet).
    pub fn clear_best(&self) -> Result<(), AtomicError> {
        let path = self.dir.join(BEST_FILE);
        match fs::remove_file(&path) {
            Ok(()) => sync_dir(&self.dir),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
            Err(source) => Err(AtomicError::Io { op: "remove", path, source }),
        }
    }

    /// The best checkpoint recorded so far, if any.
    pub fn best(&self) -> Result<Option<BestMarker>, AtomicError> {
        let path = self.dir.join(BEST_FILE);
        match fs::read_to_string(&path) {
            Ok(text) => serde_json::from_str(&text)
                .map(Some)
                .map_err(|e| AtomicError::BadBestMarker { path, message: e.to_string() }),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(source) => Err(AtomicError::Io { op: "read", path, source }),
        }
    }

    /// Delete every published checkpoint except the `keep_last` newest and, if asked, the
    /// best one (each renamed to `<step>.tmp/` before it is deleted). Returns the deleted
    /// steps.
    pub fn retain(&self, policy: Retention) -> Result<Vec<u64>, AtomicError> {
        self.retain_besides(policy, None)
    }

    /// [`CheckpointStore::retain`], with checkpoint `uncounted` (where given) kept and not
    /// counted among the `keep_last` newest: a checkpoint that a run wrote only because it
    /// stopped there, which an uninterrupted run would not have and which must not retire
    /// one that it keeps.
    pub fn retain_besides(
        &self,
        policy: Retention,
        uncounted: Option<u64>,
    ) -> Result<Vec<u64>, AtomicError> {
        let steps: Vec<u64> = self.list()?.into_iter().filter(|s| Some(*s) != uncounted).collect();
        let best = if policy.keep_best { self.best()?.map(|b| b.env_step) } else { None };
        let keep_from = steps.len().saturating_sub(policy.keep_last.max(1));
        let mut removed = Vec::new();
        for (i, &step) in steps.iter().enumerate() {
            if i >= keep_from || Some(step) == best {
                continue;
            }
            self.unpublish(step)?;
            removed.push(step);
        }
        if !removed.is_empty() {
            sync_dir(&self.dir)?;
        }
        Ok(removed)
    }

    /// Delete checkpoint `step` (renamed to `<step>.tmp/` first).
    pub fn retire(&self, step: u64) -> Result<(), AtomicError> {
        self.unpublish(step)?;
        sync_dir(&self.dir)
    }

    /// Unpublish checkpoint `step` (a rename), then delete it: a crash in the middle leaves
    /// a temporary directory, never a half-deleted checkpoint that looks complete.
    fn unpublish(&self, step: u64) -> Result<(), AtomicError> {
        let (path, tmp) = (self.path(step), self.dir.join(format!("{step}{TMP_SUFFIX}")));
        if tmp.exists() {
            fs::remove_dir_all(&tmp).map_err(io("remove stale", &tmp))?;
        }
        fs::rename(&path, &tmp).map_err(io("rename", &path))?;
        fs::remove_dir_all(&tmp).map_err(io("remove", &tmp))
    }
}

/// The name of the checksum manifest inside every checkpoint directory.
pub const CHECKSUMS_FILE: &str = "checksums.json";

const CHECKSUMS_SCHEMA: &str = "grdc.checksums.v1";

/// The size and checksum of one checkpoint file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FileSum {
    /// Length in bytes.
    pub bytes: u64,
    /// CRC32C (Castagnoli) of the content, written as 8 hex digits.
    #[serde(with = "hex32")]
    pub crc32c: u32,
}

/// A `u32` as a string of 8 lower-case hex digits.
mod hex32 {
    use serde::{Deserialize, Deserializer, Serializer, de::Error};

    pub fn serialize<S: Serializer>(v: &u32, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&format!("{v:08x}"))
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<u32, D::Error> {
        let text = String::deserialize(d)?;
        match text.len() == 8 {
            true => u32::from_str_radix(&text, 16).map_err(D::Error::custom),
            false => Err(D::Error::custom(format!("`{text}` is not 8 hex digits"))),
        }
    }
}

impl FileSum {
    /// The size and checksum of `content`.
    pub fn of(content: &[u8]) -> Self {
        Self { bytes: content.len() as u64, crc32c: crc32c::crc32c(content) }
    }
}

impl std::fmt::Display for FileSum {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} bytes, crc32c {:08x}", self.bytes, self.crc32c)
    }
}

/// `checksums.json`: every other file of a checkpoint by name (sorted, so that one content
/// always gives the same bytes).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Checksums {
    schema: String,
    files: BTreeMap<String, FileSum>,
}

/// A checkpoint being written; invisible to readers until [`CheckpointWriter::commit`].
#[derive(Debug)]
pub struct CheckpointWriter {
    tmp: PathBuf,
    final_dir: PathBuf,
    root: PathBuf,
    sums: Checksums,
}

impl CheckpointWriter {
    /// The temporary directory (for writers that need a path, e.g. safetensors).
    pub fn tmp_dir(&self) -> &Path {
        &self.tmp
    }

    /// Write one file of the checkpoint (`name` is a plain file name, not
    /// [`CHECKSUMS_FILE`]) and `fsync` it; its checksum goes into `checksums.json`.
    pub fn write_file(&mut self, name: &str, bytes: &[u8]) -> Result<(), AtomicError> {
        if name == CHECKSUMS_FILE {
            return Err(AtomicError::BadName { dir: self.tmp.clone(), name: name.to_string() });
        }
        self.write_raw(name, bytes)?;
        self.sums.files.insert(name.to_string(), FileSum::of(bytes));
        Ok(())
    }

    fn write_raw(&self, name: &str, bytes: &[u8]) -> Result<(), AtomicError> {
        if name.is_empty() || name.contains('/') || name.contains('\\') || name.starts_with('.') {
            return Err(AtomicError::BadName { dir: self.tmp.clone(), name: name.to_string() });
        }
        let path = self.tmp.join(name);
        let mut f = OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&path)
            .map_err(io("create", &path))?;
        f.write_all(bytes).map_err(io("write", &path))?;
        f.sync_all().map_err(io("fsync", &path))
    }

    /// Publish: write `checksums.json` (the size and CRC32C of every file written), `fsync`
    /// the temporary directory, rename it to `<step>/`, `fsync` the root.
    pub fn commit(mut self) -> Result<PathBuf, AtomicError> {
        self.sums.schema = CHECKSUMS_SCHEMA.to_string();
        let path = self.tmp.join(CHECKSUMS_FILE);
        let json = serde_json::to_vec(&self.sums)
            .map_err(|e| AtomicError::BadChecksums { path, message: e.to_string() })?;
        self.write_raw(CHECKSUMS_FILE, &json)?;
        sync_dir(&self.tmp)?;
        fs::rename(&self.tmp, &self.final_dir).map_err(io("rename", &self.final_dir))?;
        sync_dir(&self.root)?;
        Ok(self.final_dir)
    }

    /// Give up: remove the temporary directory.
    pub fn abort(self) -> Result<(), AtomicError> {
        fs::remove_dir_all(&self.tmp).map_err(io("remove", &self.tmp))
    }
}

/// Reads the files of one published checkpoint, each checked against the checkpoint's
/// `checksums.json`. A checkpoint without one (written before checkpoints carried checksums)
/// is read unchecked: [`CheckpointReader::checked`] says which.
#[derive(Debug, Clone)]
pub struct CheckpointReader {
    dir: PathBuf,
    sums: Option<Checksums>,
}

impl CheckpointReader {
    /// Open checkpoint directory `dir`: read its `checksums.json`, if any.
    pub fn open(dir: &Path) -> Result<Self, AtomicError> {
        let path = dir.join(CHECKSUMS_FILE);
        let bad = |message: String| AtomicError::BadChecksums { path: path.clone(), message };
        let sums = match fs::read(&path) {
            Ok(bytes) => {
                let sums: Checksums =
                    serde_json::from_slice(&bytes).map_err(|e| bad(e.to_string()))?;
                if sums.schema != CHECKSUMS_SCHEMA {
                    return Err(bad(format!(
                        "schema `{}`, expected `{CHECKSUMS_SCHEMA}`",
                        sums.schema
                    )));
                }
                Some(sums)
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound && dir.is_dir() => None,
            Err(source) => return Err(AtomicError::Io { op: "read", path, source }),
        };
        Ok(Self { dir: dir.to_path_buf(), sums })
    }

    /// The checkpoint directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Whether the checkpoint has checksums (every read is checked).
    pub fn checked(&self) -> bool {
        self.sums.is_some()
    }

    /// Refuse a checkpoint whose `trainer.json` says it was written with checksums
    /// (`recorded`) when none were found: its `checksums.json` was deleted, and its files
    /// cannot be checked.
    pub fn require_checksums(&self, recorded: bool) -> Result<(), AtomicError> {
        if recorded && !self.checked() {
            return Err(AtomicError::BadChecksums {
                path: self.dir.join(CHECKSUMS_FILE),
                message: "missing: the checkpoint was written with checksums, so its files \
                          cannot be checked"
                    .into(),
            });
        }
        Ok(())
    }

    /// The content of file `name` of the checkpoint, refused when its size or checksum
    /// differs from the recorded one or when the checksums do not list it.
    pub fn read(&self, name: &str) -> Result<Vec<u8>, AtomicError> {
        let path = self.dir.join(name);
        let bytes = fs::read(&path).map_err(io("read", &path))?;
        let Some(sums) = &self.sums else { return Ok(bytes) };
        let Some(&expected) = sums.files.get(name) else {
            return Err(AtomicError::BadChecksums {
                path: self.dir.join(CHECKSUMS_FILE),
                message: format!("lists no `{name}`, which the checkpoint holds"),
            });
        };
        let found = FileSum::of(&bytes);
        if found != expected {
            return Err(AtomicError::ChecksumMismatch {
                path,
                expected: expected.to_string(),
                found: found.to_string(),
            });
        }
        Ok(bytes)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[cfg(target_os = "linux")]
    #[test]
    fn temp_files_of_dead_writers_are_removed_and_those_of_live_ones_kept() {
        let tmp = tempfile::tempdir().unwrap();
        let d = tmp.path();
        let live = format!(".table.csv.tmp-{}", std::process::id());
        // PIDs stop far below this (pid_max is at most 2²²).
        let dead = ".report.md.tmp-999999999";
        for name in [live.as_str(), dead, "report.md", ".hidden", ".x.tmp-12ab"] {
            std::fs::write(d.join(name), b"x").unwrap();
        }
        remove_dead_temp_files(d).unwrap();
        let mut left: Vec<String> = std::fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        left.sort();
        let mut want = vec![live, "report.md".into(), ".hidden".into(), ".x.tmp-12ab".into()];
        want.sort();
        assert_eq!(left, want);
        remove_dead_temp_files(&d.join("missing")).unwrap();
    }

    #[test]
    fn stale_temp_files_are_removed_and_nothing_else() {
        let dir = tempfile::tempdir().unwrap();
        let names = [".run.json.tmp-4242", ".final.json.tmp-7", "run.json", ".tmp-1", ".x.tmp-1a"];
        for n in names {
            fs::write(dir.path().join(n), "x").unwrap();
        }
        remove_stale_temp_files(dir.path()).unwrap();
        let left: std::collections::BTreeSet<String> = fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        let want: std::collections::BTreeSet<String> =
            ["run.json", ".tmp-1", ".x.tmp-1a"].map(String::from).into();
        assert_eq!(left, want);
        remove_stale_temp_files(&dir.path().join("none")).unwrap();
    }

    #[cfg(unix)]
    #[test]
    fn atomic_write_streams_into_a_fifo_instead_of_replacing_it() {
        use std::os::unix::fs::FileTypeExt;
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("pipe");
        let made = std::process::Command::new("mkfifo").arg(&p).status().unwrap();
        assert!(made.success(), "mkfifo");
        let reader = {
            let p = p.clone();
            std::thread::spawn(move || fs::read(p).unwrap())
        };
        atomic_write(&p, b"page").unwrap();
        // Checked before joining: a replaced FIFO would leave the reader waiting forever.
        assert!(fs::metadata(&p).unwrap().file_type().is_fifo(), "still a FIFO");
        assert_eq!(reader.join().unwrap(), b"page");
        let names: Vec<_> =
            fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names, vec![std::ffi::OsString::from("pipe")], "no temporary file");
    }

    #[test]
    fn atomic_write_replaces_and_leaves_no_temp() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.json");
        atomic_write(&p, b"one").unwrap();
        atomic_write(&p, b"two").unwrap();
        assert_eq!(fs::read(&p).unwrap(), b"two");
        let names: Vec<_> =
            fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names.len(), 1, "{names:?}");
    }

    #[test]
    fn uncommitted_checkpoint_is_invisible_and_cleaned() {
        let dir = tempfile::tempdir().unwrap();
        let store = CheckpointStore::open(dir.path().join("checkpoints")).unwrap();
        let mut w = store.begin(100).unwrap();
        w.write_file("weights.bin", b"x").unwrap();
        assert_eq!(store.list().unwrap(), Vec::<u64>::new());
        drop(w); // simulated crash
        // a new writer for the same step replaces the stale temporary directory
        let mut w = store.begin(100).unwrap();
        w.write_file("weights.bin", b"y").unwrap();
        let p = w.commit().unwrap();
        assert_eq!(fs::read(p.join("weights.bin")).unwrap(), b"y");
        assert_eq!(store.list().unwrap(), vec![100]);
        assert!(matches!(store.begin(100), Err(AtomicError::CheckpointExists { .. })));
    }

    /// A checkpoint's files are read back as written, and one flipped byte in any of them
    /// is refused naming the file and both checksums.
    #[test]
    fn a_flipped_byte_in_a_checkpoint_file_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let store = CheckpointStore::open(dir.path()).unwrap();
        let mut w = store.begin(7).unwrap();
        w.write_file("a.bin", &[1, 2, 3, 4]).unwrap();
        w.write_file("b.json", b"{}").unwrap();
        assert!(matches!(w.write_file(CHECKSUMS_FILE, b"{}"), Err(AtomicError::BadName { .. })));
        let p = w.commit().unwrap();
        let sums = fs::read_to_string(p.join(CHECKSUMS_FILE)).unwrap();
        let want = format!(
            r#"{{"schema":"grdc.checksums.v1","files":{{"a.bin":{{"bytes":4,"crc32c":"{:08x}"}},"b.json":{{"bytes":2,"crc32c":"{:08x}"}}}}}}"#,
            crc32c::crc32c(&[1, 2, 3, 4]),
            crc32c::crc32c(b"{}")
        );
        assert_eq!(sums, want);
        let r = CheckpointReader::open(&p).unwrap();
        assert!(r.checked());
        assert_eq!(r.read("a.bin").unwrap(), [1, 2, 3, 4]);
        fs::write(p.join("a.bin"), [1, 2, 7, 4]).unwrap();
        let e = r.read("a.bin").unwrap_err().to_string();
        let (old, new) = (crc32c::crc32c(&[1, 2, 3, 4]), crc32c::crc32c(&[1, 2, 7, 4]));
        assert!(e.contains("a.bin: damaged"), "{e}");
        assert!(e.contains(&format!("{old:08x}")) && e.contains(&format!("{new:08x}")), "{e}");
        fs::write(p.join("c.bin"), b"x").unwrap();
        assert!(r.read("c.bin").unwrap_err().to_string().contains("lists no `c.bin`"));
        // A checkpoint of a build before checksums is read unchecked.
        fs::remove_file(p.join(CHECKSUMS_FILE)).unwrap();
        let r = CheckpointReader::open(&p).unwrap();
        assert!(!r.checked());
        assert_eq!(r.read("a.bin").unwrap(), [1, 2, 7, 4]);
    }

    #[test]
    fn bad_names_are_rejected() {
        let dir = tempfile::tempdir().unwrap();
        let store = CheckpointStore::open(dir.path()).unwrap();
        let mut w = store.begin(1).unwrap();
        assert!(w.write_file("../x", b"").is_err());
        assert!(w.write_file("", b"").is_err());
        w.abort().unwrap();
        assert!(store.list().unwrap().is_empty());
    }

    #[test]
    fn retention_keeps_last_and_best() {
        let dir = tempfile::tempdir().unwrap();
        let store = CheckpointStore::open(dir.path()).unwrap();
        for s in [10, 20, 30, 40, 50] {
            store.begin(s).unwrap().commit().unwrap();
        }
        store.set_best(BestMarker { env_step: 20, score: 0.9 }).unwrap();
        let removed = store.retain(Retention { keep_last: 2, keep_best: true }).unwrap();
        assert_eq!(removed, vec![10, 30]);
        assert_eq!(store.list().unwrap(), vec![20, 40, 50]);
        let removed = store.retain(Retention { keep_last: 0, keep_best: false }).unwrap();
        assert_eq!(removed, vec![20, 40]);
        assert_eq!(store.latest().unwrap(), Some(50));
        assert_eq!(store.best().unwrap().unwrap().env_step, 20);
    }

    #[test]
    fn retention_deletes_through_a_temporary_name_and_leaves_none() {
        let dir = tempfile::tempdir().unwrap();
        let store = CheckpointStore::open(dir.path()).unwrap();
        for s in [10, 20] {
            let mut w = store.begin(s).unwrap();
            w.write_file("trainer.json", b"{}").unwrap();
            w.commit().unwrap();
        }
        // A temporary directory of step 10 left by an earlier crash.
        fs::create_dir(dir.path().join("10.tmp")).unwrap();
        fs::write(dir.path().join("10.tmp/half"), b"x").unwrap();
        let removed = store.retain(Retention { keep_last: 1, keep_best: false }).unwrap();
        assert_eq!(removed, vec![10]);
        let mut left: Vec<String> = fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        left.sort();
        assert_eq!(left, vec!["20".to_string()]);
    }
}
