//! One thread per subscriber, all feeding one channel: a process waits on
//! several topics at once without polling them in turn.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::Sender;
use std::thread::JoinHandle;
use std::time::Duration;

use graspline_bus::{BusError, Subscriber};
use graspline_proto::Message;

use crate::error::PipelineError;

/// How often a pump looks at its stop flag while its topic is quiet.
const WAKE: Duration = Duration::from_millis(50);

/// Pumps `subscriber` into `tx`, each message mapped by `wrap`, until
/// `stop` is set or the receiver is gone. Undecodable messages are
/// skipped by the subscriber and added to `rejected`.
pub fn pump<M, E>(
    mut subscriber: Subscriber<M>,
    tx: Sender<E>,
    wrap: impl Fn(M) -> Option<E> + std::marker::Send + 'static,
    stop: Arc<AtomicBool>,
    rejected: Arc<AtomicU64>,
) -> JoinHandle<Result<(), BusError>>
where
    M: Message + std::marker::Send + 'static,
    E: std::marker::Send + 'static,
{
    std::thread::spawn(move || {
        let mut seen_rejected = 0;
        while !stop.load(Ordering::Relaxed) {
            let message = subscriber.recv_timeout(WAKE)?;
            let now_rejected = subscriber.stats().rejected;
            if now_rejected > seen_rejected {
                rejected.fetch_add(now_rejected - seen_rejected, Ordering::Relaxed);
                seen_rejected = now_rejected;
            }
            if let Some(event) = message.and_then(&wrap)
                && tx.send(event).is_err()
            {
                break;
            }
        }
        Ok(())
    })
}

/// A loop's helper threads: its pumps and (in a stage) its heartbeat.
/// While the loop runs, its receiver lives and `stop` is unset, so one
/// that has ended is one that failed: the loop must end with that error,
/// not run on deaf to a topic or silent to the source.
#[derive(Default)]
pub struct Helpers(Vec<(&'static str, JoinHandle<Result<(), BusError>>)>);

impl Helpers {
    /// Adds a started helper; `what` names it where it panics.
    pub fn add(&mut self, what: &'static str, thread: JoinHandle<Result<(), BusError>>) {
        self.0.push((what, thread));
    }

    /// The error of a helper that has ended, if one has.
    pub fn check(&mut self) -> Result<(), PipelineError> {
        match self.0.iter().position(|(_, t)| t.is_finished()) {
            Some(i) => {
                let (what, thread) = self.0.swap_remove(i);
                Err(PipelineError::from_join(what, thread.join()))
            }
            None => Ok(()),
        }
    }

    /// Waits for the helpers to end (after `stop` is set): the first error
    /// one of them met.
    pub fn join(self) -> Result<(), PipelineError> {
        let mut first = Ok(());
        for (what, thread) in self.0 {
            match thread.join() {
                Ok(Ok(())) => {}
                joined => first = first.and(Err(PipelineError::from_join(what, joined))),
            }
        }
        first
    }
}

#[cfg(test)]
mod tests {
    use std::sync::mpsc;

    use super::*;

    #[test]
    fn a_helper_still_running_is_no_error_and_one_that_failed_gives_its_own() {
        let (release_tx, release_rx) = mpsc::channel::<()>();
        let mut helpers = Helpers::default();
        helpers.add(
            "subscriber",
            std::thread::spawn(move || {
                let _ = release_rx.recv();
                Ok(())
            }),
        );
        assert!(helpers.check().is_ok());
        let failed = std::thread::spawn(|| Err(BusError::Interrupted));
        while !failed.is_finished() {
            std::thread::yield_now();
        }
        helpers.add("heartbeat", failed);
        let e = helpers.check().unwrap_err();
        assert!(
            matches!(e, PipelineError::Bus(BusError::Interrupted)),
            "{e}"
        );
        release_tx.send(()).unwrap();
        assert!(helpers.join().is_ok());
    }

    #[test]
    fn a_helper_that_panicked_is_named_with_its_message() {
        let mut helpers = Helpers::default();
        helpers.add(
            "heartbeat",
            std::thread::spawn(|| panic!("beat publisher gone")),
        );
        let e = helpers.join().unwrap_err();
        assert_eq!(
            e.to_string(),
            "the heartbeat thread stopped: beat publisher gone"
        );
    }
}
