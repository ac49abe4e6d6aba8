//! The source's journal: every object it admitted (with its route) and
//! every candidate it recorded, appended as it happens, so that a source
//! killed mid-run and restarted picks its ledger up where it stopped
//! instead of losing the accounting of the work in flight.
//!
//! Format: an 8-byte magic, then records of a 4-byte little-endian
//! length, the body's CRC-32 and a postcard body. A killed writer can
//! leave a torn last record, and a disk can damage one anywhere: a record
//! whose length, CRC or body is wrong is skipped (the reader finds the
//! next whole record after it), said in a warning, and a torn tail is cut
//! off before anything is appended after it. Admissions are synced to
//! disk as they are written, terminal records at most
//! [`SYNC_EVERY`] apart: a host that loses power loses none of the work
//! admitted, and at most that much of what was recorded (replayed, then
//! deduplicated).
//!
//! A run's journal would grow with every object it sent, and a restarted
//! source would read it all and make every object's candidates again. So
//! the source rewrites it now and then ([`Journal::rewrite`]) as one
//! [`Snapshot`]: the ledger's totals and the objects still in flight,
//! which is all a successor needs.

use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use graspline_proto::{CandidateId, ObjectImage, ReasonCode, Route, Stage};
use serde::{Deserialize, Serialize};

/// What a journal file begins with (version 2: records with a CRC).
pub const MAGIC: [u8; 8] = *b"GSPJRNL2";

/// The longest record read, bytes: a snapshot of many objects in flight,
/// each with its mask, fits; a length past it is damage.
pub const MAX_RECORD_BYTES: usize = 256 << 20;

/// The most time between a terminal record's write and its fsync.
pub const SYNC_EVERY: Duration = Duration::from_millis(50);

/// One journal record.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Entry {
    /// An object was admitted and its candidates sent along `route`.
    Admitted {
        /// The object (its candidates are made from it again on restore).
        object: ObjectImage,
        /// Where its candidates went.
        route: Route,
        /// From the source's own feed (not a client's request).
        from_feed: bool,
    },
    /// A candidate got its terminal record.
    Recorded {
        /// The candidate.
        id: CandidateId,
        /// `None`: accepted; else the stage that dropped it and why.
        dropped: Option<(Stage, ReasonCode)>,
    },
    /// Everything before, summed up: only ever a rewritten journal's first
    /// record.
    Snapshot(Box<Snapshot>),
}

/// The ledger as a rewritten journal holds it in place of the records
/// before.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Snapshot {
    /// The next terminal record's number.
    pub next_seq: u64,
    /// Objects admitted, the ones in flight included.
    pub objects_admitted: u64,
    /// Of them, how many came from the source's own feed (the feed goes on
    /// after them).
    pub from_feed: u64,
    /// Objects whose every candidate was recorded.
    pub objects_done: u64,
    /// Candidates recorded accepted.
    pub accepted: u64,
    /// Candidates recorded dropped, by stage and reason.
    pub dropped: Vec<(Stage, ReasonCode, u64)>,
    /// The objects with candidates still in flight.
    pub in_flight: Vec<InFlight>,
}

/// An object with candidates still in flight, as a [`Snapshot`] holds it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InFlight {
    /// The object (its candidates are made from it again on restore).
    pub object: ObjectImage,
    /// Where its candidates in flight went.
    pub route: Route,
    /// The indices of its candidates without a terminal record.
    pub pending: Vec<u16>,
    /// Its candidates recorded accepted so far.
    pub accepted: u16,
}

/// Why the journal could not be used.
#[derive(Debug, thiserror::Error)]
#[error("journal {path}: {error}")]
pub struct JournalError {
    path: String,
    error: std::io::Error,
}

/// An open journal, appending.
pub struct Journal {
    path: PathBuf,
    file: BufWriter<File>,
    /// Bytes appended since it was opened or last rewritten.
    appended: u64,
    /// When what is written was last synced; `None` while all of it is.
    unsynced_since: Option<Instant>,
}

impl Journal {
    /// Opens `path` for appending (created if missing).
    pub fn open(path: &Path) -> Result<Self, JournalError> {
        let err = |error| JournalError {
            path: path.display().to_string(),
            error,
        };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(err)?;
        }
        let mut file = OpenOptions::new()
            .create(true)
            .read(true)
            .append(true)
            .open(path)
            .map_err(err)?;
        let mut bytes = Vec::new();
        file.read_to_end(&mut bytes).map_err(err)?;
        if !is_journal(&bytes) {
            return Err(err(not_a_journal()));
        }
        if bytes.len() < MAGIC.len() {
            // New, or torn as it was made.
            file.set_len(0).map_err(err)?;
            file.write_all(&MAGIC).map_err(err)?;
            file.sync_all().map_err(err)?;
        } else {
            // Whatever follows the last whole record is a torn write: cut
            // it off, or the next record would follow garbage.
            let scan = scan(&bytes);
            if scan.end < bytes.len() {
                tracing::warn!(
                    "journal {}: cut off {} bytes of a torn record at its end",
                    path.display(),
                    bytes.len() - scan.end
                );
                file.set_len(scan.end as u64).map_err(err)?;
                file.sync_all().map_err(err)?;
            }
        }
        Ok(Self {
            path: path.to_owned(),
            file: BufWriter::new(file),
            appended: 0,
            unsynced_since: None,
        })
    }

    fn error(&self, error: std::io::Error) -> JournalError {
        JournalError {
            path: self.path.display().to_string(),
            error,
        }
    }

    /// Appends one record and hands it to the OS (which keeps it through a
    /// kill of this process); an admission is synced to disk at once,
    /// anything else once [`SYNC_EVERY`] has passed since the oldest
    /// unsynced write.
    pub fn append(&mut self, entry: &Entry) -> Result<(), JournalError> {
        let n = write_record(&mut self.file, entry).map_err(|e| self.error(e))?;
        self.appended += n;
        let since = *self.unsynced_since.get_or_insert_with(Instant::now);
        if matches!(entry, Entry::Admitted { .. }) || since.elapsed() >= SYNC_EVERY {
            self.sync()?;
        }
        Ok(())
    }

    /// Syncs everything written to disk.
    pub fn sync(&mut self) -> Result<(), JournalError> {
        if self.unsynced_since.take().is_some() {
            self.file.get_ref().sync_data().map_err(|e| self.error(e))?;
        }
        Ok(())
    }

    /// Bytes appended since the journal was opened or last rewritten.
    pub fn appended(&self) -> u64 {
        self.appended
    }

    /// Replaces everything in the journal by `entry` alone (a
    /// [`Snapshot`]), and appends after it from then on. The new file is
    /// written and synced beside the old one, then renamed over it: a kill
    /// at any point leaves one or the other whole.
    pub fn rewrite(&mut self, entry: &Entry) -> Result<(), JournalError> {
        let mut name = self.path.file_name().unwrap_or_default().to_owned();
        name.push(".new");
        let new = self.path.with_file_name(name);
        let written = (|| -> std::io::Result<BufWriter<File>> {
            let mut file = BufWriter::new(File::create(&new)?);
            file.write_all(&MAGIC)?;
            write_record(&mut file, entry)?;
            file.get_ref().sync_all()?;
            std::fs::rename(&new, &self.path)?;
            // The rename itself is durable once the directory is synced.
            let dir = self.path.parent().filter(|d| !d.as_os_str().is_empty());
            File::open(dir.unwrap_or(Path::new(".")))?.sync_all()?;
            Ok(file)
        })();
        match written {
            // The same open file, now under the journal's name: its
            // position is its end, and this process is its only writer.
            Ok(file) => {
                self.file = file;
                self.appended = 0;
                self.unsynced_since = None;
                Ok(())
            }
            Err(e) => {
                let _ = std::fs::remove_file(&new);
                Err(self.error(e))
            }
        }
    }
}

/// Writes one record; returns its length on disk.
fn write_record(f: &mut BufWriter<File>, entry: &Entry) -> std::io::Result<u64> {
    let body = postcard::to_stdvec(entry).expect("journal entries serialise");
    if body.len() > MAX_RECORD_BYTES {
        return Err(std::io::Error::other(format!(
            "a record of {} MiB is past the {} MiB a journal record holds",
            body.len() >> 20,
            MAX_RECORD_BYTES >> 20
        )));
    }
    f.write_all(&(body.len() as u32).to_le_bytes())?;
    f.write_all(&crc32fast::hash(&body).to_le_bytes())?;
    f.write_all(&body)?;
    f.flush()?;
    Ok(8 + body.len() as u64)
}

/// Whether `bytes` begin as a journal does (or as a part of its magic: a
/// file torn as it was made).
fn is_journal(bytes: &[u8]) -> bool {
    bytes.starts_with(&MAGIC) || MAGIC.starts_with(bytes)
}

fn not_a_journal() -> std::io::Error {
    std::io::Error::new(
        std::io::ErrorKind::InvalidData,
        "not a graspline journal of this version (move it aside to start afresh)",
    )
}

/// What a scan of a journal's bytes found.
struct Scan {
    entries: Vec<Entry>,
    /// Where the last whole record ends.
    end: usize,
    /// Bytes of damaged records skipped before it.
    skipped: usize,
}

/// The whole record at `at`, and where it ends.
fn record_at(bytes: &[u8], at: usize) -> Option<(Entry, usize)> {
    let header = bytes.get(at..at + 8)?;
    let len = u32::from_le_bytes(header[..4].try_into().expect("4 bytes")) as usize;
    let crc = u32::from_le_bytes(header[4..].try_into().expect("4 bytes"));
    if len > MAX_RECORD_BYTES {
        return None;
    }
    let body = bytes.get(at + 8..at + 8 + len)?;
    if crc32fast::hash(body) != crc {
        return None;
    }
    Some((postcard::from_bytes(body).ok()?, at + 8 + len))
}

/// Every whole record of a journal's bytes. A damaged one is skipped: the
/// scan goes on at the next offset where a whole record (its length in
/// bounds, its CRC right, its body an entry) begins.
fn scan(bytes: &[u8]) -> Scan {
    let mut out = Scan {
        entries: Vec::new(),
        end: bytes.len().min(MAGIC.len()),
        skipped: 0,
    };
    if bytes.get(..MAGIC.len()) != Some(&MAGIC[..]) {
        return out;
    }
    let mut at = MAGIC.len();
    while at < bytes.len() {
        if let Some((entry, next)) = record_at(bytes, at) {
            out.entries.push(entry);
            at = next;
            out.end = next;
            continue;
        }
        match (at + 1..bytes.len()).find(|&k| record_at(bytes, k).is_some()) {
            Some(k) => {
                out.skipped += k - at;
                at = k;
            }
            None => break,
        }
    }
    out
}

/// Reads every whole record of `path` (none if it does not exist).
pub fn read(path: &Path) -> Result<Vec<Entry>, JournalError> {
    let mut bytes = Vec::new();
    match File::open(path) {
        Ok(mut f) => f.read_to_end(&mut bytes).map_err(|error| JournalError {
            path: path.display().to_string(),
            error,
        })?,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(error) => {
            return Err(JournalError {
                path: path.display().to_string(),
                error,
            });
        }
    };
    if !is_journal(&bytes) {
        return Err(JournalError {
            path: path.display().to_string(),
            error: not_a_journal(),
        });
    }
    let scan = scan(&bytes);
    if scan.skipped > 0 {
        tracing::warn!(
            "journal {}: skipped {} bytes of damaged records; read the {} whole ones",
            path.display(),
            scan.skipped,
            scan.entries.len()
        );
    }
    Ok(scan.entries)
}

#[cfg(test)]
mod tests {
    use graspline_proto::fixtures;

    use super::*;

    #[test]
    fn records_read_back_and_a_torn_tail_is_ignored() {
        let path = std::env::temp_dir().join(format!("graspline-journal-{}", std::process::id()));
        let _ = std::fs::remove_file(&path);
        let entries = vec![
            Entry::Admitted {
                object: fixtures::object_image(3),
                route: Route {
                    lowering: 1,
                    closing: 2,
                    lifting: 3,
                },
                from_feed: true,
            },
            Entry::Recorded {
                id: fixtures::drop_event(3, 1).id,
                dropped: Some((Stage::Closing, ReasonCode::PushedOut)),
            },
        ];
        let mut j = Journal::open(&path).unwrap();
        for e in &entries {
            j.append(e).unwrap();
        }
        drop(j);
        assert_eq!(read(&path).unwrap(), entries);
        // A writer killed mid-record.
        let mut f = OpenOptions::new().append(true).open(&path).unwrap();
        f.write_all(&[200, 0, 0, 0, 1, 2]).unwrap();
        assert_eq!(read(&path).unwrap(), entries);
        std::fs::remove_file(&path).unwrap();
        assert!(read(&path).unwrap().is_empty());
    }

    fn recorded(index: u16) -> Entry {
        Entry::Recorded {
            id: CandidateId {
                object: graspline_proto::ObjectId(3),
                index,
            },
            dropped: None,
        }
    }

    /// The bytes of `entries` as records.
    fn records(entries: &[Entry]) -> Vec<u8> {
        let path = std::env::temp_dir().join(format!(
            "graspline-journal-bytes-{}-{}",
            std::process::id(),
            entries.len()
        ));
        let _ = std::fs::remove_file(&path);
        let mut j = Journal::open(&path).unwrap();
        for e in entries {
            j.append(e).unwrap();
        }
        drop(j);
        let bytes = std::fs::read(&path).unwrap();
        std::fs::remove_file(&path).unwrap();
        bytes[MAGIC.len()..].to_vec()
    }

    #[test]
    fn a_journal_torn_in_its_first_record_still_replays_what_follows() {
        let path =
            std::env::temp_dir().join(format!("graspline-journal-torn-{}", std::process::id()));
        let after: Vec<Entry> = (0..5).map(recorded).collect();
        // A first record cut short (its header and a byte of its body), and a successor's
        // records appended after it.
        let mut bytes = MAGIC.to_vec();
        bytes.extend(&records(&[recorded(99)])[..9]);
        bytes.extend(records(&after));
        std::fs::write(&path, &bytes).unwrap();
        assert_eq!(read(&path).unwrap(), after);
        // A damaged byte in a record's body: that record alone is lost.
        let mut damaged = MAGIC.to_vec();
        let body = records(&after);
        damaged.extend(&body);
        let one = body.len() / after.len();
        damaged[MAGIC.len() + one + 9] ^= 0x40;
        std::fs::write(&path, &damaged).unwrap();
        let mut expected = after.clone();
        expected.remove(1);
        assert_eq!(read(&path).unwrap(), expected);
        std::fs::remove_file(&path).unwrap();
    }

    #[test]
    fn a_torn_tail_is_cut_off_before_anything_is_appended() {
        let path =
            std::env::temp_dir().join(format!("graspline-journal-tail-{}", std::process::id()));
        let mut bytes = MAGIC.to_vec();
        bytes.extend(records(&[recorded(0)]));
        bytes.extend([200, 0, 0, 0, 1, 2, 3]);
        std::fs::write(&path, &bytes).unwrap();
        let mut j = Journal::open(&path).unwrap();
        j.append(&recorded(1)).unwrap();
        drop(j);
        assert_eq!(read(&path).unwrap(), vec![recorded(0), recorded(1)]);
        // A file that is not a journal is refused, not overwritten.
        std::fs::write(&path, b"something else entirely").unwrap();
        assert!(Journal::open(&path).is_err() && read(&path).is_err());
        assert_eq!(std::fs::read(&path).unwrap(), b"something else entirely");
        // One torn as it was made (part of its magic) starts afresh.
        std::fs::write(&path, &MAGIC[..3]).unwrap();
        Journal::open(&path).unwrap().append(&recorded(7)).unwrap();
        assert_eq!(read(&path).unwrap(), vec![recorded(7)]);
        std::fs::remove_file(&path).unwrap();
    }

    #[test]
    fn a_rewritten_journal_holds_its_snapshot_then_what_follows() {
        let path =
            std::env::temp_dir().join(format!("graspline-journal-rw-{}", std::process::id()));
        let _ = std::fs::remove_file(&path);
        let mut j = Journal::open(&path).unwrap();
        for i in 0..100 {
            j.append(&recorded(i)).unwrap();
        }
        assert!(j.appended() > 100 * 4);
        let snapshot = Entry::Snapshot(Box::new(Snapshot {
            next_seq: 100,
            objects_admitted: 1,
            from_feed: 1,
            objects_done: 0,
            accepted: 100,
            dropped: vec![(Stage::Lifting, ReasonCode::SlipsWhileLifting, 2)],
            in_flight: vec![InFlight {
                object: fixtures::object_image(3),
                route: Route::default(),
                pending: vec![100, 101],
                accepted: 100,
            }],
        }));
        j.rewrite(&snapshot).unwrap();
        assert_eq!(j.appended(), 0);
        j.append(&recorded(100)).unwrap();
        drop(j);
        assert_eq!(read(&path).unwrap(), vec![snapshot, recorded(100)]);
        let dir = std::fs::read_dir(std::env::temp_dir()).unwrap();
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        assert!(
            dir.flatten()
                .all(|e| e.file_name().to_string_lossy() != format!("{name}.new")),
            "the rewrite's file is renamed, not left beside"
        );
        std::fs::remove_file(&path).unwrap();
    }
}
