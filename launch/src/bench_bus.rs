//! `graspline bench bus`: latency and throughput of the bus between two
//! processes, for each transport and message size. The driver is this
//! process; the echo is a child started from this same executable.

use std::net::TcpListener;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use anyhow::{Context, bail};
use graspline_bus::bench::{self, BenchMessage, BenchPlan, BenchResult};
use graspline_bus::{Bus, BusArgs, BusConfig, Transport};
use graspline_proto::Root;
use indicatif::{ProgressBar, ProgressStyle};

#[derive(clap::Args)]
pub struct BenchBusArgs {
    /// Print `{"results":[...]}` instead of a table.
    #[arg(long)]
    json: bool,
    /// Transports to measure, comma-separated.
    #[arg(long, value_enum, value_delimiter = ',', default_values = ["iceoryx2", "zenoh"])]
    transports: Vec<Transport>,
    /// Messages to measure, comma-separated.
    #[arg(long, value_enum, value_delimiter = ',', default_values = ["reason", "image"])]
    messages: Vec<BenchMessage>,
    /// Microseconds each receiver spins before blocking (0: block at once).
    #[arg(long, default_value_t = 20)]
    spin_us: u64,
    #[command(flatten)]
    plan: PlanArgs,
}

#[derive(clap::Args, Clone, Copy)]
pub struct PlanArgs {
    /// Round trips measured for latency.
    #[arg(long, default_value_t = BenchPlan::default().latency_samples)]
    samples: usize,
    /// Messages in the throughput burst.
    #[arg(long, default_value_t = BenchPlan::default().burst)]
    burst: usize,
    /// Round trips before measuring.
    #[arg(long, default_value_t = BenchPlan::default().warmup)]
    warmup: usize,
}

impl PlanArgs {
    fn plan(&self) -> anyhow::Result<BenchPlan> {
        if self.samples == 0 || self.burst == 0 {
            bail!("--samples and --burst must be at least 1");
        }
        Ok(BenchPlan {
            warmup: self.warmup,
            latency_samples: self.samples,
            burst: self.burst,
        })
    }

    fn flags(&self) -> Vec<String> {
        vec![
            "--samples".into(),
            self.samples.to_string(),
            "--burst".into(),
            self.burst.to_string(),
            "--warmup".into(),
            self.warmup.to_string(),
        ]
    }
}

#[derive(clap::Args)]
pub struct EchoArgs {
    #[command(flatten)]
    bus: BusArgs,
    #[arg(long, value_enum)]
    message: BenchMessage,
    #[command(flatten)]
    plan: PlanArgs,
}

/// Kills the echo if the driver fails, so no child outlives the bench.
struct EchoChild(Child);

impl Drop for EchoChild {
    fn drop(&mut self) {
        if matches!(self.0.try_wait(), Ok(None)) {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

fn loopback_endpoint() -> anyhow::Result<String> {
    let port = TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .context("finding a free loopback port for zenoh")?
        .port();
    Ok(format!("tcp/127.0.0.1:{port}"))
}

fn measure(
    transport: Transport,
    message: BenchMessage,
    spin_us: u64,
    plan: &PlanArgs,
) -> anyhow::Result<BenchResult> {
    // One fixed root per message; its node counter is removed at the end.
    let root = Root::new(&format!("graspline-bench-{}", message.as_str()))?;
    let mut driver = BusConfig {
        transport,
        root,
        spin_before_block: Duration::from_micros(spin_us),
        ..BusConfig::default()
    };
    let mut echo = driver.clone();
    if transport == Transport::Zenoh {
        let endpoint = loopback_endpoint()?;
        driver.zenoh.listen = vec![endpoint.clone()];
        echo.zenoh.connect = vec![endpoint];
    }
    let exe = std::env::current_exe().context("locating the graspline executable")?;
    let child = Command::new(exe)
        .args(["bench", "bus-echo", "--message", message.as_str()])
        .args(plan.flags())
        .args(BusArgs::to_flags(&echo))
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .spawn()
        .context("starting the bench echo process")?;
    let mut child = EchoChild(child);
    let bus = Bus::open(&driver, "bench-driver")?;
    let result = bench::drive(&bus, message, &plan.plan()?)
        .with_context(|| format!("{} {} bench", transport.as_str(), message.as_str()))?;
    let status = child.0.wait().context("waiting for the bench echo")?;
    drop(bus);
    Bus::remove_root_leftovers(&driver);
    if !status.success() {
        bail!("the bench echo process failed ({status})");
    }
    Ok(result)
}

pub fn run(args: &BenchBusArgs) -> anyhow::Result<()> {
    args.plan.plan()?;
    let rows: Vec<_> = args
        .transports
        .iter()
        .flat_map(|&t| args.messages.iter().map(move |&m| (t, m)))
        .collect();
    let progress = ProgressBar::new(rows.len() as u64).with_style(
        ProgressStyle::with_template("{bar:20} {pos}/{len} {msg}").expect("valid template"),
    );
    let mut results = Vec::new();
    for (transport, message) in rows {
        progress.set_message(format!("{} {}", transport.as_str(), message.as_str()));
        results.push(measure(transport, message, args.spin_us, &args.plan)?);
        progress.inc(1);
    }
    progress.finish_and_clear();
    if args.json {
        println!("{}", serde_json::json!({ "results": results }));
    } else {
        print_table(&results);
    }
    Ok(())
}

fn print_table(results: &[BenchResult]) {
    println!(
        "{:<10} {:<8} {:>8} {:>10} {:>10} {:>12}",
        "transport", "message", "spin us", "p50 us", "p99 us", "msgs/s"
    );
    for r in results {
        println!(
            "{:<10} {:<8} {:>8} {:>10.1} {:>10.1} {:>12.0}",
            r.transport, r.message, r.spin_us, r.p50_us, r.p99_us, r.msgs_per_s
        );
    }
}

pub fn echo(args: &EchoArgs) -> anyhow::Result<()> {
    let config = args.bus.to_config()?;
    let bus = Bus::open(&config, "bench-echo")?;
    bench::echo(&bus, args.message, &args.plan.plan()?)?;
    Ok(())
}
