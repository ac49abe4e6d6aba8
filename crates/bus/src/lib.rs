//! One typed publish/subscribe API for every graspline process, whichever
//! transport carries it: iceoryx2 shared memory on one host (zero-copy:
//! messages are encoded in place into loaned shared-memory slices), zenoh
//! across hosts (peer mode, loopback-only and without multicast by default).
//!
//! ```no_run
//! use std::time::Duration;
//! use graspline_bus::{Bus, BusConfig};
//! use graspline_proto::{fixtures, topics};
//!
//! let bus = Bus::open(&BusConfig::default(), "example")?;
//! let mut events = bus.subscriber(topics::DROPPED)?;
//! let publisher = bus.publisher(topics::DROPPED)?;
//! publisher.publish(&fixtures::drop_event(1, 0))?;
//! let event = events.recv_timeout(Duration::from_secs(1))?;
//! # Ok::<(), graspline_bus::BusError>(())
//! ```
//!
//! Delivery promises, both transports:
//! - **No silent loss.** A full subscriber queue blocks the publisher
//!   (backpressure) instead of overwriting; iceoryx2 safe overflow is off,
//!   zenoh publishes reliable with `CongestionControl::Block`. A subscriber
//!   that stays full for [`BusConfig::stall_timeout`] makes `publish` fail
//!   with [`BusError::Stalled`]: loud, never quiet.
//! - **Blocking receive without polling**: iceoryx2 subscribers sleep on a
//!   paired event service that every publish notifies; zenoh subscribers on
//!   a channel.
//! - **Bad bytes are counted, not fatal**: a typed subscriber skips and
//!   counts payloads that fail to decode ([`SubscriberStats::rejected`]).
//! - **Room to swap**: every service admits [`BusConfig::max_publishers`]
//!   publishers, so a replacement stage can publish beside the old one.
#![warn(missing_docs)]

pub mod bench;
mod config;
mod error;
mod iox;
mod presence;
mod pubsub;
mod zen;

pub use config::{BusArgs, BusConfig, Transport, ZenohEndpoints, endpoint_parts};
pub use error::BusError;
pub use presence::{Peer, Presence};
pub use pubsub::{Publisher, RawPublisher, RawSubscriber, Subscriber, SubscriberStats};

use graspline_proto::{Message, Root, Topic};
use pubsub::{RawPub, RawSub};

/// How long [`Bus::close_now`] gives zenoh to close: links that open
/// close in milliseconds.
const CLIENT_CLOSE_WAIT: std::time::Duration = std::time::Duration::from_millis(300);

enum Backend {
    Iceoryx2(iox::IoxBus),
    Zenoh(zen::ZenohBus),
}

/// A process's connection to the pipeline bus.
pub struct Bus {
    backend: Backend,
    config: BusConfig,
    node_name: String,
}

impl Bus {
    /// Connects as node `node_name` (`[a-z0-9_-]`, 1-64 characters), e.g.
    /// `lowering-0`. Stale iceoryx2 resources of dead nodes are removed on
    /// the way in; a zenoh node announces itself with a liveliness token.
    pub fn open(config: &BusConfig, node_name: &str) -> Result<Self, BusError> {
        Root::new(node_name).map_err(|_| BusError::BadNodeName(node_name.to_owned()))?;
        if node_name.contains('/') {
            return Err(BusError::BadNodeName(node_name.to_owned()));
        }
        let backend = match config.transport {
            Transport::Iceoryx2 => Backend::Iceoryx2(iox::IoxBus::open(config, node_name)?),
            Transport::Zenoh => Backend::Zenoh(zen::ZenohBus::open(config, node_name)?),
        };
        Ok(Self {
            backend,
            config: config.clone(),
            node_name: node_name.to_owned(),
        })
    }

    /// Leaves the bus without lingering, for a client whose exchange is
    /// over (its requests answered, nothing of its own in flight).
    /// Dropping a zenoh bus waits for zenoh's attempts to link to each
    /// peer gossip named, up to 10 s for one this host cannot reach (a
    /// desk that reaches the line PC but not the box); a pipeline stage
    /// must wait so (it flushes what it sent), a client need not.
    pub fn close_now(self) {
        if let Backend::Zenoh(b) = &self.backend {
            b.close_within(CLIENT_CLOSE_WAIT);
        }
    }

    /// The configuration this bus was opened with.
    pub fn config(&self) -> &BusConfig {
        &self.config
    }

    /// This process's node name.
    pub fn node_name(&self) -> &str {
        &self.node_name
    }

    /// Full name of a topic under this bus's root.
    pub fn topic_name<M: Message>(&self, topic: Topic<M>) -> String {
        topic.name(&self.config.root)
    }

    /// A typed publisher for `topic`.
    pub fn publisher<M: Message>(&self, topic: Topic<M>) -> Result<Publisher<M>, BusError> {
        self.publisher_on(&self.topic_name(topic))
    }

    /// A typed subscriber for `topic`.
    pub fn subscriber<M: Message>(&self, topic: Topic<M>) -> Result<Subscriber<M>, BusError> {
        self.subscriber_on(&self.topic_name(topic))
    }

    /// A typed publisher on a full topic name outside the pipeline's
    /// topic table (benches, probes).
    pub fn publisher_on<M: Message>(&self, full_name: &str) -> Result<Publisher<M>, BusError> {
        Ok(Publisher::new(self.raw_publisher(full_name)?))
    }

    /// A typed subscriber on a full topic name.
    pub fn subscriber_on<M: Message>(&self, full_name: &str) -> Result<Subscriber<M>, BusError> {
        Ok(Subscriber::new(self.raw_subscriber(full_name)?))
    }

    /// A byte-level publisher on a full topic name (recorders, probes and
    /// fault-injection tests use this; stages use [`Bus::publisher`]).
    pub fn raw_publisher(&self, full_name: &str) -> Result<RawPublisher, BusError> {
        match &self.backend {
            Backend::Iceoryx2(b) => Ok(RawPublisher(RawPub::Iceoryx2(Box::new(
                b.publisher(full_name)?,
            )))),
            Backend::Zenoh(b) => Ok(RawPublisher(RawPub::Zenoh(b.publisher(full_name)?))),
        }
    }

    /// A byte-level subscriber on a full topic name.
    pub fn raw_subscriber(&self, full_name: &str) -> Result<RawSubscriber, BusError> {
        match &self.backend {
            Backend::Iceoryx2(b) => Ok(RawSubscriber(RawSub::Iceoryx2(Box::new(
                b.subscriber(full_name)?,
            )))),
            Backend::Zenoh(b) => Ok(RawSubscriber(RawSub::Zenoh(b.subscriber(full_name)?))),
        }
    }

    /// The nodes on this bus (same root) that are alive now, this one
    /// included: iceoryx2 node monitoring locally, zenoh liveliness tokens
    /// remotely (once this session is linked to every one its peers know
    /// of, or a few seconds have shown which it cannot reach).
    pub fn presence(&self) -> Result<Presence, BusError> {
        match &self.backend {
            Backend::Iceoryx2(b) => Ok(Presence {
                peers: b.alive_peers()?,
                unreached: Vec::new(),
            }),
            Backend::Zenoh(b) => b.presence(self.config.reply_timeout),
        }
    }

    /// Leaves no trace of `config`'s root in shared memory once its last
    /// node is gone (iceoryx2 keeps a 16-byte node counter per root for
    /// ever otherwise; zenoh has nothing). Call after every bus of the
    /// root in this process is dropped; a no-op while any node remains.
    pub fn remove_root_leftovers(config: &BusConfig) -> bool {
        config.transport == Transport::Iceoryx2 && iox::remove_root_counter(config)
    }

    /// The files `config`'s root holds now, in shared memory and in
    /// iceoryx2's node and service directories, the node counter left out
    /// (zenoh: none): what a run whose processes have all ended must not
    /// leave behind.
    pub fn root_files(config: &BusConfig) -> Vec<String> {
        if config.transport == Transport::Iceoryx2 {
            iox::root_files(config)
        } else {
            Vec::new()
        }
    }

    /// Removes the shared-memory resources of nodes whose process died
    /// without cleaning up (iceoryx2 only; zenoh has none). Returns how many
    /// dead nodes were cleaned.
    pub fn reap_dead_nodes(&self) -> u64 {
        match &self.backend {
            Backend::Iceoryx2(b) => b.reap_dead_nodes(),
            Backend::Zenoh(_) => 0,
        }
    }
}
