//! The bus benchmark's two halves, for `graspline bench bus`: a driver that
//! measures and an echo that answers, each in its own process.
//!
//! Latency is half the round trip of one message driver -> echo -> driver
//! (each hop decodes and re-encodes, as a stage would). Throughput is a
//! burst of messages sent back to back, counted by the echo, which answers
//! the last one: messages over the time from the first send to that answer.

use std::time::{Duration, Instant};

use graspline_proto::{Candidate, DropEvent, Message, fixtures};

use crate::{Bus, BusError, Publisher, Subscriber, Transport};

/// Which message the benchmark sends.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum BenchMessage {
    /// A drop-out event with two evidence numbers (about 100 bytes).
    Reason,
    /// A candidate carrying a 2 x 64 x 64 image (about 8.2 KiB).
    Image,
}

impl BenchMessage {
    /// Lower-case name, as in the JSON.
    pub fn as_str(self) -> &'static str {
        match self {
            BenchMessage::Reason => "reason",
            BenchMessage::Image => "image",
        }
    }
}

/// How much to measure.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BenchPlan {
    /// Round trips before measuring (caches, page faults, connections).
    pub warmup: usize,
    /// Round trips measured for the latency percentiles.
    pub latency_samples: usize,
    /// Messages in the throughput burst.
    pub burst: usize,
}

impl Default for BenchPlan {
    fn default() -> Self {
        Self {
            warmup: 500,
            latency_samples: 5_000,
            burst: 50_000,
        }
    }
}

/// One row of the benchmark table.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct BenchResult {
    /// `iceoryx2` or `zenoh`.
    pub transport: &'static str,
    /// `reason` or `image`.
    pub message: &'static str,
    /// Median one-way latency in microseconds.
    pub p50_us: f64,
    /// 99th percentile one-way latency in microseconds.
    pub p99_us: f64,
    /// Messages per second through the burst.
    pub msgs_per_s: f64,
    /// How long iceoryx2 receivers spun before blocking, in microseconds.
    pub spin_us: u64,
}

const PING: &str = "bench/ping";
const PONG: &str = "bench/pong";
const REPLY_TIMEOUT: Duration = Duration::from_secs(30);

trait Probe: Message + Clone {
    fn make() -> Self;
    fn seq(&self) -> u64;
    fn set_seq(&mut self, seq: u64);
}

impl Probe for DropEvent {
    fn make() -> Self {
        fixtures::drop_event(0, 0)
    }
    fn seq(&self) -> u64 {
        self.id.object.0
    }
    fn set_seq(&mut self, seq: u64) {
        self.id.object.0 = seq;
    }
}

impl Probe for Candidate {
    fn make() -> Self {
        fixtures::candidate_with_image(0, 0, 64)
    }
    fn seq(&self) -> u64 {
        self.id.object.0
    }
    fn set_seq(&mut self, seq: u64) {
        self.id.object.0 = seq;
    }
}

struct Ends<M> {
    out: Publisher<M>,
    back: Subscriber<M>,
}

fn ends<M: Message>(bus: &Bus, out: &str, back: &str) -> Result<Ends<M>, BusError> {
    let root = bus.config().root.as_str();
    let back = bus.subscriber_on(&format!("{root}/{back}"))?;
    let out = bus.publisher_on(&format!("{root}/{out}"))?;
    out.wait_for_subscriber(REPLY_TIMEOUT)?;
    Ok(Ends { out, back })
}

fn next<M: Message>(sub: &mut Subscriber<M>) -> Result<M, BusError> {
    sub.recv_timeout(REPLY_TIMEOUT)?
        .ok_or_else(|| BusError::NoSubscriber {
            topic: sub.topic().to_owned(),
            waited: REPLY_TIMEOUT,
            peers: "the bench peer (did it die?)".into(),
        })
}

fn echo_typed<M: Probe>(bus: &Bus, plan: &BenchPlan) -> Result<(), BusError> {
    let mut e = ends::<M>(bus, PONG, PING)?;
    for _ in 0..plan.warmup + plan.latency_samples {
        let m = next(&mut e.back)?;
        e.out.publish(&m)?;
    }
    let mut last = None;
    for _ in 0..plan.burst {
        last = Some(next(&mut e.back)?);
    }
    if let Some(m) = last {
        e.out.publish(&m)?;
    }
    Ok(())
}

fn drive_typed<M: Probe>(bus: &Bus, plan: &BenchPlan) -> Result<(f64, f64, f64), BusError> {
    let mut e = ends::<M>(bus, PING, PONG)?;
    let mut m = M::make();
    let mut one_way_us = Vec::with_capacity(plan.latency_samples);
    for seq in 0..(plan.warmup + plan.latency_samples) as u64 {
        m.set_seq(seq);
        let t0 = Instant::now();
        e.out.publish(&m)?;
        let back = next(&mut e.back)?;
        let rtt = t0.elapsed();
        assert_eq!(back.seq(), seq, "echo answered out of order");
        if seq as usize >= plan.warmup {
            one_way_us.push(rtt.as_secs_f64() * 1e6 / 2.0);
        }
    }
    one_way_us.sort_by(f64::total_cmp);
    let pct = |p: f64| one_way_us[((one_way_us.len() - 1) as f64 * p).round() as usize];
    let base = (plan.warmup + plan.latency_samples) as u64;
    let t0 = Instant::now();
    for i in 0..plan.burst as u64 {
        m.set_seq(base + i);
        e.out.publish(&m)?;
    }
    let last = next(&mut e.back)?;
    let elapsed = t0.elapsed().as_secs_f64();
    assert_eq!(
        last.seq(),
        base + plan.burst as u64 - 1,
        "echo lost part of the burst"
    );
    Ok((pct(0.5), pct(0.99), plan.burst as f64 / elapsed))
}

/// The echo half: answers the driver until the plan is done.
pub fn echo(bus: &Bus, message: BenchMessage, plan: &BenchPlan) -> Result<(), BusError> {
    match message {
        BenchMessage::Reason => echo_typed::<DropEvent>(bus, plan),
        BenchMessage::Image => echo_typed::<Candidate>(bus, plan),
    }
}

/// The driver half: measures against a running [`echo`] with the same plan.
pub fn drive(bus: &Bus, message: BenchMessage, plan: &BenchPlan) -> Result<BenchResult, BusError> {
    assert!(
        plan.latency_samples > 0 && plan.burst > 0,
        "empty bench plan"
    );
    let (p50_us, p99_us, msgs_per_s) = match message {
        BenchMessage::Reason => drive_typed::<DropEvent>(bus, plan)?,
        BenchMessage::Image => drive_typed::<Candidate>(bus, plan)?,
    };
    Ok(BenchResult {
        transport: bus.config().transport.as_str(),
        message: message.as_str(),
        p50_us,
        p99_us,
        msgs_per_s,
        spin_us: match bus.config().transport {
            Transport::Iceoryx2 => bus.config().spin_before_block.as_micros() as u64,
            Transport::Zenoh => 0,
        },
    })
}
