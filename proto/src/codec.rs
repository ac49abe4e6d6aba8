//! The one door in and out of the wire format.
//!
//! ```text
//!  byte 0   1   2         3      4 ..
//!  +---+---+---------+------+-----------------+
//!  | G | L | version | kind | postcard body   |
//!  +---+---+---------+------+-----------------+
//! ```
//!
//! The header lets a receiver refuse bytes from another program, from an
//! incompatible peer, or of the wrong message type before postcard reads a
//! single field; the body must be consumed exactly (trailing bytes mean a
//! desynchronised or newer peer).

use serde::{Serialize, de::DeserializeOwned};

/// Version of the wire format. Bump on any change an old peer would misread.
/// - 1: first version.
/// - 2: candidates carry their route and attempt; control messages.
/// - 3: physics carry the grip force.
/// - 4: candidates carry the whole part's extent; the recorder beats as
///   a member (`Stage::Recorder`).
/// - 5: control requests carry the asker's id (sent again until answered).
/// - 6: object images and candidates carry the tips' clearance.
pub const WIRE_VERSION: u8 = 7;

const MAGIC: [u8; 2] = *b"GL";

/// Bytes of header before the postcard body.
pub const HEADER_LEN: usize = 4;

/// What a message is; the fourth header byte.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum MessageKind {
    /// [`crate::ObjectImage`]
    ObjectImage = 1,
    /// [`crate::Candidate`]
    Candidate = 2,
    /// [`crate::AcceptedGrasp`]
    AcceptedGrasp = 3,
    /// [`crate::DropEvent`]
    DropEvent = 4,
    /// [`crate::MemberBeat`]
    MemberBeat = 5,
    /// [`crate::LedgerStatus`]
    LedgerStatus = 6,
    /// [`crate::Terminal`]
    Terminal = 7,
    /// [`crate::ControlRequest`]
    ControlRequest = 8,
    /// [`crate::ControlReply`]
    ControlReply = 9,
    /// [`crate::ObjectDone`]
    ObjectDone = 10,
    /// [`crate::ResendTerminals`]
    ResendTerminals = 11,
}

impl MessageKind {
    fn from_byte(b: u8) -> Option<Self> {
        Some(match b {
            1 => MessageKind::ObjectImage,
            2 => MessageKind::Candidate,
            3 => MessageKind::AcceptedGrasp,
            4 => MessageKind::DropEvent,
            5 => MessageKind::MemberBeat,
            6 => MessageKind::LedgerStatus,
            7 => MessageKind::Terminal,
            8 => MessageKind::ControlRequest,
            9 => MessageKind::ControlReply,
            10 => MessageKind::ObjectDone,
            11 => MessageKind::ResendTerminals,
            _ => return None,
        })
    }

    /// The type's name, as in the schema and the docs.
    pub fn name(self) -> &'static str {
        match self {
            MessageKind::ObjectImage => "ObjectImage",
            MessageKind::Candidate => "Candidate",
            MessageKind::AcceptedGrasp => "AcceptedGrasp",
            MessageKind::DropEvent => "DropEvent",
            MessageKind::MemberBeat => "MemberBeat",
            MessageKind::LedgerStatus => "LedgerStatus",
            MessageKind::Terminal => "Terminal",
            MessageKind::ControlRequest => "ControlRequest",
            MessageKind::ControlReply => "ControlReply",
            MessageKind::ObjectDone => "ObjectDone",
            MessageKind::ResendTerminals => "ResendTerminals",
        }
    }
}

/// A type that travels on the bus, its sizes bounded
/// ([`crate::limits`]).
pub trait Message: Serialize + DeserializeOwned + crate::limits::Limits {
    /// Its header tag.
    const KIND: MessageKind;
}

/// Why bytes could not be read as a message.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// Fewer bytes than the header.
    #[error("message of {len} bytes is shorter than the {HEADER_LEN}-byte header")]
    Truncated {
        /// Bytes received.
        len: usize,
    },
    /// The first two bytes are not `GL`.
    #[error("bytes do not start with the graspline magic \"GL\" (got {found:02x?}): not ours")]
    BadMagic {
        /// The first two bytes.
        found: [u8; 2],
    },
    /// A peer speaking another version of the wire format.
    #[error(
        "wire version {found}, this build speaks version {WIRE_VERSION}: upgrade the older peer"
    )]
    WrongVersion {
        /// The version byte received.
        found: u8,
    },
    /// A different message type than the topic carries.
    #[error("expected a {expected} message, got kind byte {found}")]
    WrongKind {
        /// The type asked for.
        expected: &'static str,
        /// The kind byte received.
        found: u8,
    },
    /// The body does not parse (truncated, corrupt or invalid values).
    #[error("corrupt {kind} body: {reason}")]
    Corrupt {
        /// The type asked for.
        kind: &'static str,
        /// What postcard or a field check said.
        reason: String,
    },
    /// A message that parses but carries more than a limit allows
    /// ([`crate::limits`]): a peer's, since ours clamp what they send.
    #[error("{kind} over a size limit: {reason}")]
    OverLimit {
        /// The type asked for.
        kind: &'static str,
        /// Which limit, by how much.
        reason: String,
    },
    /// A valid message followed by extra bytes.
    #[error("{kind} message followed by {extra} unexpected bytes (desynchronised or newer peer)")]
    TrailingBytes {
        /// The type asked for.
        kind: &'static str,
        /// Bytes left over.
        extra: usize,
    },
}

/// Why a message could not be written.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EncodeError {
    /// The buffer given to [`encode_into`] is smaller than [`encoded_len`].
    #[error("buffer of {capacity} bytes cannot hold a {needed}-byte message")]
    BufferTooSmall {
        /// Bytes needed.
        needed: usize,
        /// Bytes available.
        capacity: usize,
    },
}

/// Exact length of `message` once encoded, header included.
pub fn encoded_len<M: Message>(message: &M) -> usize {
    // Serialising into the size-counting flavour cannot fail: our messages
    // have no maps with unknown length or other postcard-unsupported shapes.
    let body = postcard::serialize_with_flavor(message, postcard::ser_flavors::Size::default())
        .expect("postcard size flavour cannot fail on graspline messages");
    HEADER_LEN + body
}

/// Encodes `message` in place into `buf` (e.g. a loaned shared-memory slice)
/// and returns the number of bytes written.
pub fn encode_into<M: Message>(message: &M, buf: &mut [u8]) -> Result<usize, EncodeError> {
    let needed = encoded_len(message);
    if buf.len() < needed {
        return Err(EncodeError::BufferTooSmall {
            needed,
            capacity: buf.len(),
        });
    }
    buf[..2].copy_from_slice(&MAGIC);
    buf[2] = WIRE_VERSION;
    buf[3] = M::KIND as u8;
    // The length check above makes this infallible.
    let body = postcard::to_slice(message, &mut buf[HEADER_LEN..needed])
        .expect("buffer was sized by encoded_len");
    Ok(HEADER_LEN + body.len())
}

/// Encodes `message` into a new buffer.
pub fn encode<M: Message>(message: &M) -> Vec<u8> {
    let mut buf = vec![0; encoded_len(message)];
    let n = encode_into(message, &mut buf).expect("buffer was sized by encoded_len");
    debug_assert_eq!(n, buf.len());
    buf
}

/// Reads the header only: which message the bytes claim to be.
pub fn peek_kind(bytes: &[u8]) -> Result<MessageKind, DecodeError> {
    let header = check_header(bytes)?;
    MessageKind::from_byte(header).ok_or(DecodeError::WrongKind {
        expected: "known",
        found: header,
    })
}

fn check_header(bytes: &[u8]) -> Result<u8, DecodeError> {
    if bytes.len() < HEADER_LEN {
        return Err(DecodeError::Truncated { len: bytes.len() });
    }
    if bytes[..2] != MAGIC {
        return Err(DecodeError::BadMagic {
            found: [bytes[0], bytes[1]],
        });
    }
    if bytes[2] != WIRE_VERSION {
        return Err(DecodeError::WrongVersion { found: bytes[2] });
    }
    Ok(bytes[3])
}

/// Decodes a message of type `M`; every malformed input is an error.
pub fn decode<M: Message>(bytes: &[u8]) -> Result<M, DecodeError> {
    let kind = check_header(bytes)?;
    let expected = M::KIND.name();
    if kind != M::KIND as u8 {
        return Err(DecodeError::WrongKind {
            expected,
            found: kind,
        });
    }
    crate::image::take_refusal();
    let (message, rest) = postcard::take_from_bytes::<M>(&bytes[HEADER_LEN..]).map_err(|e| {
        let reason = match (e, crate::image::take_refusal()) {
            (postcard::Error::SerdeDeCustom, Some(refusal)) => refusal.to_string(),
            (e, _) => e.to_string(),
        };
        DecodeError::Corrupt {
            kind: expected,
            reason,
        }
    })?;
    if !rest.is_empty() {
        return Err(DecodeError::TrailingBytes {
            kind: expected,
            extra: rest.len(),
        });
    }
    message
        .check_limits()
        .map_err(|reason| DecodeError::OverLimit {
            kind: expected,
            reason,
        })?;
    Ok(message)
}
