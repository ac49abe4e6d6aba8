//! iceoryx2 backend: one node per process, one publish-subscribe service of
//! byte slices per topic, paired with an event service of the same name so
//! that subscribers can sleep until something arrives.

use std::time::{Duration, Instant};

use iceoryx2::node::NodeView;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::subscriber::{Subscriber, SubscriberCreateError};
use iceoryx2::port::{BackpressureAction, BackpressureInfo};
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;

use crate::presence::Peer;
use crate::{BusConfig, BusError};

type Svc = ipc_threadsafe::Service;

/// Event id a topic's event service raises when a notifier (that is, a
/// publisher) is created. Data notifications use the default id 0.
const PUBLISHER_APPEARED: EventId = EventId::new(1);

/// A port refused because its topic holds its maximum: how many, and what
/// counts (`BusConfig::max_publishers`, `max_subscribers`).
fn full(topic: &str, e: impl std::fmt::Debug, max: usize, ports: &str) -> BusError {
    BusError::iox(
        topic,
        format_args!(
            "{e:?}: the topic has its {max} {ports} on this host already (every stage instance has one, twice as many while a swap drains the old ones)"
        ),
    )
}

pub(crate) struct IoxBus {
    node: Node<Svc>,
    config: BusConfig,
}

/// The resource-file prefix for a root: distinct roots share nothing, not
/// even the node list, which is what isolates concurrent tests.
fn file_prefix(config: &BusConfig) -> String {
    format!("gl_{}_", config.root.as_str().replace('/', "."))
}

/// A root's files but its node counter: in /dev/shm, and in iceoryx2's
/// node and service directories (a node's monitor, its directory of tags).
pub(crate) fn root_files(config: &BusConfig) -> Vec<String> {
    let prefix = file_prefix(config);
    let names = |dir: &std::path::Path| -> Vec<(String, std::path::PathBuf)> {
        std::fs::read_dir(dir)
            .into_iter()
            .flatten()
            .flatten()
            .map(|e| (e.file_name().to_string_lossy().into_owned(), e.path()))
            .collect()
    };
    let mut files: Vec<String> = names("/dev/shm".as_ref())
        .into_iter()
        .filter(|(f, _)| f.starts_with(&prefix) && !f.ends_with(".global_mgmt"))
        .map(|(_, path)| path.display().to_string())
        .collect();
    let Ok(iox) = root_config(config) else {
        return files;
    };
    for dir in [iox.global.node_dir(), iox.global.service_dir()] {
        for (name, path) in names(dir.as_str().as_ref()) {
            if name.starts_with(&prefix) {
                files.push(path.display().to_string());
            } else if path.is_dir() {
                // A node's own directory is named by its id alone.
                files.extend(
                    names(&path)
                        .into_iter()
                        .filter(|(f, _)| f.starts_with(&prefix))
                        .map(|(_, p)| p.display().to_string()),
                );
            }
        }
    }
    files
}

/// iceoryx2's configuration for a root: its own resource prefix.
fn root_config(config: &BusConfig) -> Result<Config, BusError> {
    let mut iox_config = Config::global_config().clone();
    let prefix = file_prefix(config);
    iox_config.global.prefix = FileName::new(prefix.as_bytes())
        .map_err(|e| BusError::Config(format!("iceoryx2 prefix {prefix:?}: {e:?}")))?;
    Ok(iox_config)
}

/// How many dead nodes `config`'s root lists.
fn dead_nodes(config: &Config) -> u64 {
    let mut dead = 0;
    let _ = Node::<Svc>::list(config, |state| {
        if let NodeState::Dead(_) = state {
            dead += 1;
        }
        CallbackProgression::Continue
    });
    dead
}

/// Removes the dead nodes that iceoryx2 (0.10) cannot: when a dead node's
/// directory holds a file its cleanup does not remove (a port tag left by
/// a process killed as it stopped; eclipse-iceoryx/iceoryx2#1967), the
/// cleanup deletes the node's ports and details, leaves the directory and
/// the node's monitor, and reports the node cleaned. Every later cleanup
/// looks for the node under the default prefix, since only the details
/// said which, and fails: the node stays dead, with its root's node
/// counter, for good. What is left of it, the monitor files and the
/// directory, goes here.
fn remove_undead_nodes(config: &Config) {
    let mut undead = Vec::new();
    let _ = Node::<Svc>::list(config, |state| {
        // Dead: its process is gone (or another one is cleaning it up
        // and will find its files gone), so nothing else writes them.
        if let NodeState::Dead(view) = &state
            && view.details().is_none()
        {
            undead.push(view.id().value());
        }
        CallbackProgression::Continue
    });
    let nodes = std::path::PathBuf::from(config.global.node_dir().as_str());
    let prefix = config.global.prefix.as_str();
    let mut removed = 0;
    for id in undead {
        let own = nodes.join(id.to_string());
        for entry in std::fs::read_dir(&own).into_iter().flatten().flatten() {
            if entry.file_name().to_string_lossy().starts_with(prefix) {
                let _ = std::fs::remove_file(entry.path());
            }
        }
        let _ = std::fs::remove_dir(&own);
        // The monitor token and its lock and context files.
        let monitor = format!("{prefix}{id}{}", config.global.node.monitor_suffix.as_str());
        for entry in std::fs::read_dir(&nodes).into_iter().flatten().flatten() {
            if entry.file_name().to_string_lossy().starts_with(&monitor) {
                let _ = std::fs::remove_file(entry.path());
            }
        }
        if !own.exists() {
            removed += 1;
        }
    }
    if removed > 0 {
        tracing::info!(
            removed,
            "removed dead iceoryx2 nodes that iceoryx2 could not"
        );
    }
}

/// Removes iceoryx2's per-prefix node counter of a root (16 bytes in
/// /dev/shm that outlive the last node by design) once no node of the
/// root is left, alive or dead (the dead ones iceoryx2 cannot remove are
/// removed first). Returns whether it removed it.
pub(crate) fn remove_root_counter(config: &BusConfig) -> bool {
    let Ok(iox_config) = root_config(config) else {
        return false;
    };
    let prefix = file_prefix(config);
    remove_undead_nodes(&iox_config);
    let mut nodes = 0;
    let _ = Node::<Svc>::list(&iox_config, |_| {
        nodes += 1;
        CallbackProgression::Continue
    });
    if nodes > 0 {
        return false;
    }
    let Ok(entries) = std::fs::read_dir("/dev/shm") else {
        return false;
    };
    let mut removed = false;
    for entry in entries.flatten() {
        let file = entry.file_name().to_string_lossy().into_owned();
        if file.starts_with(&prefix) && file.ends_with(".global_mgmt") {
            removed |= std::fs::remove_file(entry.path()).is_ok();
        }
    }
    removed
}

impl IoxBus {
    pub(crate) fn open(config: &BusConfig, node_name: &str) -> Result<Self, BusError> {
        // iceoryx2 logs to stdout at warning level by default, which would
        // mix with our tables; IOX2_LOG_LEVEL still overrides.
        set_log_level_from_env_or(LogLevel::Error);
        let iox_config = root_config(config)?;
        let name = NodeName::new(node_name).map_err(|_| BusError::BadNodeName(node_name.into()))?;
        // Signals keep their default meaning (terminate): a stage that is
        // killed leaves resources that the next node's creation reaps
        // (`cleanup_dead_nodes_on_creation` is on in iceoryx2's defaults).
        let node = NodeBuilder::new()
            .name(&name)
            .config(&iox_config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Svc>()
            .map_err(|e| BusError::iox(node_name, e))?;
        Ok(Self {
            node,
            config: config.clone(),
        })
    }

    fn service_name(topic: &str) -> Result<ServiceName, BusError> {
        ServiceName::new(topic).map_err(|e| BusError::iox(topic, e))
    }

    fn pubsub(&self, topic: &str) -> Result<PubSubFactory<Svc, [u8], ()>, BusError> {
        let c = &self.config;
        self.node
            .service_builder(&Self::service_name(topic)?)
            .publish_subscribe::<[u8]>()
            // The defaults overwrite the oldest sample when a 2-deep queue
            // fills; we block the publisher instead (see `publisher`).
            .enable_safe_overflow(false)
            .subscriber_max_buffer_size(c.queue_depth)
            .history_size(0)
            .max_publishers(c.max_publishers)
            .max_subscribers(c.max_subscribers)
            .max_nodes(c.max_publishers + c.max_subscribers)
            .open_or_create()
            .map_err(|e| BusError::iox(topic, e))
    }

    fn event(
        &self,
        topic: &str,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<Svc>, BusError> {
        let c = &self.config;
        self.node
            .service_builder(&Self::service_name(topic)?)
            .event()
            // Wakes subscribers when a publisher appears, so that they
            // attach to it before its first messages fill their queue.
            .notifier_created_event(PUBLISHER_APPEARED)
            .max_notifiers(c.max_publishers)
            .max_listeners(c.max_subscribers)
            .max_nodes(c.max_publishers + c.max_subscribers)
            .open_or_create()
            .map_err(|e| BusError::iox(topic, e))
    }

    pub(crate) fn publisher(&self, topic: &str) -> Result<IoxPublisher, BusError> {
        let service = self.pubsub(topic)?;
        let stall = self.config.stall_timeout;
        let watch = DeadReceiverWatch {
            service: self.pubsub(topic)?,
            config: self.node.config().clone(),
            last_check: std::sync::Mutex::new(None),
        };
        let publisher = service
            .publisher_builder()
            // Static, not growing: iceoryx2 drops ("Lost chunk") a sample
            // whose publisher reallocated its segment and exited before the
            // subscriber mapped the new one. A fixed maximum never moves.
            .initial_max_slice_len(self.config.max_message_bytes)
            .allocation_strategy(AllocationStrategy::Static)
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            // Wait (iceoryx2 spins, then yields, then sleeps) while a
            // subscriber is full; give up loudly after the stall timeout.
            .set_backpressure_handler(move |info: &BackpressureInfo| {
                // A subscriber of a killed process never drains: once its
                // node is reaped its port leaves the service, and the data
                // meant for it is dropped (the process is gone) instead of
                // stalling every live receiver behind it.
                if watch.receiver_gone(info) {
                    return BackpressureAction::DiscardData;
                }
                if info.elapsed_time < stall {
                    BackpressureAction::Retry
                } else {
                    BackpressureAction::DiscardDataAndFail
                }
            })
            .create()
            .map_err(|e| match e {
                PublisherCreateError::ExceedsMaxSupportedPublishers => {
                    full(topic, e, self.config.max_publishers, "publishers")
                }
                e => BusError::iox(topic, e),
            })?;
        let notifier = self
            .event(topic)?
            .notifier_builder()
            .create()
            .map_err(|e| BusError::iox(topic, e))?;
        Ok(IoxPublisher {
            topic: topic.to_owned(),
            max_len: self.config.max_message_bytes,
            service,
            publisher,
            notifier,
            stall,
        })
    }

    pub(crate) fn subscriber(&self, topic: &str) -> Result<IoxSubscriber, BusError> {
        let service = self.pubsub(topic)?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(self.config.queue_depth)
            .create()
            .map_err(|e| match e {
                SubscriberCreateError::ExceedsMaxSupportedSubscribers => {
                    full(topic, e, self.config.max_subscribers, "subscribers")
                }
                e => BusError::iox(topic, e),
            })?;
        let listener = self
            .event(topic)?
            .listener_builder()
            .create()
            .map_err(|e| BusError::iox(topic, e))?;
        Ok(IoxSubscriber {
            topic: topic.to_owned(),
            spin: self.config.spin_before_block,
            subscriber,
            listener,
        })
    }

    pub(crate) fn alive_peers(&self) -> Result<Vec<Peer>, BusError> {
        let mut peers = Vec::new();
        // iceoryx2 reaches only this host's processes.
        let host = crate::presence::host_name();
        Node::<Svc>::list(self.node.config(), |state| {
            if let NodeState::Alive(view) = state
                && let Some(details) = view.details()
            {
                peers.push(Peer {
                    name: details.name().as_str().to_owned(),
                    host: host.clone(),
                    process_id: Some(details.process_id().value() as u32),
                });
            }
            CallbackProgression::Continue
        })
        .map_err(|e| BusError::iox("node list", e))?;
        peers.sort_by(|a, b| a.name.cmp(&b.name));
        Ok(peers)
    }

    pub(crate) fn reap_dead_nodes(&self) -> u64 {
        let config = self.node.config();
        let before = dead_nodes(config);
        // iceoryx2 counts a node it cleaned but could not remove (see
        // `remove_undead_nodes`) as cleaned: the count is of nodes gone.
        self.node.try_cleanup_dead_nodes();
        remove_undead_nodes(config);
        let after = dead_nodes(config);
        if after > 0 {
            tracing::warn!(left = after, "could not clean up some dead iceoryx2 nodes");
        }
        before.saturating_sub(after)
    }
}

/// Finds out, at most every half second of a blocked send, whether the
/// full receiver belongs to a dead process.
struct DeadReceiverWatch {
    service: PubSubFactory<Svc, [u8], ()>,
    config: Config,
    last_check: std::sync::Mutex<Option<Instant>>,
}

/// A live subscriber drains its queue within this long.
const DEAD_CHECK_AFTER: Duration = Duration::from_millis(500);

impl DeadReceiverWatch {
    fn receiver_gone(&self, info: &BackpressureInfo) -> bool {
        if info.elapsed_time < DEAD_CHECK_AFTER {
            return false;
        }
        {
            let Ok(mut last) = self.last_check.lock() else {
                return false;
            };
            if last.is_some_and(|t| t.elapsed() < DEAD_CHECK_AFTER) {
                return false;
            }
            *last = Some(Instant::now());
        }
        // Reaping is what removes a dead node's ports from the service.
        let _ = Node::<Svc>::list(&self.config, |state| {
            if let NodeState::Dead(view) = state {
                let _ = view.try_remove_stale_resources();
            }
            CallbackProgression::Continue
        });
        let mut present = false;
        self.service.dynamic_config().list_subscribers(|d| {
            if d.subscriber_id.value() == info.receiver_port_id {
                present = true;
                CallbackProgression::Stop
            } else {
                CallbackProgression::Continue
            }
        });
        !present
    }
}

pub(crate) struct IoxPublisher {
    topic: String,
    max_len: usize,
    service: PubSubFactory<Svc, [u8], ()>,
    publisher: Publisher<Svc, [u8], ()>,
    notifier: Notifier<Svc>,
    stall: Duration,
}

impl IoxPublisher {
    pub(crate) fn topic(&self) -> &str {
        &self.topic
    }

    /// Loans `len` bytes of shared memory, lets `write` fill them in place,
    /// sends, and wakes the subscribers.
    pub(crate) fn publish_with(
        &self,
        len: usize,
        write: impl Fn(&mut [u8]),
    ) -> Result<(), BusError> {
        if len > self.max_len {
            return Err(BusError::MessageTooLarge {
                topic: self.topic.clone(),
                len,
                max: self.max_len,
            });
        }
        let started = Instant::now();
        loop {
            let expected = self.subscriber_count();
            let sample = self
                .publisher
                .loan_slice_uninit(len)
                .map_err(|e| BusError::iox(&self.topic, e))?;
            // Zeroing first keeps this safe Rust; it is a memset beside the
            // copy the encoder makes anyway.
            let mut sample = sample.write_from_fn(|_| 0u8);
            write(sample.payload_mut());
            let delivered = sample.send().map_err(|e| match e {
                iceoryx2::port::SendError::UnableToDeliver => BusError::Stalled {
                    topic: self.topic.clone(),
                    waited: self.stall,
                },
                e => BusError::iox(&self.topic, e),
            })?;
            self.notifier
                .notify()
                .map_err(|e| BusError::iox(&self.topic, e))?;
            // A receiver of a dead process may have left during the send.
            if delivered >= expected || delivered >= self.subscriber_count() {
                return Ok(());
            }
            // iceoryx2 silently skips a subscriber whose queue is full while
            // it has not yet attached to this publisher (it attaches on its
            // next receive, which the notification above prompts). Nobody
            // got this copy, so sending it again duplicates nothing.
            if delivered > 0 {
                return Err(BusError::PartialDelivery {
                    topic: self.topic.clone(),
                    delivered,
                    subscribers: expected,
                });
            }
            if started.elapsed() >= self.stall {
                return Err(BusError::Stalled {
                    topic: self.topic.clone(),
                    waited: self.stall,
                });
            }
            std::thread::yield_now();
        }
    }

    pub(crate) fn subscriber_count(&self) -> usize {
        self.service.dynamic_config().number_of_subscribers()
    }
}

pub(crate) struct IoxSubscriber {
    topic: String,
    spin: Duration,
    subscriber: Subscriber<Svc, [u8], ()>,
    listener: Listener<Svc>,
}

impl IoxSubscriber {
    pub(crate) fn topic(&self) -> &str {
        &self.topic
    }

    /// Hands the next message's bytes, still in shared memory, to `read`.
    /// Sleeps on the event service while the queue is empty; `None` once
    /// `deadline` has passed.
    pub(crate) fn recv_with<R>(
        &mut self,
        deadline: Option<Instant>,
        read: impl FnOnce(&[u8]) -> R,
    ) -> Result<Option<R>, BusError> {
        let spin_until = Instant::now() + self.spin;
        loop {
            // Check the queue before sleeping: a notification that came
            // before this call has already been consumed or is still
            // latched, so no wake-up is lost either way.
            if let Some(sample) = self
                .subscriber
                .receive()
                .map_err(|e| BusError::iox(&self.topic, e))?
            {
                return Ok(Some(read(sample.payload())));
            }
            // A blocked thread takes ~40 us to wake on this class of VM; a
            // short spin catches a message that is already on its way.
            if Instant::now() < spin_until {
                std::hint::spin_loop();
                continue;
            }
            let waited = match deadline {
                None => self.listener.blocking_wait(|_| {}),
                Some(deadline) => {
                    let now = Instant::now();
                    if now >= deadline {
                        return Ok(None);
                    }
                    self.listener.timed_wait(|_| {}, deadline - now)
                }
            };
            waited.map_err(|e| BusError::iox(&self.topic, e))?;
        }
    }
}
