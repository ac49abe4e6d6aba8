use std::time::Duration;

use graspline_proto::Root;

use crate::BusError;

/// Which transport carries the bus.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum Transport {
    /// Zero-copy shared memory; every process on this host.
    Iceoryx2,
    /// Zenoh peer-to-peer over TCP; processes on several hosts.
    Zenoh,
}

impl Transport {
    /// Lower-case name, as on the command line.
    pub fn as_str(self) -> &'static str {
        match self {
            Transport::Iceoryx2 => "iceoryx2",
            Transport::Zenoh => "zenoh",
        }
    }
}

/// A zenoh endpoint's parts: `tcp/10.0.0.1:7447?a=b#c` is
/// `("tcp", "10.0.0.1:7447", "?a=b#c")`; `None` without a `/`.
pub fn endpoint_parts(endpoint: &str) -> Option<(&str, &str, &str)> {
    let (protocol, rest) = endpoint.split_once('/')?;
    let (address, suffix) = rest.split_at(rest.find(['?', '#']).unwrap_or(rest.len()));
    Some((protocol, address, suffix))
}

/// Where a zenoh peer listens and which peers it dials. Endpoints are zenoh
/// locators such as `tcp/127.0.0.1:7447`.
#[derive(Debug, Clone, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ZenohEndpoints {
    /// Endpoints to listen on. Empty means `tcp/127.0.0.1:0` (loopback, any
    /// free port), and the same on the interface that reaches each peer in
    /// `connect` on another host: nothing else is exposed unless asked for.
    pub listen: Vec<String>,
    /// Endpoints of peers to connect to (retried in the background until
    /// they come up).
    pub connect: Vec<String>,
}

/// Everything a process needs to join the bus. Defaults suit one host.
#[derive(Debug, Clone, PartialEq)]
pub struct BusConfig {
    /// Transport (default iceoryx2).
    pub transport: Transport,
    /// Root prefix of every topic and of the iceoryx2 resource files
    /// (default `graspline`); distinct roots never hear each other.
    pub root: Root,
    /// Zenoh endpoints (ignored by iceoryx2).
    pub zenoh: ZenohEndpoints,
    /// Messages a subscriber queues before its publishers block (default 64).
    pub queue_depth: usize,
    /// Largest message in bytes (default 64 KiB: a 2 x 128 x 128 image
    /// with room to spare). iceoryx2 reserves this much shared memory per
    /// queued message; zenoh ignores it.
    pub max_message_bytes: usize,
    /// Publishers allowed per topic (default 16): every instance of every
    /// stage publishes drop-outs and heartbeats, and a swap doubles a
    /// stage's instances while the old ones drain.
    pub max_publishers: usize,
    /// Subscribers allowed per topic (default 16): every stage instance
    /// reads the ledger; scaled and swapping stages, the recorder, the
    /// source, the supervisor and clients read the rest.
    pub max_subscribers: usize,
    /// How long a publisher waits on a full subscriber before failing with
    /// `BusError::Stalled` (default 30 s).
    pub stall_timeout: Duration,
    /// How long an iceoryx2 subscriber spins on an empty queue before it
    /// blocks on the event listener (default 20 us). Waking a blocked
    /// thread costs ~40 us on a VM; a message already in flight is caught
    /// by the spin. Zero means block at once. zenoh ignores it.
    pub spin_before_block: Duration,
    /// How long to wait for replies to presence queries (default 1 s).
    pub reply_timeout: Duration,
}

impl Default for BusConfig {
    fn default() -> Self {
        Self {
            transport: Transport::Iceoryx2,
            root: Root::default(),
            zenoh: ZenohEndpoints::default(),
            queue_depth: 64,
            max_message_bytes: 64 * 1024,
            max_publishers: 16,
            max_subscribers: 16,
            stall_timeout: Duration::from_secs(30),
            spin_before_block: Duration::from_micros(20),
            reply_timeout: Duration::from_secs(1),
        }
    }
}

/// Bus flags shared by every graspline binary (flatten into its clap args).
#[derive(Debug, Clone, clap::Args)]
pub struct BusArgs {
    /// Transport: iceoryx2 (this host, zero-copy) or zenoh (across hosts).
    #[arg(
        long,
        value_enum,
        default_value = "iceoryx2",
        env = "GRASPLINE_TRANSPORT"
    )]
    pub transport: Transport,
    /// Root prefix of every topic; pipelines with different roots are apart.
    #[arg(long, default_value = "graspline", env = "GRASPLINE_ROOT")]
    pub root: String,
    /// Zenoh endpoint to listen on (repeatable); default tcp/127.0.0.1:0.
    #[arg(long = "zenoh-listen", value_name = "ENDPOINT")]
    pub zenoh_listen: Vec<String>,
    /// Zenoh peer endpoint to connect to (repeatable).
    #[arg(long = "zenoh-connect", value_name = "ENDPOINT")]
    pub zenoh_connect: Vec<String>,
    /// Messages a subscriber queues before publishers block.
    #[arg(long, default_value_t = 64)]
    pub queue_depth: usize,
    /// Microseconds an iceoryx2 subscriber spins on an empty queue before
    /// blocking (0: block at once).
    #[arg(long, default_value_t = 20)]
    pub spin_us: u64,
    /// Largest message in KiB (iceoryx2 reserves this per queued message).
    #[arg(long, default_value_t = 64)]
    pub max_message_kib: usize,
}

impl BusArgs {
    /// The configuration these flags describe.
    pub fn to_config(&self) -> Result<BusConfig, BusError> {
        let root = Root::new(&self.root).map_err(|e| BusError::Config(format!("--root: {e}")))?;
        if self.max_message_kib == 0 {
            return Err(BusError::Config(
                "--max-message-kib must be at least 1".into(),
            ));
        }
        if self.queue_depth == 0 {
            return Err(BusError::Config("--queue-depth must be at least 1".into()));
        }
        Ok(BusConfig {
            transport: self.transport,
            root,
            zenoh: ZenohEndpoints {
                listen: self.zenoh_listen.clone(),
                connect: self.zenoh_connect.clone(),
            },
            queue_depth: self.queue_depth,
            max_message_bytes: self.max_message_kib * 1024,
            spin_before_block: Duration::from_micros(self.spin_us),
            ..BusConfig::default()
        })
    }

    /// Flags that reproduce this configuration for a child process.
    pub fn to_flags(config: &BusConfig) -> Vec<String> {
        let mut flags = vec![
            "--transport".to_owned(),
            config.transport.as_str().to_owned(),
            "--root".to_owned(),
            config.root.as_str().to_owned(),
            "--queue-depth".to_owned(),
            config.queue_depth.to_string(),
            "--max-message-kib".to_owned(),
            config.max_message_bytes.div_ceil(1024).to_string(),
            "--spin-us".to_owned(),
            config.spin_before_block.as_micros().to_string(),
        ];
        for e in &config.zenoh.listen {
            flags.extend(["--zenoh-listen".to_owned(), e.clone()]);
        }
        for e in &config.zenoh.connect {
            flags.extend(["--zenoh-connect".to_owned(), e.clone()]);
        }
        flags
    }
}
