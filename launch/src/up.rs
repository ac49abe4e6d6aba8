//! `graspline up`, `graspline swap` and `graspline scale`: run a launch
//! file's processes, and change a running pipeline's stages.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use graspline_bus::{Bus, BusArgs};
use graspline_pipeline::StopFlag;
use graspline_proto::{ControlRequest, Stage, topics};

use crate::launchfile::{LaunchFile, stage_role};
use crate::supervisor::{Supervisor, SupervisorOptions, default_log_dir};

#[derive(clap::Args)]
pub struct UpArgs {
    /// The launch file (e.g. launch/local.toml).
    pub launch: PathBuf,
    /// This host's name: only the processes the file puts on it start.
    #[arg(long, default_value = "local")]
    pub host: String,
    /// Stop once the source's objects are all done.
    #[arg(long)]
    pub until_done: bool,
    /// Where each process's log goes (default: beside the recording).
    #[arg(long)]
    pub logs: Option<PathBuf>,
    /// zenoh: this host's listen endpoint (repeatable), replacing the
    /// file's `zenoh_listen` (one file serves every host).
    #[arg(long = "zenoh-listen", value_name = "ENDPOINT")]
    pub zenoh_listen: Vec<String>,
}

pub fn up(args: &UpArgs) -> anyhow::Result<()> {
    let mut launch = LaunchFile::load(&args.launch)?;
    if !args.zenoh_listen.is_empty() {
        launch.bus.zenoh_listen = args.zenoh_listen.clone();
    }
    let stop = StopFlag::from_signals().context("installing the signal handlers")?;
    let log_dir = args
        .logs
        .clone()
        .unwrap_or_else(|| default_log_dir(&launch));
    let mut supervisor = Supervisor::start(
        launch,
        SupervisorOptions {
            command: "up",
            host: args.host.clone(),
            log_dir: log_dir.clone(),
            until_done: args.until_done,
            status: true,
            // A run that ends (a demo, a test) cannot end while a stage
            // that cannot start is restarted; a line waits for a mend.
            give_up_after: args.until_done.then_some(3),
        },
    )?;
    eprintln!(
        "graspline up: pipeline on root {:?} ({}); logs in {}; Ctrl-C stops it",
        supervisor.bus_config().root.as_str(),
        supervisor.bus_config().transport.as_str(),
        log_dir.display()
    );
    supervisor.run(&stop)?;
    if let Some(s) = supervisor.last_ledger() {
        eprintln!(
            "graspline up: stopped; {} objects done, {} accepted, {} replays",
            s.objects_done, s.accepted, s.replays
        );
    }
    Ok(())
}

#[derive(clap::Args)]
pub struct SwapArgs {
    /// The stage: lowering, closing or lifting.
    pub stage: String,
    /// Its new implementation (learned, exact, sim, ...).
    pub implementation: String,
    /// How long to wait for the swap to finish, s.
    #[arg(long, default_value_t = 120, value_parser = crate::stages::timeout_s)]
    pub timeout: u64,
    #[command(flatten)]
    pub bus: BusArgs,
}

#[derive(clap::Args)]
pub struct ScaleArgs {
    /// The stage: lowering, closing or lifting.
    pub stage: String,
    /// Instances to run (1 to 6).
    #[arg(value_parser = crate::stages::instances)]
    pub instances: u16,
    /// How long to wait, s.
    #[arg(long, default_value_t = 120, value_parser = crate::stages::timeout_s)]
    pub timeout: u64,
    #[command(flatten)]
    pub bus: BusArgs,
}

fn stage_named(name: &str) -> anyhow::Result<Stage> {
    stage_role(name)?.stage().context("not a deciding stage")
}

/// Sends `request` to the running supervisor and waits for its answer.
pub fn request(
    bus_args: &BusArgs,
    request: ControlRequest,
    timeout: Duration,
) -> anyhow::Result<()> {
    let config = bus_args.to_config()?;
    let bus = Bus::open(&config, &format!("control-{}", std::process::id()))
        .context("joining the bus")?;
    let answer = exchange(&bus, &config, &request, timeout);
    bus.close_now();
    answer
}

fn exchange(
    bus: &Bus,
    config: &graspline_bus::BusConfig,
    request: &ControlRequest,
    timeout: Duration,
) -> anyhow::Result<()> {
    let mut replies = bus.subscriber(topics::CONTROL_REPLIES)?;
    let requests = bus.publisher(topics::CONTROL)?;
    requests
        .wait_for_subscriber(Duration::from_secs(5))
        .with_context(|| {
            format!(
                "no pipeline runs on root {:?} (start one with `graspline up`)",
                config.root.as_str()
            )
        })?;
    // Sent again each second until answered: the supervisor that runs the
    // stage may be on another host and not yet linked to this process
    // (zenoh's gossip links it a moment after the first subscriber is
    // seen), and a request sent before then never reaches it. The id makes
    // each supervisor carry it out once.
    let deadline = Instant::now() + timeout;
    let mut next_send = Instant::now();
    while Instant::now() < deadline {
        if Instant::now() >= next_send {
            requests.publish(request)?;
            next_send = Instant::now() + Duration::from_secs(1);
        }
        if let Some(reply) = replies.recv_timeout(Duration::from_millis(200))?
            && reply.request == *request
        {
            return match reply.error {
                None => Ok(()),
                Some(e) => bail!("{e}"),
            };
        }
    }
    bail!(
        "no answer within {} s from the supervisor that runs {} (`graspline up` on the host its launch file puts it on)",
        timeout.as_secs(),
        request.stage().as_str()
    )
}

/// An id no other asker's request has: a random draw (`rand`'s thread
/// generator, seeded by the OS).
fn request_id() -> u64 {
    rand::random()
}

pub fn swap(args: &SwapArgs) -> anyhow::Result<()> {
    let stage = stage_named(&args.stage)?;
    let t0 = Instant::now();
    request(
        &args.bus,
        ControlRequest::Swap {
            stage,
            implementation: args.implementation.clone(),
            id: request_id(),
        },
        Duration::from_secs(args.timeout),
    )?;
    println!(
        "{} now runs {} (swapped in {:.1} s; the old instances drained first)",
        args.stage,
        args.implementation,
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}

pub fn scale(args: &ScaleArgs) -> anyhow::Result<()> {
    let stage = stage_named(&args.stage)?;
    request(
        &args.bus,
        ControlRequest::Scale {
            stage,
            instances: args.instances,
            id: request_id(),
        },
        Duration::from_secs(args.timeout),
    )?;
    println!("{} runs {} instance(s)", args.stage, args.instances);
    Ok(())
}
