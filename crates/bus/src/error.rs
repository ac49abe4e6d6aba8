use std::time::Duration;

/// What went wrong on the bus. Transport errors carry the topic and the
/// transport's own words.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// The node name breaks the naming rules.
    #[error("node name {0:?} is invalid: use 1-64 characters of a-z, 0-9, '_' and '-'")]
    BadNodeName(String),
    /// A configuration value is invalid.
    #[error("bus configuration: {0}")]
    Config(String),
    /// The transport refused to open, create or use something.
    #[error("{transport} on {topic:?}: {what}")]
    Transport {
        /// `iceoryx2` or `zenoh`.
        transport: &'static str,
        /// The topic or resource concerned.
        topic: String,
        /// What failed and why.
        what: String,
    },
    /// A subscriber stayed full for the stall timeout: the publisher gave
    /// up on it rather than block for ever.
    #[error("{topic:?}: a subscriber stayed full for {waited:?}; message not delivered to it")]
    Stalled {
        /// The topic.
        topic: String,
        /// How long the publisher waited.
        waited: Duration,
    },
    /// iceoryx2 delivered a message to some subscribers but not all (one
    /// was full and not yet attached); resending would duplicate it.
    #[error(
        "{topic:?}: message reached {delivered} of {subscribers} subscribers (one was full before it attached)"
    )]
    PartialDelivery {
        /// The topic.
        topic: String,
        /// Subscribers that got it.
        delivered: usize,
        /// Subscribers there were.
        subscribers: usize,
    },
    /// A message larger than the topic's fixed maximum.
    #[error(
        "{topic:?}: message of {len} bytes exceeds the {max}-byte maximum (raise --max-message-kib)"
    )]
    MessageTooLarge {
        /// The topic.
        topic: String,
        /// The message's length.
        len: usize,
        /// The maximum.
        max: usize,
    },
    /// No subscriber appeared in time.
    #[error(
        "{topic:?}: no subscriber appeared within {waited:?} (is the peer running and reachable at {peers}?)"
    )]
    NoSubscriber {
        /// The topic.
        topic: String,
        /// How long we waited.
        waited: Duration,
        /// Where we looked.
        peers: String,
    },
    /// The process was asked to stop (SIGINT or SIGTERM) while waiting.
    #[error("interrupted by a termination signal")]
    Interrupted,
}

impl BusError {
    pub(crate) fn iox(topic: &str, what: impl std::fmt::Debug) -> Self {
        BusError::Transport {
            transport: "iceoryx2",
            topic: topic.to_owned(),
            what: format!("{what:?}"),
        }
    }

    pub(crate) fn zenoh(topic: &str, what: impl std::fmt::Display) -> Self {
        BusError::Transport {
            transport: "zenoh",
            topic: topic.to_owned(),
            what: what.to_string(),
        }
    }
}
