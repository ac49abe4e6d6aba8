//! The recorder: every stream of a run into MCAP (Foxglove-readable), and
//! the reports that explain each drop-out from it.
//!
//! Not built yet: this crate reserves its place in the workspace. It will
//! record every entry of [`graspline_proto::topics::ALL`]. See issue 6.
