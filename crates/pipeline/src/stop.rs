//! Stopping on request: SIGTERM and SIGINT set a flag the loops read, so
//! a stage finishes (drains) instead of dying mid-message; a supervised
//! process also stops when its supervisor is gone.
//!
//! A supervised process stops on its supervisor's order alone
//! ([`SUPERVISOR_STOP`]), and on its death. A SIGTERM or SIGINT that
//! reaches it comes from a signal to a whole group or cgroup (systemd's
//! stop, `kill -- -PGID`), which its supervisor got too: the supervisor
//! stops the source first and the stages once the source's work in flight
//! is terminal, so a stage that went at once would strand that work.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// Set when the process was asked to stop.
#[derive(Debug, Clone, Default)]
pub struct StopFlag {
    flag: Arc<AtomicBool>,
    parent: Option<u32>,
}

/// The signal a supervisor orders its children to stop with.
pub const SUPERVISOR_STOP: i32 = signal_hook::consts::SIGUSR1;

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
        let parent = std::env::var_os(SUPERVISED_ENV).map(|_| std::os::unix::process::parent_id());
        let group_signals = [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT];
        if parent.is_some() {
            signal_hook::flag::register(SUPERVISOR_STOP, Arc::clone(&flag))?;
            // Caught (so not fatal) and otherwise left to the supervisor.
            let ignored = Arc::new(AtomicBool::new(false));
            for signal in group_signals {
                signal_hook::flag::register(signal, Arc::clone(&ignored))?;
            }
        } else {
            for signal in group_signals {
                signal_hook::flag::register(signal, Arc::clone(&flag))?;
            }
        }
        Ok(Self { flag, parent })
    }

    /// Asks to stop.
    pub fn stop(&self) {
        self.flag.store(true, Ordering::Relaxed);
    }

    /// Whether a stop was asked for (or the supervisor died: an orphan
    /// is re-parented, so its parent id changes).
    pub fn is_set(&self) -> bool {
        if self.orphaned() {
            self.stop();
        }
        self.flag.load(Ordering::Relaxed)
    }

    /// Whether this process runs supervised and its supervisor is gone
    /// (killed, say): then what it must outlast (the recorder, the
    /// source) is for it to tell, not the supervisor.
    pub fn orphaned(&self) -> bool {
        self.parent
            .is_some_and(|parent| std::os::unix::process::parent_id() != parent)
    }

    /// The shared flag, for threads that only need to read it.
    pub fn shared(&self) -> Arc<AtomicBool> {
        Arc::clone(&self.flag)
    }
}
