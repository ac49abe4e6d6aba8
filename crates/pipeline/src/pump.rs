//! One thread per subscriber, all feeding one channel: a process waits on
//! several topics at once without polling them in turn.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::thread::JoinHandle;
use std::time::Duration;

use graspline_bus::{BusError, Subscriber};
use graspline_proto::Message;

use crate::error::PipelineError;

/// How often a pump looks at its stop flag while its topic is quiet.
const WAKE: Duration = Duration::from_millis(50);

/// Events a process's pumps hold for it at most. Past that an event is
/// shed and counted, not queued: the ledger replays a candidate whose
/// record never came, and beats and progress come again anyway. Blocking
/// instead would stall the bus behind it, and could close a cycle
/// (source -> stage -> source) into a deadlock.
pub const QUEUE: usize = 8192;

/// The bounded channel the pumps of one process feed.
pub fn queue<E>() -> (SyncSender<E>, Receiver<E>) {
    std::sync::mpsc::sync_channel(QUEUE)
}

/// Pumps `subscriber` into `tx`, each message mapped by `wrap`, until
/// `stop` is set or the receiver is gone. Undecodable messages are
/// skipped by the subscriber and added to `rejected`.
pub fn pump<M, E>(
    mut subscriber: Subscriber<M>,
    tx: SyncSender<E>,
    wrap: impl Fn(M) -> Option<E> + std::marker::Send + 'static,
    stop: Arc<AtomicBool>,
    rejected: Arc<AtomicU64>,
    shed: Arc<AtomicU64>,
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
            let Some(event) = message.and_then(&wrap) else {
                continue;
            };
            match tx.try_send(event) {
                Ok(()) => {}
                Err(TrySendError::Full(_)) => {
                    let n = shed.fetch_add(1, Ordering::Relaxed) + 1;
                    if n.is_power_of_two() {
                        tracing::warn!(
                            topic = subscriber.topic(),
                            shed = n,
                            "{QUEUE} events queued: shed one (said again at twice as many)"
                        );
                    }
                }
                Err(TrySendError::Disconnected(_)) => break,
            }
        }
        Ok(())
    })
}

/// A loop's helper threads: its pumps and (in a stage) its heartbeat,
/// all stopped by one `quit` flag. While the loop runs, its receiver
/// lives and `quit` is unset, so one that has ended is one that failed:
/// the loop must end with that error, not run on deaf to a topic or
/// silent to the source. Dropped (an early return too), it stops and
/// waits for them, so that no thread goes on holding a subscriber.
pub struct Helpers {
    quit: Arc<AtomicBool>,
    shed: Arc<AtomicU64>,
    threads: Vec<(&'static str, JoinHandle<Result<(), BusError>>)>,
}

impl Helpers {
    /// Helpers that stop when `quit` is set.
    pub fn new(quit: Arc<AtomicBool>) -> Self {
        Self {
            quit,
            shed: Arc::default(),
            threads: Vec::new(),
        }
    }

    /// Starts a [`pump`] of `subscriber` into `tx`, stopped with the rest.
    pub fn pump<M, E>(
        &mut self,
        subscriber: Subscriber<M>,
        tx: &SyncSender<E>,
        wrap: impl Fn(M) -> Option<E> + std::marker::Send + 'static,
        rejected: &Arc<AtomicU64>,
    ) where
        M: Message + std::marker::Send + 'static,
        E: std::marker::Send + 'static,
    {
        let thread = pump(
            subscriber,
            tx.clone(),
            wrap,
            Arc::clone(&self.quit),
            Arc::clone(rejected),
            Arc::clone(&self.shed),
        );
        self.add("subscriber", thread);
    }

    /// Events its pumps shed, their queue full ([`QUEUE`]).
    pub fn shed(&self) -> u64 {
        self.shed.load(Ordering::Relaxed)
    }

    /// Adds a started helper; `what` names it where it panics.
    pub fn add(&mut self, what: &'static str, thread: JoinHandle<Result<(), BusError>>) {
        self.threads.push((what, thread));
    }

    /// The error of a helper that has ended, if one has.
    pub fn check(&mut self) -> Result<(), PipelineError> {
        match self.threads.iter().position(|(_, t)| t.is_finished()) {
            Some(i) => {
                let (what, thread) = self.threads.swap_remove(i);
                Err(PipelineError::from_join(what, thread.join()))
            }
            None => Ok(()),
        }
    }

    /// Stops the helpers and waits for them: the first error one of them
    /// met.
    pub fn join(mut self) -> Result<(), PipelineError> {
        self.quit.store(true, Ordering::Relaxed);
        let mut first = Ok(());
        for (what, thread) in self.threads.drain(..) {
            match thread.join() {
                Ok(Ok(())) => {}
                joined => first = first.and(Err(PipelineError::from_join(what, joined))),
            }
        }
        first
    }
}

impl Drop for Helpers {
    fn drop(&mut self) {
        self.quit.store(true, Ordering::Relaxed);
        for (_, thread) in self.threads.drain(..) {
            let _ = thread.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use std::sync::mpsc;

    use super::*;

    #[test]
    fn a_helper_still_running_is_no_error_and_one_that_failed_gives_its_own() {
        let (release_tx, release_rx) = mpsc::channel::<()>();
        let mut helpers = Helpers::new(Arc::default());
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
        let mut helpers = Helpers::new(Arc::default());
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

#[cfg(test)]
mod drop_tests {
    use super::*;

    /// An early return drops the helpers: they are told to quit and
    /// waited for, not left running with their subscribers.
    #[test]
    fn dropped_helpers_are_stopped_and_waited_for() {
        let quit = Arc::new(AtomicBool::new(false));
        let ended = Arc::new(AtomicBool::new(false));
        {
            let mut helpers = Helpers::new(Arc::clone(&quit));
            let (quit, ended) = (Arc::clone(&quit), Arc::clone(&ended));
            helpers.add(
                "subscriber",
                std::thread::spawn(move || {
                    while !quit.load(Ordering::Relaxed) {
                        std::thread::yield_now();
                    }
                    ended.store(true, Ordering::Relaxed);
                    Ok(())
                }),
            );
        }
        assert!(quit.load(Ordering::Relaxed) && ended.load(Ordering::Relaxed));
    }
}
