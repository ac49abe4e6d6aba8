//! Step 3 of the model, Lifting: does the object stay between the tips when
//! lifted? (a CNN classifier on the 2-channel image after closing).
//!
//! Not built yet: this crate reserves its place in the workspace and names
//! the streams it will own. See issue 5.

use graspline_proto::{AcceptedGrasp, Candidate, Topic, topics};

/// Candidates this stage consumes.
pub const INPUT: Topic<Candidate> = topics::LIFTING_IN;
/// Grasps that passed all three steps.
pub const OUTPUT: Topic<AcceptedGrasp> = topics::ACCEPTED;
