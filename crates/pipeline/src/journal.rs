//! The source's journal: every object it admitted (with its route) and
//! every candidate it recorded, appended as it happens, so that a source
//! killed mid-run and restarted picks its ledger up where it stopped
//! instead of losing the accounting of the work in flight.
//!
//! Format: records of a 4-byte little-endian length and a postcard body.
//! A killed writer can leave a torn last record; reading stops there.
//!
//! A run's journal would grow with every object it sent, and a restarted
//! source would read it all and make every object's candidates again. So
//! the source rewrites it now and then ([`Journal::rewrite`]) as one
//! [`Snapshot`]: the ledger's totals and the objects still in flight,
//! which is all a successor needs.

use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Read, Write};
use std::path::{Path, PathBuf};

use graspline_proto::{CandidateId, ObjectImage, ReasonCode, Route, Stage};
use serde::{Deserialize, Serialize};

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
        let file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(err)?;
        Ok(Self {
            path: path.to_owned(),
            file: BufWriter::new(file),
            appended: 0,
        })
    }

    fn error(&self, error: std::io::Error) -> JournalError {
        JournalError {
            path: self.path.display().to_string(),
            error,
        }
    }

    /// Appends one record and hands it to the OS (which keeps it through a
    /// kill of this process).
    pub fn append(&mut self, entry: &Entry) -> Result<(), JournalError> {
        let n = write_record(&mut self.file, entry).map_err(|e| self.error(e))?;
        self.appended += n;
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
            write_record(&mut file, entry)?;
            file.get_ref().sync_all()?;
            std::fs::rename(&new, &self.path)?;
            Ok(file)
        })();
        match written {
            // The same open file, now under the journal's name: its
            // position is its end, and this process is its only writer.
            Ok(file) => {
                self.file = file;
                self.appended = 0;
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
    f.write_all(&(body.len() as u32).to_le_bytes())?;
    f.write_all(&body)?;
    f.flush()?;
    Ok(4 + body.len() as u64)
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
    let mut entries = Vec::new();
    let mut at = 0;
    while at + 4 <= bytes.len() {
        let len = u32::from_le_bytes(bytes[at..at + 4].try_into().expect("4 bytes")) as usize;
        let Some(body) = bytes.get(at + 4..at + 4 + len) else {
            break;
        };
        let Ok(entry) = postcard::from_bytes(body) else {
            break;
        };
        entries.push(entry);
        at += 4 + len;
    }
    Ok(entries)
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

    #[test]
    fn a_rewritten_journal_holds_its_snapshot_then_what_follows() {
        let path =
            std::env::temp_dir().join(format!("graspline-journal-rw-{}", std::process::id()));
        let _ = std::fs::remove_file(&path);
        let recorded = |index| Entry::Recorded {
            id: CandidateId {
                object: graspline_proto::ObjectId(3),
                index,
            },
            dropped: None,
        };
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
