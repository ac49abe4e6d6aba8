//! The wire contract of graspline: every message that crosses a process
//! boundary, the topics they travel on, the reason codes of drop-outs, and
//! the one codec that turns them into bytes.
//!
//! A candidate grasp flows source -> lowering -> closing -> lifting and ends in
//! exactly one terminal event: an [`AcceptedGrasp`] or a [`DropEvent`] that
//! names the stage, a stable [`ReasonCode`] and the evidence behind it.
//!
//! ```
//! use graspline_proto::{codec, fixtures, Candidate};
//!
//! let candidate = fixtures::candidate_with_image(7, 3, 64);
//! let bytes = codec::encode(&candidate);
//! let back: Candidate = codec::decode(&bytes).unwrap();
//! assert_eq!(back, candidate);
//! ```
//!
//! The encoding is postcard behind a 4-byte header (magic, version, kind);
//! postcard is positional, so field and variant order *are* the wire
//! format: append, never reorder, and bump [`WIRE_VERSION`] when an old peer
//! could not read the new bytes.
#![warn(missing_docs)]

pub mod codec;
mod control;
pub mod fixtures;
mod ids;
mod image;
pub mod limits;
mod messages;
mod reason;
mod topic;

pub use codec::{DecodeError, EncodeError, Message, MessageKind, WIRE_VERSION};
pub use control::{
    ControlReply, ControlRequest, LedgerStatus, MemberBeat, MemberLoad, MemberState, ObjectDone,
    Outcome, ReasonCount, ResendTerminals, Terminal,
};
pub use ids::{CandidateId, ObjectId};
pub use image::{BinaryMask, ImageError, TwoChannelImage};
pub use messages::{
    AcceptedGrasp, Candidate, DEFAULT_CLEARANCE_M, DEFAULT_GRIP_FORCE_N, DropEvent, Evidence,
    GripperPose, MAX_CLEARANCE_M, MAX_GRIPPER_SPAN_M, MIN_TIP_M, Material, ObjectImage, PartExtent,
    PhysicalParams, Route, Stage, TipGeometry, Verdict, clearance_problem,
};
pub use reason::ReasonCode;
pub use topic::{Root, RootError, Topic, topics};
