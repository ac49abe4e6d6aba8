//! The simulator: the source of every label and the ground-truth twin of
//! every learned stage (object sets, planar physics of lowering, closing
//! and lifting, the ceiling and gripper cameras, datasets).
//!
//! Not built yet: this crate reserves its place in the workspace and names
//! the streams it will own. See issue 3.

use graspline_proto::{Candidate, ObjectImage, Topic, topics};

/// The objects this source publishes.
pub const OUTPUT_OBJECTS: Topic<ObjectImage> = topics::OBJECTS;
/// The candidates this source sends into the pipeline.
pub const OUTPUT_CANDIDATES: Topic<Candidate> = topics::LOWERING_IN;
