//! Step 2 of the model, Closing: what does the object do while the tips
//! close? (a CNN from the 2-channel image after lowering to the image after
//! closing and the final opening width).
//!
//! Not built yet: this crate reserves its place in the workspace and names
//! the streams it will own. See issue 5.

use graspline_proto::{Candidate, Topic, topics};

/// Candidates this stage consumes.
pub const INPUT: Topic<Candidate> = topics::CLOSING_IN;
/// Candidates it passes on, carrying the image after closing.
pub const OUTPUT: Topic<Candidate> = topics::LIFTING_IN;
