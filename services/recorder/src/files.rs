//! A recording's files on disk: its segments, the names a restart and a
//! rotation take, the free space the recorder keeps, and retention.
//!
//! A recording `run.mcap` is `run.mcap`, `run-1.mcap`, `run-2.mcap`, ...
//! (a restart or a rotation writes the next number). An earlier run's
//! files are kept aside as `run.<began UTC>.mcap`, `run.<began UTC>-1.mcap`,
//! ... ([`crate::keep_earlier_run`]). Retention may delete any of these
//! but the one being written, so nothing here assumes the numbers are
//! contiguous.

use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime};

/// `path`'s stem and extension (`run`, `mcap` where it has none).
pub(crate) fn stem_and_extension(path: &Path) -> (String, String) {
    let stem = path
        .file_stem()
        .map_or("run".into(), |s| s.to_string_lossy().into_owned());
    let ext = path
        .extension()
        .map_or("mcap".into(), |s| s.to_string_lossy().into_owned());
    (stem, ext)
}

/// The folder `path` is in (`.` for a bare name).
fn folder(path: &Path) -> &Path {
    path.parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
}

/// The number of a segment's file name: 0 for `<stem>.<ext>`, N for
/// `<stem>-N.<ext>`, none for another file.
fn segment_number(name: &str, stem: &str, ext: &str) -> Option<u64> {
    let base = name.strip_suffix(ext)?.strip_suffix('.')?;
    if base == stem {
        return Some(0);
    }
    let n = base.strip_prefix(stem)?.strip_prefix('-')?;
    // `run-01` is not a name the recorder gives.
    (!n.starts_with('0') || n == "0")
        .then(|| n.parse().ok())
        .flatten()
}

/// A recording's files: `run.mcap`, then the `run-1.mcap`, `run-2.mcap`,
/// ... a restarted or rotating recorder wrote beside it, those that exist,
/// in their order (retention may have deleted the first ones).
pub fn segments(path: &Path) -> Vec<PathBuf> {
    let (stem, ext) = stem_and_extension(path);
    let mut found: Vec<(u64, PathBuf)> = std::fs::read_dir(folder(path))
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            let n = segment_number(&name, &stem, &ext)?;
            Some((n, path.with_file_name(name)))
        })
        .filter(|(_, p)| p.is_file())
        .collect();
    found.sort();
    found.into_iter().map(|(_, p)| p).collect()
}

/// The next segment's name: `run.mcap` while the recording has no file,
/// else the number after the highest (a restarted recorder never
/// overwrites its predecessor's file, nor writes before it).
pub fn fresh_path(path: &Path) -> PathBuf {
    let (stem, ext) = stem_and_extension(path);
    match segments(path)
        .last()
        .and_then(|p| segment_number(&p.file_name()?.to_string_lossy(), &stem, &ext))
    {
        None => path.to_owned(),
        Some(n) => path.with_file_name(format!("{stem}-{}.{ext}", n + 1)),
    }
}

/// Every file of the recording at `path`, its own segments and the
/// earlier runs kept beside it (`<stem>.<anything>.<ext>`).
fn family(path: &Path) -> Vec<PathBuf> {
    let (stem, ext) = stem_and_extension(path);
    let kept_prefix = format!("{stem}.");
    std::fs::read_dir(folder(path))
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            let ours = segment_number(&name, &stem, &ext).is_some()
                || (name.starts_with(&kept_prefix) && name.ends_with(&format!(".{ext}")));
            ours.then(|| path.with_file_name(name))
        })
        .filter(|p| p.is_file())
        .collect()
}

/// How much of its recordings the recorder keeps (both limits apply;
/// neither set keeps everything).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Retention {
    /// Delete files last written longer ago than this.
    pub keep_for: Option<Duration>,
    /// Delete the oldest files while all of them together are larger.
    pub keep_bytes: Option<u64>,
}

impl Retention {
    /// Whether it deletes anything at all.
    pub fn is_set(&self) -> bool {
        self.keep_for.is_some() || self.keep_bytes.is_some()
    }
}

/// Deletes what `retention` lets go of among the recording's files at
/// `path` (never `writing`), oldest first; gives the files deleted. A file
/// that cannot be deleted is said in the log and kept.
pub fn apply_retention(path: &Path, writing: &Path, retention: Retention) -> Vec<PathBuf> {
    if !retention.is_set() {
        return Vec::new();
    }
    let now = SystemTime::now();
    let mut files: Vec<(SystemTime, u64, PathBuf)> = family(path)
        .into_iter()
        .filter_map(|p| {
            let meta = std::fs::metadata(&p).ok()?;
            Some((meta.modified().ok()?, meta.len(), p))
        })
        .collect();
    files.sort();
    let mut total: u64 = files.iter().map(|(_, len, _)| len).sum();
    let mut deleted = Vec::new();
    for (modified, len, file) in files {
        if file == writing {
            continue;
        }
        let too_old = retention
            .keep_for
            .is_some_and(|keep| now.duration_since(modified).is_ok_and(|age| age > keep));
        let too_much = retention.keep_bytes.is_some_and(|keep| total > keep);
        if !(too_old || too_much) {
            continue;
        }
        match std::fs::remove_file(&file) {
            Ok(()) => {
                total -= len;
                tracing::info!("retention: deleted {}", file.display());
                deleted.push(file);
            }
            Err(e) => tracing::warn!("retention: {}: {e}", file.display()),
        }
    }
    deleted
}

/// Bytes free to an unprivileged writer on the file system of `folder`
/// (none where the system cannot say).
// The counts are u32 on some targets, u64 here.
#[allow(clippy::useless_conversion)]
pub fn free_bytes(folder: &Path) -> Option<u64> {
    let stat = nix::sys::statvfs::statvfs(folder).ok()?;
    Some(u64::from(stat.blocks_available()).saturating_mul(u64::from(stat.fragment_size())))
}

/// The folder the recording at `path` is written in.
pub fn recording_folder(path: &Path) -> &Path {
    folder(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn segment_names_are_told_from_kept_runs_and_strangers() {
        assert_eq!(segment_number("run.mcap", "run", "mcap"), Some(0));
        assert_eq!(segment_number("run-12.mcap", "run", "mcap"), Some(12));
        assert_eq!(segment_number("run-012.mcap", "run", "mcap"), None);
        assert_eq!(
            segment_number("run.2026-12-24T06-00-12Z.mcap", "run", "mcap"),
            None
        );
        assert_eq!(segment_number("run-x.mcap", "run", "mcap"), None);
        assert_eq!(segment_number("runner.mcap", "run", "mcap"), None);
        assert_eq!(segment_number("run-1.json", "run", "mcap"), None);
    }

    #[test]
    fn segments_survive_a_deleted_first_file_and_the_next_name_follows_the_last() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("run.mcap");
        assert_eq!(fresh_path(&path), path);
        for name in [
            "run-2.mcap",
            "run-10.mcap",
            "run.2026-12-24T06-00-12Z.mcap",
            "other.mcap",
        ] {
            std::fs::write(dir.path().join(name), b"x").unwrap();
        }
        let names: Vec<_> = segments(&path)
            .iter()
            .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names, ["run-2.mcap", "run-10.mcap"]);
        assert_eq!(fresh_path(&path), dir.path().join("run-11.mcap"));
    }

    #[test]
    fn retention_deletes_the_oldest_first_and_never_the_file_being_written() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("run.mcap");
        let names = [
            "run.2026-12-01T00-00-00Z.mcap",
            "run.mcap",
            "run-1.mcap",
            "run-2.mcap",
        ];
        let old = SystemTime::now() - Duration::from_secs(10 * 86_400);
        for (i, name) in names.iter().enumerate() {
            let file = std::fs::File::create(dir.path().join(name)).unwrap();
            file.set_len(1000).unwrap();
            // Oldest first, a day apart, the last ten days ago and older.
            file.set_modified(old - Duration::from_secs(86_400 * (names.len() - i) as u64))
                .unwrap();
        }
        std::fs::write(dir.path().join("other.mcap"), vec![0; 5000]).unwrap();
        let writing = dir.path().join("run-2.mcap");
        // 4,000 bytes, 2,500 kept: the two oldest go.
        let by_size = Retention {
            keep_for: None,
            keep_bytes: Some(2500),
        };
        let gone = apply_retention(&path, &writing, by_size);
        assert_eq!(gone, [dir.path().join(names[0]), dir.path().join(names[1])]);
        // By age: all but the one being written (and the stranger).
        let by_age = Retention {
            keep_for: Some(Duration::from_secs(86_400)),
            keep_bytes: None,
        };
        assert_eq!(
            apply_retention(&path, &writing, by_age),
            [dir.path().join(names[2])]
        );
        assert!(writing.exists() && dir.path().join("other.mcap").exists());
        assert!(!Retention::default().is_set());
    }
}
