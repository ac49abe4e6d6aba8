//! The running pipeline's runtime, shared by every stage process: the
//! stage loop ([`stage::run_stage`]), the source's loop and its ledger
//! ([`source::run_source`], [`ledger::Ledger`]), and stopping on signals.
//!
//! How work is shared and nothing is lost (ARCHITECTURE.md, "Candidate
//! accounting"): every instance of a stage hears the stage's topic and
//! takes only the candidates the source addressed to it; instances beat
//! every 100 ms; the source follows each candidate to its one terminal
//! record and sends again what a silent member held.
#![warn(missing_docs)]

mod error;
pub mod journal;
pub mod ledger;
mod pump;
pub mod recent;
pub mod source;
pub mod stage;
mod stop;

pub use error::PipelineError;
pub use ledger::{Ledger, LedgerConfig};
pub use pump::Helpers;
pub use source::{ObjectFeed, SourceOptions, SourceReport, run_source};
pub use stage::{Decider, MemberSpec, StageOptions, StageReport, run_stage};
pub use stop::{SUPERVISED_ENV, StopFlag};
