//! The source's journal: every object it admitted (with its route) and
//! every candidate it recorded, appended as it happens, so that a source
//! killed mid-run and restarted picks its ledger up where it stopped
//! instead of losing the accounting of the work in flight.
//!
//! Format: records of a 4-byte little-endian length and a postcard body.
//! A killed writer can leave a torn last record; reading stops there.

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
        })
    }

    /// Appends one record and hands it to the OS (which keeps it through a
    /// kill of this process).
    pub fn append(&mut self, entry: &Entry) -> Result<(), JournalError> {
        let body = postcard::to_stdvec(entry).expect("journal entries serialise");
        let write = |f: &mut BufWriter<File>| -> std::io::Result<()> {
            f.write_all(&(body.len() as u32).to_le_bytes())?;
            f.write_all(&body)?;
            f.flush()
        };
        write(&mut self.file).map_err(|error| JournalError {
            path: self.path.display().to_string(),
            error,
        })
    }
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
}
