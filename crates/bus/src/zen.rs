//! zenoh backend: one peer session per process. Defaults are closed: listen
//! on loopback (and where named peers on other hosts reach back), no
//! multicast scouting; peers are named explicitly.

use std::collections::BTreeSet;
use std::time::{Duration, Instant};

use zenoh::Wait;
use zenoh::handlers::{FifoChannel, FifoChannelHandler};
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::query::Queryable;
use zenoh::sample::Sample;
use zenoh::{Config, Session};

use crate::presence::{Peer, Presence};
use crate::{BusConfig, BusError};

/// How long zenoh keeps a link whose queues stay full before closing it
/// (its default is 5 s, after which blocked messages would be lost with
/// the link). A slow stage behind a burst must not cost data, so allow a
/// minute: longer than `BusConfig::stall_timeout`'s default.
const BLOCK_WAIT_BEFORE_CLOSE_US: u64 = 60_000_000;

/// How long `presence` waits to be linked to every session gossip names
/// (on reachable addresses this takes milliseconds).
const GOSSIP_WAIT: Duration = Duration::from_secs(5);

pub(crate) struct ZenohBus {
    session: Session,
    root: String,
    config: BusConfig,
    _token: LivelinessToken,
    _links: Queryable<()>,
}

/// The address of this host's interface that reaches the peer at
/// `endpoint` (`tcp/HOST:PORT`), unless that is loopback. Found by the
/// routing table (a UDP socket's connect sends nothing).
fn local_address_towards(endpoint: &str) -> Option<std::net::IpAddr> {
    use std::net::ToSocketAddrs;
    let (_, address, _) = crate::endpoint_parts(endpoint)?;
    let peer = address.to_socket_addrs().ok()?.next()?;
    let any: std::net::SocketAddr = if peer.is_ipv4() {
        ([0, 0, 0, 0], 0).into()
    } else {
        (std::net::Ipv6Addr::UNSPECIFIED, 0).into()
    };
    let socket = std::net::UdpSocket::bind(any).ok()?;
    socket.connect(peer).ok()?;
    let ip = socket.local_addr().ok()?.ip();
    (!ip.is_loopback()).then_some(ip)
}

/// Where a process listens that names no endpoint: loopback, and for each
/// peer on another host the interface that reaches it. Peers tell each
/// other where they listen (gossip) and dial each other directly; a
/// client on loopback alone reaches the peer it dials, but the processes
/// it learns of on that host cannot reach back, and none of their data
/// crosses (a supervisor is a peer, not a router).
fn default_listen(connect: &[String]) -> Vec<String> {
    let mut listen = vec!["tcp/127.0.0.1:0".to_owned()];
    for ip in connect.iter().filter_map(|e| local_address_towards(e)) {
        let endpoint = match ip {
            std::net::IpAddr::V4(ip) => format!("tcp/{ip}:0"),
            std::net::IpAddr::V6(ip) => format!("tcp/[{ip}]:0"),
        };
        if !listen.contains(&endpoint) {
            listen.push(endpoint);
        }
    }
    listen
}

fn session_config(config: &BusConfig) -> Result<Config, BusError> {
    let listen = if config.zenoh.listen.is_empty() {
        default_listen(&config.zenoh.connect)
    } else {
        config.zenoh.listen.clone()
    };
    let json = |v: &Vec<String>| {
        let quoted: Vec<String> = v.iter().map(|e| format!("{e:?}")).collect();
        format!("[{}]", quoted.join(","))
    };
    let mut zc = Config::default();
    let settings = [
        ("mode", "\"peer\"".to_owned()),
        ("listen/endpoints", json(&listen)),
        ("connect/endpoints", json(&config.zenoh.connect)),
        ("scouting/multicast/enabled", "false".to_owned()),
        (
            "transport/link/tx/queue/congestion_control/block/wait_before_close",
            BLOCK_WAIT_BEFORE_CLOSE_US.to_string(),
        ),
    ];
    for (key, value) in settings {
        zc.insert_json5(key, &value)
            .map_err(|e| BusError::Config(format!("zenoh {key} = {value}: {e}")))?;
    }
    Ok(zc)
}

impl ZenohBus {
    pub(crate) fn open(config: &BusConfig, node_name: &str) -> Result<Self, BusError> {
        let zc = session_config(config)?;
        let where_ = format!(
            "listen {:?}, connect {:?}",
            config.zenoh.listen, config.zenoh.connect
        );
        let session = zenoh::open(zc)
            .wait()
            .map_err(|e| BusError::zenoh(&where_, e))?;
        let root = config.root.as_str().to_owned();
        // Where the node runs travels in its token's key: a liveliness
        // reply carries nothing else.
        let token_key = format!(
            "{root}/presence/{node_name}/{}/{}",
            crate::presence::host_name().unwrap_or_else(|| "-".into()),
            std::process::id()
        );
        let token = session
            .liveliness()
            .declare_token(token_key.clone())
            .wait()
            .map_err(|e| BusError::zenoh(&token_key, e))?;
        // Which sessions this one is linked to, for a `presence` asked from
        // elsewhere (`SessionInfo` holds the session weakly: no cycle).
        let links_key = format!("{root}/links/{}", session.zid());
        let info = session.info();
        let reply_key = links_key.clone();
        let links = session
            .declare_queryable(links_key.clone())
            .callback(move |query| {
                let linked: Vec<String> = info.peers_zid().wait().map(|z| z.to_string()).collect();
                // The asker gives up after its timeout: nothing to do if the
                // reply finds it gone.
                let _ = query.reply(reply_key.clone(), linked.join(" ")).wait();
            })
            .wait()
            .map_err(|e| BusError::zenoh(&links_key, e))?;
        Ok(Self {
            session,
            root,
            config: config.clone(),
            _token: token,
            _links: links,
        })
    }

    /// Closes the session, waiting at most `wait` (see `Bus::close_now`):
    /// the rest of the close goes on in a thread of its own until the
    /// process exits (zenoh's close timeout is not public API).
    pub(crate) fn close_within(&self, wait: Duration) {
        let session = self.session.clone();
        let (closed, on_closed) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let _ = closed.send(session.close().wait());
        });
        match on_closed.recv_timeout(wait) {
            Ok(Err(e)) => tracing::debug!("closing the zenoh session: {e}"),
            Ok(Ok(())) => {}
            Err(_) => tracing::debug!("zenoh still closing after {wait:?}; left to the exit"),
        }
    }

    pub(crate) fn publisher(&self, topic: &str) -> Result<ZenohPublisher, BusError> {
        let publisher = self
            .session
            .declare_publisher(topic.to_owned())
            // Block instead of dropping when the link's queues are full: the
            // backpressure reaches us, not the bin.
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(|e| BusError::zenoh(topic, e))?;
        Ok(ZenohPublisher {
            topic: topic.to_owned(),
            publisher,
            peers: format!("{:?}", self.config.zenoh.connect),
        })
    }

    pub(crate) fn subscriber(&self, topic: &str) -> Result<ZenohSubscriber, BusError> {
        // A bounded FIFO whose sender blocks when full: zenoh's receive task
        // then stops reading the socket and TCP pushes back on the sender.
        let subscriber = self
            .session
            .declare_subscriber(topic.to_owned())
            .with(FifoChannel::new(self.config.queue_depth))
            .wait()
            .map_err(|e| BusError::zenoh(topic, e))?;
        Ok(ZenohSubscriber {
            topic: topic.to_owned(),
            subscriber,
        })
    }

    /// The nodes alive on this root, and the zenoh sessions that linked
    /// nodes are linked to but this one could not reach (by zenoh id).
    pub(crate) fn presence(&self, timeout: Duration) -> Result<Presence, BusError> {
        // A liveliness query is answered by the sessions this one is linked
        // to, each for its own token, and completes once they all have: in
        // a few ms. A fresh session has dialled only the named peers and
        // links to the rest as their gossip arrives, so a query sent at
        // once lists a varying part of the pipeline (from one host, often
        // only the supervisor dialled).
        let unreached = self.link_to_all_known(GOSSIP_WAIT)?;
        let prefix = format!("{}/presence/", self.root);
        // `**`: a node of a build before hosts and pids were in the key
        // (`presence/{node}`) is listed too, without them.
        let key = format!("{prefix}**");
        let replies = self
            .session
            .liveliness()
            .get(key.clone())
            .timeout(timeout)
            .wait()
            .map_err(|e| BusError::zenoh(&key, e))?;
        let mut peers = Vec::new();
        // The channel closes when the query completes or times out.
        while let Ok(reply) = replies.recv() {
            if let Ok(sample) = reply.result()
                && let Some(rest) = sample.key_expr().as_str().strip_prefix(&prefix)
            {
                let mut parts = rest.split('/');
                let name = parts.next().unwrap_or_default().to_owned();
                let host = parts.next().filter(|h| *h != "-").map(str::to_owned);
                let process_id = parts.next().and_then(|p| p.parse().ok());
                peers.push(Peer {
                    name,
                    host,
                    process_id,
                });
            }
        }
        peers.sort_by(|a, b| a.name.cmp(&b.name));
        peers.dedup_by(|a, b| a.name == b.name);
        Ok(Presence { peers, unreached })
    }

    /// Waits until this session is linked to every session its linked
    /// nodes are (each answers `links/<zid>` with its own links), so that
    /// a query reaches the whole mesh gossip builds. Returns those still
    /// not linked at `wait`: their addresses do not reach from here.
    fn link_to_all_known(&self, wait: Duration) -> Result<Vec<String>, BusError> {
        let me = self.session.zid().to_string();
        let key = format!("{}/links/*", self.root);
        let deadline = Instant::now() + wait;
        loop {
            let linked: BTreeSet<String> = self
                .session
                .info()
                .peers_zid()
                .wait()
                .map(|z| z.to_string())
                .collect();
            let replies = self
                .session
                .get(key.clone())
                .timeout(self.config.reply_timeout)
                .wait()
                .map_err(|e| BusError::zenoh(&key, e))?;
            let mut known = BTreeSet::new();
            while let Ok(reply) = replies.recv() {
                if let Ok(sample) = reply.result() {
                    let links = sample.payload().try_to_string().unwrap_or_default();
                    known.extend(links.split_whitespace().map(str::to_owned));
                }
            }
            known.remove(&me);
            let unreached: Vec<String> = known.difference(&linked).cloned().collect();
            if unreached.is_empty() || Instant::now() >= deadline {
                return Ok(unreached);
            }
            std::thread::sleep(Duration::from_millis(25));
        }
    }
}

pub(crate) struct ZenohPublisher {
    topic: String,
    publisher: Publisher<'static>,
    peers: String,
}

impl ZenohPublisher {
    pub(crate) fn topic(&self) -> &str {
        &self.topic
    }

    pub(crate) fn publish_with(
        &self,
        len: usize,
        write: impl Fn(&mut [u8]),
    ) -> Result<(), BusError> {
        // zenoh takes ownership of the Vec without copying it again.
        let mut buf = vec![0u8; len];
        write(&mut buf);
        self.publisher
            .put(buf)
            .wait()
            .map_err(|e| BusError::zenoh(&self.topic, e))
    }

    /// Waits until zenoh routes this publisher to at least one subscriber.
    pub(crate) fn wait_for_subscriber(&self, timeout: Duration) -> Result<(), BusError> {
        let matched = |s: &Self| -> Result<bool, BusError> {
            Ok(s.publisher
                .matching_status()
                .wait()
                .map_err(|e| BusError::zenoh(&s.topic, e))?
                .matching())
        };
        let listener = self
            .publisher
            .matching_listener()
            .wait()
            .map_err(|e| BusError::zenoh(&self.topic, e))?;
        // Checked after the listener exists, so a match in between is seen.
        if matched(self)? {
            return Ok(());
        }
        let deadline = Instant::now() + timeout;
        loop {
            match listener.recv_deadline(deadline) {
                Ok(Some(status)) if status.matching() => return Ok(()),
                Ok(Some(_)) => continue,
                Ok(None) | Err(_) => {
                    return Err(BusError::NoSubscriber {
                        topic: self.topic.clone(),
                        waited: timeout,
                        peers: self.peers.clone(),
                    });
                }
            }
        }
    }
}

pub(crate) struct ZenohSubscriber {
    topic: String,
    subscriber: Subscriber<FifoChannelHandler<Sample>>,
}

impl ZenohSubscriber {
    pub(crate) fn topic(&self) -> &str {
        &self.topic
    }

    pub(crate) fn recv_with<R>(
        &mut self,
        deadline: Option<Instant>,
        read: impl FnOnce(&[u8]) -> R,
    ) -> Result<Option<R>, BusError> {
        // No spin before parking here (unlike iceoryx2): zenoh's own
        // threads do the waking, and spinning only steals their core
        // (tried: a 20 us spin here halved zenoh image throughput).
        let err = |e| BusError::zenoh(&self.topic, e);
        let sample = match deadline {
            None => Some(self.subscriber.recv().map_err(err)?),
            Some(d) => self.subscriber.recv_deadline(d).map_err(err)?,
        };
        Ok(sample.map(|s| read(&s.payload().to_bytes())))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_process_naming_no_listener_listens_on_loopback_and_towards_other_hosts_only() {
        let loopback = [
            "tcp/127.0.0.1:7447".to_owned(),
            "tcp/localhost:7448".to_owned(),
        ];
        assert_eq!(default_listen(&loopback), ["tcp/127.0.0.1:0"]);
        assert_eq!(default_listen(&[]), ["tcp/127.0.0.1:0"]);
        // Nothing to reach: no listener for it, and no error.
        for bad in ["tcp/no-such-host.invalid:7447", "tcp/10.0.0.1", "nonsense"] {
            assert_eq!(local_address_towards(bad), None, "{bad}");
        }
        // A peer elsewhere is reached from a non-loopback interface, where
        // one routes there; this machine may have none.
        if let Some(ip) = local_address_towards("tcp/192.0.2.1:7447") {
            assert!(!ip.is_loopback());
            let listen = default_listen(&["tcp/192.0.2.1:7447".to_owned()]);
            assert_eq!(
                listen,
                ["tcp/127.0.0.1:0".to_owned(), format!("tcp/{ip}:0")]
            );
        }
    }
}
