//! Publishers and subscribers: byte-level ones per backend, and typed ones
//! that put the proto codec in front.

use std::marker::PhantomData;
use std::time::{Duration, Instant};

use graspline_proto::{DecodeError, Message, codec};

use crate::BusError;
use crate::iox::{IoxPublisher, IoxSubscriber};
use crate::zen::{ZenohPublisher, ZenohSubscriber};

/// Publishes bytes on one topic.
pub struct RawPublisher(pub(crate) RawPub);

pub(crate) enum RawPub {
    // Boxed: iceoryx2 ports are ~1.5 KiB, zenoh's a tenth of that.
    Iceoryx2(Box<IoxPublisher>),
    Zenoh(ZenohPublisher),
}

impl RawPublisher {
    /// The full topic name.
    pub fn topic(&self) -> &str {
        match &self.0 {
            RawPub::Iceoryx2(p) => p.topic(),
            RawPub::Zenoh(p) => p.topic(),
        }
    }

    /// Publishes a message of exactly `len` bytes that `write` produces in
    /// place (in shared memory, on iceoryx2). Blocks while a subscriber's
    /// queue is full. `write` may be called again if iceoryx2 delivered the
    /// first copy to nobody (a subscriber not yet attached).
    pub fn publish_with(&self, len: usize, write: impl Fn(&mut [u8])) -> Result<(), BusError> {
        match &self.0 {
            RawPub::Iceoryx2(p) => p.publish_with(len, write),
            RawPub::Zenoh(p) => p.publish_with(len, write),
        }
    }

    /// Publishes a copy of `bytes`.
    pub fn publish_bytes(&self, bytes: &[u8]) -> Result<(), BusError> {
        self.publish_with(bytes.len(), |buf| buf.copy_from_slice(bytes))
    }

    /// Waits until at least one subscriber is connected to this topic:
    /// messages published before then reach nobody (there is no history).
    pub fn wait_for_subscriber(&self, timeout: Duration) -> Result<(), BusError> {
        match &self.0 {
            RawPub::Iceoryx2(p) => {
                // Only at start-up: a subscriber port appears in shared
                // memory the moment it is created, so this rarely loops.
                let deadline = Instant::now() + timeout;
                while p.subscriber_count() == 0 {
                    if Instant::now() >= deadline {
                        return Err(BusError::NoSubscriber {
                            topic: p.topic().to_owned(),
                            waited: timeout,
                            peers: "this host (iceoryx2)".into(),
                        });
                    }
                    std::thread::sleep(Duration::from_millis(1));
                }
                Ok(())
            }
            RawPub::Zenoh(p) => p.wait_for_subscriber(timeout),
        }
    }
}

/// Receives bytes from one topic.
pub struct RawSubscriber(pub(crate) RawSub);

pub(crate) enum RawSub {
    Iceoryx2(Box<IoxSubscriber>),
    Zenoh(ZenohSubscriber),
}

impl RawSubscriber {
    /// The full topic name.
    pub fn topic(&self) -> &str {
        match &self.0 {
            RawSub::Iceoryx2(s) => s.topic(),
            RawSub::Zenoh(s) => s.topic(),
        }
    }

    /// Waits for the next message (until `deadline`, or for ever when
    /// `None`) and hands its bytes to `read` without copying them out of
    /// the transport's buffer. `Ok(None)` when the deadline passed.
    pub fn recv_with<R>(
        &mut self,
        deadline: Option<Instant>,
        read: impl FnOnce(&[u8]) -> R,
    ) -> Result<Option<R>, BusError> {
        match &mut self.0 {
            RawSub::Iceoryx2(s) => s.recv_with(deadline, read),
            RawSub::Zenoh(s) => s.recv_with(deadline, read),
        }
    }

    /// Waits up to `timeout` for the next message and copies it out.
    pub fn recv_bytes_timeout(&mut self, timeout: Duration) -> Result<Option<Vec<u8>>, BusError> {
        self.recv_with(Some(Instant::now() + timeout), <[u8]>::to_vec)
    }
}

/// Publishes messages of type `M`.
pub struct Publisher<M> {
    raw: RawPublisher,
    _message: PhantomData<fn(M)>,
}

impl<M: Message> Publisher<M> {
    pub(crate) fn new(raw: RawPublisher) -> Self {
        Self {
            raw,
            _message: PhantomData,
        }
    }

    /// Encodes `message` straight into the transport's buffer and sends it.
    pub fn publish(&self, message: &M) -> Result<(), BusError> {
        let len = codec::encoded_len(message);
        self.raw.publish_with(len, |buf| {
            // `buf` has exactly `len` bytes, the size `encode_into` needs.
            codec::encode_into(message, buf).expect("buffer sized by encoded_len");
        })
    }

    /// See [`RawPublisher::wait_for_subscriber`].
    pub fn wait_for_subscriber(&self, timeout: Duration) -> Result<(), BusError> {
        self.raw.wait_for_subscriber(timeout)
    }

    /// The full topic name.
    pub fn topic(&self) -> &str {
        self.raw.topic()
    }
}

/// What a subscriber has seen so far.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SubscriberStats {
    /// Messages decoded and handed out.
    pub received: u64,
    /// Payloads that failed to decode and were skipped.
    pub rejected: u64,
}

/// Receives messages of type `M`; skips and counts payloads that do not
/// decode, so one corrupt or foreign message never stops a stage.
pub struct Subscriber<M> {
    raw: RawSubscriber,
    stats: SubscriberStats,
    _message: PhantomData<fn() -> M>,
}

impl<M: Message> Subscriber<M> {
    pub(crate) fn new(raw: RawSubscriber) -> Self {
        Self {
            raw,
            stats: SubscriberStats::default(),
            _message: PhantomData,
        }
    }

    /// The next valid message, waiting at most `timeout`; `Ok(None)` if
    /// none came in time.
    pub fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<M>, BusError> {
        self.recv_deadline(Some(Instant::now() + timeout))
    }

    /// The next valid message, waiting as long as it takes.
    pub fn recv(&mut self) -> Result<M, BusError> {
        loop {
            if let Some(m) = self.recv_deadline(None)? {
                return Ok(m);
            }
        }
    }

    /// The next valid message before `deadline` (`None`: no deadline).
    pub fn recv_deadline(&mut self, deadline: Option<Instant>) -> Result<Option<M>, BusError> {
        loop {
            match self.next_deadline(deadline)? {
                None => return Ok(None),
                Some(Ok(message)) => return Ok(Some(message)),
                Some(Err(_)) => continue,
            }
        }
    }

    /// The next payload before `deadline`, decoded or refused: for callers
    /// that report rejects themselves (recorders). Rejects are counted and
    /// logged here as well.
    pub fn next_deadline(
        &mut self,
        deadline: Option<Instant>,
    ) -> Result<Option<Result<M, DecodeError>>, BusError> {
        let Some(decoded) = self.raw.recv_with(deadline, codec::decode::<M>)? else {
            return Ok(None);
        };
        match &decoded {
            Ok(_) => self.stats.received += 1,
            Err(e) => {
                self.stats.rejected += 1;
                // The 1st, 2nd, 4th, 8th...: a peer flooding junk fills
                // the log by a line per doubling, not one per message.
                if self.stats.rejected.is_power_of_two() {
                    tracing::warn!(topic = self.raw.topic(), error = %e, rejected = self.stats.rejected,
                        "skipped a payload that does not decode (said again at twice as many)");
                }
            }
        }
        Ok(Some(decoded))
    }

    /// Counts so far.
    pub fn stats(&self) -> SubscriberStats {
        self.stats
    }

    /// The full topic name.
    pub fn topic(&self) -> &str {
        self.raw.topic()
    }
}
