//! The bus between real processes: `graspline-bus-probe` sends numbered
//! fixture messages, another probe receives them and reports exactly what it
//! saw. Each test runs under its own root (own iceoryx2 resource prefix,
//! own zenoh keys and port), kills its children on the way out, and checks
//! that shared memory is left clean.

use std::io::{BufRead, BufReader};
use std::net::TcpListener;
use std::process::{Child, ChildStdout, Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::Duration;

use graspline_bus::{Bus, BusConfig, BusError, Transport, ZenohEndpoints};
use graspline_proto::{Root, fixtures, topics};

const PROBE: &str = env!("CARGO_BIN_EXE_bus-probe");
const KINDS: [&str; 5] = [
    "object",
    "candidate-patch",
    "candidate-image",
    "drop",
    "accepted",
];

fn unique_root(tag: &str) -> String {
    static NEXT: AtomicU32 = AtomicU32::new(0);
    format!(
        "t{}-{tag}-{}",
        std::process::id(),
        NEXT.fetch_add(1, Ordering::Relaxed)
    )
}

/// A child process that is killed if the test ends before it does.
struct Probe {
    child: Child,
    stdout: BufReader<ChildStdout>,
}

impl Probe {
    fn spawn(args: &[String]) -> Self {
        let mut child = Command::new(PROBE)
            .args(args)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("spawn bus-probe");
        let stdout = BufReader::new(child.stdout.take().expect("piped stdout"));
        Self { child, stdout }
    }

    fn line(&mut self) -> String {
        let mut line = String::new();
        self.stdout.read_line(&mut line).expect("read probe stdout");
        line.trim().to_owned()
    }

    /// The final JSON report, after which the process must exit 0 (told
    /// to by closing its stdin, for a sender that holds on).
    fn report(mut self) -> serde_json::Value {
        let line = self.line();
        self.release();
        let status = self.child.wait().expect("wait for probe");
        assert!(
            status.success(),
            "probe failed ({status}); last line {line:?}"
        );
        serde_json::from_str(&line).unwrap_or_else(|e| panic!("bad report {line:?}: {e}"))
    }
}

impl Probe {
    fn report_json(&mut self) -> serde_json::Value {
        let line = self.line();
        serde_json::from_str(&line).unwrap_or_else(|e| panic!("bad report {line:?}: {e}"))
    }

    /// Lets a holding sender exit.
    fn release(&mut self) {
        drop(self.child.stdin.take());
    }
}

impl Drop for Probe {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("a free loopback port")
        .port()
}

/// Bus flags for the receiving and the sending side of one test.
fn sides(transport: Transport, root: &str) -> (Vec<String>, Vec<String>) {
    let mut common = vec!["--root".to_owned(), root.to_owned()];
    match transport {
        Transport::Iceoryx2 => {
            common.extend(["--transport".into(), "iceoryx2".into()]);
            (common.clone(), common)
        }
        Transport::Zenoh => {
            common.extend(["--transport".into(), "zenoh".into()]);
            let endpoint = format!("tcp/127.0.0.1:{}", free_port());
            let mut recv = common.clone();
            recv.extend(["--zenoh-listen".into(), endpoint.clone()]);
            let mut send = common;
            send.extend(["--zenoh-connect".into(), endpoint]);
            (recv, send)
        }
    }
}

fn strings(args: &[&str]) -> Vec<String> {
    args.iter().map(|s| s.to_string()).collect()
}

/// Runs one receiver and one sender and returns (receiver, sender) reports.
fn exchange(
    transport: Transport,
    root: &str,
    kind: &str,
    recv_extra: &[&str],
    send_extra: &[&str],
) -> (serde_json::Value, serde_json::Value) {
    let (recv_bus, send_bus) = sides(transport, root);
    let mut recv_args = recv_bus;
    recv_args.extend(strings(&["--kind", kind, "recv"]));
    recv_args.extend(strings(recv_extra));
    let mut receiver = Probe::spawn(&recv_args);
    assert_eq!(receiver.line(), "ready");
    let mut send_args = send_bus;
    send_args.extend(strings(&["--kind", kind, "send", "--hold"]));
    send_args.extend(strings(send_extra));
    let mut sender = Probe::spawn(&send_args);
    let sent = sender.report_json();
    // The sender keeps its publisher until the receiver has reported.
    let received = receiver.report();
    sender.release();
    assert!(sender.child.wait().expect("wait for sender").success());
    (received, sent)
}

/// Every shared-memory file of `root` is gone once its processes are. The
/// one exception is iceoryx2's 16-byte per-prefix node counter, persistent
/// by design; it is removed here, which is safe with no process left.
fn assert_shm_clean(root: &str) {
    let config = config(Transport::Iceoryx2, root);
    Bus::remove_root_leftovers(&config);
    let leftovers = Bus::root_files(&config);
    assert!(
        leftovers.is_empty(),
        "left behind by the root: {leftovers:?}"
    );
}

fn round_trip_every_message_type(transport: Transport) {
    for kind in KINDS {
        let root = unique_root("rt");
        let (received, sent) = exchange(transport, &root, kind, &["--n", "50"], &["--n", "50"]);
        assert_eq!(sent["sent"], 50, "{kind}");
        assert_eq!(received["received"], 50, "{kind}: {received}");
        assert_eq!(received["mismatched"], 0, "{kind}: {received}");
        assert_eq!(received["rejected"], 0, "{kind}: {received}");
        if transport == Transport::Iceoryx2 {
            assert_shm_clean(&root);
        }
    }
}

#[test]
fn every_message_type_round_trips_over_iceoryx2() {
    round_trip_every_message_type(Transport::Iceoryx2);
}

#[test]
fn every_message_type_round_trips_over_zenoh() {
    round_trip_every_message_type(Transport::Zenoh);
}

fn burst_to_slow_subscriber(transport: Transport) {
    let root = unique_root("burst");
    // 10,000 images into a 64-deep queue drained at a sleep per message:
    // the sender must be held back, not have its messages dropped.
    let (received, sent) = exchange(
        transport,
        &root,
        "candidate-image",
        &["--n", "10000", "--slow-us", "20"],
        &["--n", "10000"],
    );
    assert_eq!(sent["sent"], 10000);
    assert_eq!(received["received"], 10000, "{received}");
    assert_eq!(
        received["mismatched"], 0,
        "out of order or altered: {received}"
    );
    assert_eq!(received["missing"], 0, "{received}");
    if transport == Transport::Iceoryx2 {
        assert_shm_clean(&root);
    }
}

#[test]
fn a_burst_of_10000_to_a_slow_subscriber_loses_nothing_over_iceoryx2() {
    burst_to_slow_subscriber(Transport::Iceoryx2);
}

#[test]
fn a_burst_of_10000_to_a_slow_subscriber_loses_nothing_over_zenoh() {
    burst_to_slow_subscriber(Transport::Zenoh);
}

fn corrupt_payloads_are_skipped(transport: Transport) {
    let root = unique_root("corrupt");
    // Garbage after every 7th of 100 messages: 14 times a truncated
    // message and a foreign one.
    let (received, sent) = exchange(
        transport,
        &root,
        "drop",
        &["--n", "100", "--expect-rejected", "28"],
        &["--n", "100", "--garbage-every", "7"],
    );
    assert_eq!(sent["garbage"], 28);
    assert_eq!(received["rejected"], 28, "{received}");
    assert_eq!(received["received"], 100, "{received}");
    assert_eq!(received["mismatched"], 0, "{received}");
    if transport == Transport::Iceoryx2 {
        assert_shm_clean(&root);
    }
}

#[test]
fn corrupt_payloads_on_zenoh_are_counted_and_skipped() {
    corrupt_payloads_are_skipped(Transport::Zenoh);
}

#[test]
fn corrupt_payloads_on_iceoryx2_are_counted_and_skipped() {
    corrupt_payloads_are_skipped(Transport::Iceoryx2);
}

/// An iceoryx2 receiver probe of `root`, subscribed.
fn ready_receiver(root: &str) -> Probe {
    let (mut args, _) = sides(Transport::Iceoryx2, root);
    args.extend(strings(&["--kind", "drop", "recv", "--n", "1"]));
    let mut receiver = Probe::spawn(&args);
    assert_eq!(receiver.line(), "ready");
    receiver
}

fn alive_names(bus: &Bus) -> Vec<String> {
    bus.presence()
        .unwrap()
        .peers
        .into_iter()
        .map(|p| p.name)
        .collect()
}

/// iceoryx2 cleans up one dead node at a time per process: a test that
/// counts what it reaps holds this meanwhile.
static REAPING: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn config(transport: Transport, root: &str) -> BusConfig {
    BusConfig {
        transport,
        root: Root::new(root).unwrap(),
        ..BusConfig::default()
    }
}

#[test]
fn a_killed_node_is_reaped_and_leaves_no_shared_memory() {
    let root = unique_root("kill");
    let mut receiver = ready_receiver(&root);
    let pid = receiver.child.id();
    {
        let bus = Bus::open(&config(Transport::Iceoryx2, &root), "watcher").unwrap();
        let alive = alive_names(&bus);
        assert!(alive.contains(&format!("probe-recv-{pid}")), "{alive:?}");
        receiver.child.kill().unwrap(); // SIGKILL: no chance to clean up
        receiver.child.wait().unwrap();
        let _one_reaper = REAPING.lock().unwrap_or_else(|e| e.into_inner());
        assert_eq!(bus.reap_dead_nodes(), 1, "the killed probe is reaped");
        let alive = alive_names(&bus);
        assert_eq!(alive, ["watcher"]);
    }
    assert_shm_clean(&root);
}

#[test]
fn a_killed_node_whose_tags_iceoryx2_cannot_clean_is_still_reaped() {
    let root = unique_root("undead");
    let config = config(Transport::Iceoryx2, &root);
    let mut receiver = ready_receiver(&root);
    // The probe's node directory: where its ports' tags are.
    let tag = Bus::root_files(&config)
        .into_iter()
        .find(|f| f.ends_with(".port_tag"))
        .expect("the probe's subscriber has a port tag");
    let node_dir = std::path::Path::new(&tag).parent().unwrap().to_owned();
    receiver.child.kill().unwrap();
    receiver.child.wait().unwrap();
    // A file of the root that iceoryx2's cleanup does not know keeps the
    // node's directory from going, as a port tag it failed to remove does
    // (iceoryx2#1967; seen after processes were killed as they stopped):
    // the cleanup removes the ports and the details, reports the node
    // cleaned, and leaves its directory and monitor.
    let prefix = format!("gl_{root}_");
    std::fs::write(node_dir.join(format!("{prefix}7.tag")), b"").unwrap();
    let _one_reaper = REAPING.lock().unwrap_or_else(|e| e.into_inner());
    {
        let bus = Bus::open(&config, "watcher").unwrap();
        assert_eq!(bus.reap_dead_nodes(), 1, "the killed probe is reaped");
        assert!(!node_dir.exists(), "{node_dir:?} is left");
        assert_eq!(alive_names(&bus), ["watcher"]);
    }
    assert_shm_clean(&root);
}

#[test]
fn zenoh_peers_see_each_other_by_liveliness() {
    let root = unique_root("live");
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let mut a = config(Transport::Zenoh, &root);
    a.zenoh = ZenohEndpoints {
        listen: vec![endpoint.clone()],
        connect: vec![],
    };
    let mut b = config(Transport::Zenoh, &root);
    b.zenoh.connect = vec![endpoint];
    let bus_a = Bus::open(&a, "stage-a").unwrap();
    let bus_b = Bus::open(&b, "stage-b").unwrap();
    // Presence travels with the connection; wait for it through a real
    // subscription so that the check below does not race the handshake.
    let mut sub = bus_a.subscriber(topics::DROPPED).unwrap();
    let publisher = bus_b.publisher(topics::DROPPED).unwrap();
    publisher
        .wait_for_subscriber(Duration::from_secs(30))
        .unwrap();
    publisher.publish(&fixtures::drop_event(1, 1)).unwrap();
    assert!(sub.recv_timeout(Duration::from_secs(30)).unwrap().is_some());
    assert_eq!(alive_names(&bus_a), ["stage-a", "stage-b"]);
    drop(bus_b);
}

/// A node that dials one peer lists the whole mesh, not only the sessions
/// gossip has linked it to by the time it asks (before, a node asking at
/// once often saw only the peer it dialled).
#[test]
fn a_zenoh_node_dialling_one_peer_lists_every_node_that_peer_is_linked_to() {
    let root = unique_root("mesh");
    let hub = format!("tcp/127.0.0.1:{}", free_port());
    let mut a = config(Transport::Zenoh, &root);
    a.zenoh.listen = vec![hub.clone()];
    let bus_a = Bus::open(&a, "hub").unwrap();
    let mut sub = bus_a.subscriber(topics::DROPPED).unwrap();
    let mut spokes = Vec::new();
    for (i, name) in (1..).zip(["spoke-b", "spoke-c", "spoke-e"]) {
        let mut c = config(Transport::Zenoh, &root);
        c.zenoh.connect = vec![hub.clone()];
        let bus = Bus::open(&c, name).unwrap();
        // Linked to the hub for certain: a message went through.
        let publisher = bus.publisher(topics::DROPPED).unwrap();
        publisher
            .wait_for_subscriber(Duration::from_secs(30))
            .unwrap();
        publisher.publish(&fixtures::drop_event(1, i)).unwrap();
        assert!(sub.recv_timeout(Duration::from_secs(30)).unwrap().is_some());
        spokes.push(bus);
    }
    let mut d = config(Transport::Zenoh, &root);
    d.zenoh.connect = vec![hub];
    let asker = Bus::open(&d, "asker").unwrap();
    let presence = asker.presence().unwrap();
    let names: Vec<&str> = presence.peers.iter().map(|p| p.name.as_str()).collect();
    assert_eq!(names, ["asker", "hub", "spoke-b", "spoke-c", "spoke-e"]);
    assert_eq!(presence.unreached, Vec::<String>::new());
    // Each says where it runs: here, all in this process.
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname").unwrap();
    for p in &presence.peers {
        assert_eq!(p.process_id, Some(std::process::id()), "{p:?}");
        assert_eq!(p.host.as_deref(), Some(host.trim()), "{p:?}");
    }
}

#[test]
fn a_root_lists_its_shared_memory_while_in_use_and_none_after() {
    let config = config(Transport::Iceoryx2, &unique_root("files"));
    {
        let bus = Bus::open(&config, "solo").unwrap();
        let _publisher = bus.publisher(topics::DROPPED).unwrap();
        assert!(!Bus::root_files(&config).is_empty());
    }
    Bus::remove_root_leftovers(&config);
    assert_eq!(Bus::root_files(&config), Vec::<String>::new());
}

#[test]
fn in_process_iceoryx2_times_out_refuses_oversize_and_counts() {
    let root = unique_root("inproc");
    {
        let mut cfg = config(Transport::Iceoryx2, &root);
        cfg.max_message_bytes = 4096;
        let bus = Bus::open(&cfg, "solo").unwrap();
        let mut sub = bus.subscriber(topics::CLOSING_IN).unwrap();
        let publisher = bus.publisher(topics::CLOSING_IN).unwrap();
        assert!(
            sub.recv_timeout(Duration::from_millis(20))
                .unwrap()
                .is_none()
        );
        let big = fixtures::candidate_with_image(1, 2, 64);
        let err = publisher.publish(&big).unwrap_err();
        assert!(
            matches!(err, BusError::MessageTooLarge { max: 4096, .. }),
            "{err}"
        );
        let small = fixtures::candidate_with_image(1, 2, 16);
        publisher.publish(&small).unwrap();
        assert_eq!(
            sub.recv_timeout(Duration::from_secs(5)).unwrap(),
            Some(small)
        );
        // Kept alive until received: iceoryx2 loses the samples of a
        // publisher dropped before the subscriber first mapped its memory.
        let raw = bus
            .raw_publisher(&bus.topic_name(topics::CLOSING_IN))
            .unwrap();
        raw.publish_bytes(b"GL\x01\x02 broken").unwrap();
        assert!(
            sub.recv_timeout(Duration::from_millis(50))
                .unwrap()
                .is_none()
        );
        assert_eq!(sub.stats().received, 1);
        assert_eq!(sub.stats().rejected, 1);
    }
    assert_shm_clean(&root);
}

#[test]
fn an_iceoryx2_topic_past_its_publishers_or_subscribers_says_how_many_it_holds() {
    let root = unique_root("full");
    {
        let mut cfg = config(Transport::Iceoryx2, &root);
        cfg.max_publishers = 2;
        cfg.max_subscribers = 2;
        let bus = Bus::open(&cfg, "crowd").unwrap();
        let _publishers = [
            bus.publisher(topics::DROPPED).unwrap(),
            bus.publisher(topics::DROPPED).unwrap(),
        ];
        let err = bus.publisher(topics::DROPPED).err().unwrap().to_string();
        assert!(
            err.contains(
                "ExceedsMaxSupportedPublishers: the topic has its 2 publishers on this host already"
            ),
            "{err}"
        );
        let _subscribers = [
            bus.subscriber(topics::DROPPED).unwrap(),
            bus.subscriber(topics::DROPPED).unwrap(),
        ];
        let err = bus.subscriber(topics::DROPPED).err().unwrap().to_string();
        assert!(
            err.contains("ExceedsMaxSupportedSubscribers: the topic has its 2 subscribers on this host already"),
            "{err}"
        );
    }
    assert_shm_clean(&root);
}

#[test]
fn bad_node_names_and_roots_are_refused_with_a_reason() {
    let err = Bus::open(&BusConfig::default(), "Has Space").err().unwrap();
    assert_eq!(
        err.to_string(),
        "node name \"Has Space\" is invalid: use 1-64 characters of a-z, 0-9, '_' and '-'"
    );
    assert!(Bus::open(&BusConfig::default(), "a/b").is_err());
}
