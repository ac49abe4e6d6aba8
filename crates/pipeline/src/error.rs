//! Why a source or stage loop ended with an error.

use graspline_bus::BusError;
use graspline_proto::Stage;

use crate::journal::JournalError;

/// Why [`crate::run_source`] or [`crate::run_stage`] gave up.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// The bus failed: the error names the topic and the transport.
    #[error(transparent)]
    Bus(#[from] BusError),
    /// The source's journal could not be read or written at start.
    #[error(transparent)]
    Journal(#[from] JournalError),
    /// One of the process's own listening or beating threads panicked.
    #[error("the {thread} thread stopped: {why}")]
    ThreadDied {
        /// Which thread.
        thread: &'static str,
        /// Its panic message.
        why: String,
    },
    /// `run_stage` was asked to run the source, which has no input topic.
    #[error("the {} has no input topic: only a deciding stage runs as one", .0.as_str())]
    NotAStage(Stage),
}

impl PipelineError {
    /// The error of a thread that ended: its own, or its panic's message.
    pub(crate) fn from_join(
        thread: &'static str,
        joined: std::thread::Result<Result<(), BusError>>,
    ) -> Self {
        match joined {
            Ok(Err(e)) => e.into(),
            Ok(Ok(())) => Self::ThreadDied {
                thread,
                why: "it returned early".into(),
            },
            Err(panic) => Self::ThreadDied {
                thread,
                why: panic
                    .downcast_ref::<&str>()
                    .map(|s| s.to_string())
                    .or_else(|| panic.downcast_ref::<String>().cloned())
                    .unwrap_or_else(|| "it panicked".into()),
            },
        }
    }
}
