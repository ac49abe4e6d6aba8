//! Step 1 of the model, Lowering: can the open gripper reach the table
//! around a candidate without touching the object? (gripper-image extreme
//! learning machine + bi-objective search, and its exact geometric twin).
//!
//! Not built yet: this crate reserves its place in the workspace and names
//! the streams it will own. See issue 4.

use graspline_proto::{Candidate, Topic, topics};

/// Candidates this stage consumes.
pub const INPUT: Topic<Candidate> = topics::LOWERING_IN;
/// Candidates it passes on, with pose and gripper image filled in.
pub const OUTPUT: Topic<Candidate> = topics::CLOSING_IN;
