//! Step 2 of the model, Closing: what does the object do while the tips
//! close? A CNN reads the 2-channel gripper image after lowering and
//! predicts whether the tips stop on the part, the final opening, and the
//! part's rigid motion in the gripper frame; the image after closing is
//! then rendered from those numbers (tips at the predicted width, the
//! object channel moved rigidly), since a rigid part moves rigidly.
#![warn(missing_docs)]

pub mod after;
pub mod eval;
pub mod net;
pub mod refine;
pub mod stage;

use graspline_proto::{Candidate, Topic, topics};

/// Candidates this stage consumes.
pub const INPUT: Topic<Candidate> = topics::CLOSING_IN;
/// Candidates it passes on, carrying the image after closing.
pub const OUTPUT: Topic<Candidate> = topics::LIFTING_IN;
