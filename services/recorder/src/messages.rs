//! The messages of one recording file, read from disk a chunk at a time:
//! a day's recording is never one buffer in memory (`mcap::MessageStream`
//! wants the whole file as a slice).

use std::fs::File;
use std::io::{BufReader, Read};
use std::path::Path;
use std::sync::Arc;

use mcap::McapError;
use mcap::records::Record;
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};

/// The longest record read, bytes: the recorder writes chunks of under a
/// megabyte and messages of at most a topic's 64 KiB.
pub const MAX_RECORD_BYTES: usize = 64 << 20;

/// One message as the file holds it.
#[derive(Debug, Clone)]
pub struct Message {
    /// Its channel's topic (`/terminal`, ...).
    pub topic: Arc<str>,
    /// When the recorder logged it, ns since the epoch.
    pub log_time: u64,
    /// Its body (JSON).
    pub data: Vec<u8>,
}

/// The messages of one file, in its order. An `Err` ends them: a torn
/// ending (a killed recorder's file; everything before its last whole
/// chunk came first) or an unreadable file.
pub struct Messages {
    // Buffered: between chunks the reader asks for a record header (9
    // bytes) at a time.
    file: BufReader<File>,
    /// Bytes of the file not yet read.
    left: u64,
    reader: LinearReader,
    topics: std::collections::HashMap<u16, Arc<str>>,
    ended: bool,
}

impl Messages {
    /// Opens `path`; an error if it cannot be opened or does not begin as
    /// an MCAP file.
    pub fn open(path: &Path) -> Result<Self, McapError> {
        let mut file = File::open(path)?;
        let mut magic = [0u8; 8];
        file.read_exact(&mut magic)
            .map_err(|_| McapError::BadMagic)?;
        if magic[..] != *mcap::MAGIC {
            return Err(McapError::BadMagic);
        }
        // A chunk's CRC is checked before any of its messages comes: a
        // damaged chunk yields none of them (by default they would stream
        // out and the error come after).
        let options = LinearReaderOptions::default()
            .with_skip_start_magic(true)
            .with_prevalidate_chunk_crcs(true)
            // A record's length is read before the record: past this,
            // it is damage (or a crafted file), refused before any
            // buffer of that size is made.
            .with_record_length_limit(MAX_RECORD_BYTES);
        let left = file.metadata()?.len().saturating_sub(magic.len() as u64);
        Ok(Self {
            left,
            file: BufReader::new(file),
            reader: LinearReader::new_with_options(options),
            topics: Default::default(),
            ended: false,
        })
    }
}

impl Iterator for Messages {
    type Item = Result<Message, McapError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.ended {
            return None;
        }
        let item = loop {
            let (opcode, data) = match self.reader.next_event()? {
                Err(e) => break Err(e),
                Ok(LinearReadEvent::ReadRequest(need)) => {
                    // mcap 0.24 takes a chunk header's compression length
                    // unchecked, and `insert` zero-fills what it is asked
                    // for: 2 KB of crafted file had 3 GB made resident.
                    // No request past the file's end can be met anyway.
                    if need as u64 > self.left {
                        break Err(McapError::UnexpectedEof);
                    }
                    match self.file.read(self.reader.insert(need)) {
                        Ok(n) => {
                            self.left -= n as u64;
                            self.reader.notify_read(n);
                        }
                        Err(e) => break Err(e.into()),
                    }
                    continue;
                }
                Ok(LinearReadEvent::Record { opcode, data }) => (opcode, data),
            };
            match mcap::parse_record(opcode, data) {
                Err(e) => break Err(e),
                Ok(Record::Channel(c)) => {
                    self.topics.insert(c.id, c.topic.into());
                }
                Ok(Record::Message { header, data }) => {
                    let Some(topic) = self.topics.get(&header.channel_id) else {
                        break Err(McapError::UnknownChannel(
                            header.sequence,
                            header.channel_id,
                        ));
                    };
                    break Ok(Message {
                        topic: Arc::clone(topic),
                        log_time: header.log_time,
                        data: data.into_owned(),
                    });
                }
                Ok(_) => {}
            }
        };
        self.ended = item.is_err();
        Some(item)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A file of three chunks (3, 2 and 1 messages), unfinished like a
    /// killed recorder's; the file's length after each chunk.
    fn three_chunks(path: &Path, compression: Option<mcap::Compression>) -> Vec<u64> {
        let mut writer = mcap::WriteOptions::new()
            .compression(compression)
            .create(File::create(path).unwrap())
            .unwrap();
        let channel = writer
            .add_channel(0, "/terminal", "json", &Default::default())
            .unwrap();
        let mut ends = Vec::new();
        let mut sequence = 0;
        for n in [3, 2, 1] {
            for _ in 0..n {
                let header = mcap::records::MessageHeader {
                    channel_id: channel,
                    sequence,
                    log_time: u64::from(sequence),
                    publish_time: 0,
                };
                writer
                    .write_to_known_channel(&header, format!("{{\"n\":{sequence}}}").as_bytes())
                    .unwrap();
                sequence += 1;
            }
            writer.flush().unwrap();
            ends.push(std::fs::metadata(path).unwrap().len());
        }
        // Killed: never finished.
        std::mem::forget(writer);
        ends
    }

    fn times(path: &Path) -> (Vec<u64>, bool) {
        let mut times = Vec::new();
        let mut torn = false;
        for m in Messages::open(path).unwrap() {
            match m {
                Ok(m) => {
                    assert_eq!(&*m.topic, "/terminal");
                    assert_eq!(m.data, format!("{{\"n\":{}}}", m.log_time).into_bytes());
                    times.push(m.log_time);
                }
                Err(_) => torn = true,
            }
        }
        (times, torn)
    }

    #[test]
    fn a_torn_file_reads_up_to_its_last_whole_chunk_then_ends_in_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("run.mcap");
        let ends = three_chunks(&path, Some(mcap::Compression::Zstd));
        assert_eq!(times(&path), (vec![0, 1, 2, 3, 4, 5], true));
        // Cut inside the last chunk: its message is not read.
        let file = std::fs::OpenOptions::new().write(true).open(&path).unwrap();
        file.set_len((ends[1] + ends[2]) / 2).unwrap();
        assert_eq!(times(&path), (vec![0, 1, 2, 3, 4], true));
    }

    #[test]
    fn a_chunk_whose_bytes_were_changed_yields_none_of_its_messages() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("run.mcap");
        // Uncompressed: a changed byte still decodes, only the CRC tells.
        three_chunks(&path, None);
        // The last byte of the second chunk's records (a chunk record's
        // body ends with them): its last message's body.
        let mut bytes = std::fs::read(&path).unwrap();
        let mut at = mcap::MAGIC.len();
        let mut chunks = Vec::new();
        while at + 9 <= bytes.len() {
            let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
            if bytes[at] == mcap::records::op::CHUNK {
                chunks.push(at + 9 + len - 1);
            }
            at += 9 + len;
        }
        assert_eq!(chunks.len(), 3);
        bytes[chunks[1]] ^= 0x5a;
        std::fs::write(&path, bytes).unwrap();
        assert_eq!(times(&path), (vec![0, 1, 2], true));
    }

    #[test]
    fn a_file_that_is_not_mcap_is_refused_at_open() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("run.mcap");
        std::fs::write(&path, b"not a recording at all").unwrap();
        assert!(matches!(Messages::open(&path), Err(McapError::BadMagic)));
        std::fs::write(&path, b"").unwrap();
        assert!(Messages::open(&path).is_err());
        assert!(Messages::open(&dir.path().join("missing.mcap")).is_err());
    }
}
