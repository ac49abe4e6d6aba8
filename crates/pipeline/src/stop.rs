//! Stopping on request: SIGTERM and SIGINT set a flag the loops read, so
//! a stage finishes (drains) instead of dying mid-message; a supervised
//! process also stops when its supervisor is gone.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// Set when the process was asked to stop.
#[derive(Debug, Clone, Default)]
pub struct StopFlag {
    flag: Arc<AtomicBool>,
    parent: Option<u32>,
}

/// Environment variable the supervisor sets on its children.
pub const SUPERVISED_ENV: &str = "GRASPLINE_SUPERVISED";

impl StopFlag {
    /// A flag only [`StopFlag::stop`] sets (in-process use and tests).
    pub fn new() -> Self {
        Self::default()
    }

    /// A flag set by SIGTERM or SIGINT, and by the death of the
    /// supervisor when this process runs under one.
    pub fn from_signals() -> std::io::Result<Self> {
        let flag = Arc::new(AtomicBool::new(false));
        for signal in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
            signal_hook::flag::register(signal, Arc::clone(&flag))?;
        }
        let parent = std::env::var_os(SUPERVISED_ENV).map(|_| std::os::unix::process::parent_id());
        Ok(Self { flag, parent })
    }

    /// Asks to stop.
    pub fn stop(&self) {
        self.flag.store(true, Ordering::Relaxed);
    }

    /// Whether a stop was asked for (or the supervisor died: an orphan
    /// is re-parented, so its parent id changes).
    pub fn is_set(&self) -> bool {
        if let Some(parent) = self.parent
            && std::os::unix::process::parent_id() != parent
        {
            self.stop();
        }
        self.flag.load(Ordering::Relaxed)
    }

    /// The shared flag, for threads that only need to read it.
    pub fn shared(&self) -> Arc<AtomicBool> {
        Arc::clone(&self.flag)
    }
}
