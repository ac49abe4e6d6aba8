//! One thread per subscriber, all feeding one channel: a process waits on
//! several topics at once without polling them in turn.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::Sender;
use std::thread::JoinHandle;
use std::time::Duration;

use graspline_bus::{BusError, Subscriber};
use graspline_proto::Message;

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
