//! The supervisor behind `graspline up`, `demo` and `plan`: starts the
//! processes a launch file names for this host, restarts a crashed one
//! with backoff, swaps and scales stages on request with nothing lost,
//! shows a status line, and stops everything in order: the source first
//! (it finishes the work in flight), then the stages (they drain), the
//! recorder last (it takes in the final events).

use std::collections::VecDeque;
use std::fs::{File, OpenOptions};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use graspline_bus::{Bus, BusArgs, BusConfig, Subscriber};
use graspline_pipeline::{SUPERVISED_ENV, StopFlag};
use graspline_proto::{ControlReply, ControlRequest, LedgerStatus, MemberState, Stage, topics};
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;

use crate::launchfile::{LaunchFile, stage_role};
use crate::stages::Role;

/// One process under supervision.
#[derive(Debug)]
struct Proc {
    role: Role,
    member: u32,
    implementation: String,
    child: Option<Child>,
    started: Instant,
    restarts: u32,
    restart_at: Option<Instant>,
    /// Asked to stop (swap, scale down, shutdown): its exit is expected.
    retiring: bool,
    /// A recorder stopped for want of disk space: started again once its
    /// folder has room (the line holds meanwhile, admitting nothing).
    waiting_for_room: bool,
}

#[derive(Debug)]
struct Swap {
    request: ControlRequest,
    stage: Stage,
    new_members: Vec<u32>,
    old_members: Vec<u32>,
    retired: bool,
    deadline: Instant,
}

/// Options beside the launch file.
#[derive(Debug, Clone)]
pub struct SupervisorOptions {
    /// The subcommand running it (`up`, `plan`, `demo`, `bench`): what its
    /// lines on stderr begin with, so a user of `plan` is not told about
    /// an `up` they never ran.
    pub command: &'static str,
    /// This host's name in the launch file (default "local").
    pub host: String,
    /// Where each process's stderr goes.
    pub log_dir: PathBuf,
    /// Source: stop once every object is done (demo).
    pub until_done: bool,
    /// Print a status line.
    pub status: bool,
    /// Stop the run with a process's own last words once it has exited
    /// this many times in a row, each time within [`STEADY_RUN`] of its
    /// start: for a throwaway run (`plan`, `demo`, `bench`), whose stage
    /// that cannot start (weights missing or of another network) would
    /// otherwise be restarted until the caller's timeout, and for `up
    /// --until-done`. `None` restarts it for ever (`up`: the line keeps
    /// running while someone mends it).
    pub give_up_after: Option<u32>,
}

/// A process that ran this long before it exited was running: its
/// restart backoff starts again, and it does not count towards
/// [`SupervisorOptions::give_up_after`].
const STEADY_RUN: Duration = Duration::from_secs(10);

/// The recording's folder and the room its recorder keeps free there.
#[derive(Debug)]
struct Room {
    folder: PathBuf,
    min_free: u64,
    checked: Option<Instant>,
}

impl Room {
    fn of(recorder: Option<&crate::launchfile::RecorderSection>) -> anyhow::Result<Self> {
        let (folder, min_free_mib) = match recorder {
            Some(r) => (
                graspline_recorder::recording_folder(&r.out).to_owned(),
                r.min_free_mib().map_err(anyhow::Error::msg)?,
            ),
            None => (PathBuf::from("."), 0),
        };
        Ok(Self {
            folder,
            min_free: min_free_mib << 20,
            checked: None,
        })
    }

    /// Whether the folder has the room kept free, asked at most once a
    /// second (with a margin of an eighth, so that a recorder started
    /// on the edge does not stop again at once).
    fn has_room(&mut self, now: Instant) -> bool {
        if self
            .checked
            .is_some_and(|t| now.duration_since(t) < Duration::from_secs(1))
        {
            return false;
        }
        self.checked = Some(now);
        graspline_recorder::free_bytes(&self.folder).is_none_or(|free| free >= self.needed())
    }

    /// The bytes free it waits for.
    fn needed(&self) -> u64 {
        self.min_free + self.min_free / 8
    }
}

/// A process's log past this is rotated: a plant runs for weeks, and a
/// process that warns in a loop would fill the disk.
const MAX_LOG_BYTES: u64 = 16 << 20;

/// How often the logs' sizes are looked at.
const LOG_CHECK_EVERY: Duration = Duration::from_secs(10);

/// Rotates each `*.log` in `dir` over `max` bytes: copied to `*.log.1`
/// (the one before is replaced) and emptied. The process keeps writing
/// to its open file, which appends from the new end. A line written
/// between the copy and the emptying is lost, as with logrotate's
/// copytruncate; a log is at most twice `max`.
fn rotate_logs(dir: &Path, max: u64) {
    for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let path = entry.path();
        if path.extension().is_none_or(|e| e != "log")
            || entry.metadata().is_ok_and(|m| m.len() <= max)
        {
            continue;
        }
        let old = path.with_extension("log.1");
        let rotated = std::fs::copy(&path, &old)
            .and_then(|_| OpenOptions::new().write(true).open(&path))
            .and_then(|f| f.set_len(0));
        if let Err(e) = rotated {
            tracing::warn!("rotating {}: {e}", path.display());
        }
    }
}

/// The last line a process wrote to its log, without the binary's
/// `graspline: ` prefix: what it died of, if it said.
fn last_words(log: &Path) -> Option<String> {
    let text = std::fs::read_to_string(log).ok()?;
    let line = text.lines().rev().find(|l| !l.trim().is_empty())?;
    Some(
        line.strip_prefix("graspline: ")
            .unwrap_or(line)
            .trim()
            .to_owned(),
    )
}

/// The running pipeline.
pub struct Supervisor {
    exe: PathBuf,
    launch: LaunchFile,
    config: BusConfig,
    options: SupervisorOptions,
    procs: Vec<Proc>,
    next_member: u32,
    bus: Bus,
    ledger: Subscriber<LedgerStatus>,
    control: Subscriber<ControlRequest>,
    replies: graspline_bus::Publisher<ControlReply>,
    last: Option<(Instant, LedgerStatus)>,
    swaps: VecDeque<Swap>,
    /// The latest answers given, for askers that ask again.
    answered: VecDeque<ControlReply>,
    rate: VecDeque<(Instant, u64)>,
    started: Instant,
    status_bar: indicatif::ProgressBar,
    last_line: std::cell::Cell<Instant>,
    room: Room,
    logs_checked: Instant,
    // Last: dropped after every port and the bus above.
    _leftovers: RootLeftovers,
}

/// Removes the root's last trace in shared memory when the supervisor
/// goes (if no other process of the root remains).
struct RootLeftovers(BusConfig);

impl Drop for RootLeftovers {
    fn drop(&mut self) {
        Bus::remove_root_leftovers(&self.0);
    }
}

/// The bus of the processes a supervisor on `config` starts. Over zenoh
/// the supervisor is its host's meeting point: its children dial its
/// listeners (and the file's peers), and zenoh's gossip then links every
/// process to every other directly, by the addresses each listens on. So
/// a child listens on the supervisor's addresses, on any free port: on
/// loopback, as a child with no listener would, another host's processes
/// are told of an address they cannot reach, and no data crosses.
fn child_bus(config: &BusConfig) -> BusConfig {
    let mut c = config.clone();
    if c.transport == graspline_bus::Transport::Zenoh {
        let hub = c
            .zenoh
            .listen
            .iter()
            .map(|e| e.replace("0.0.0.0", "127.0.0.1"));
        let mut connect: Vec<String> = Vec::new();
        for e in hub.chain(c.zenoh.connect.iter().cloned()) {
            // The file's peers name this host's listener too.
            if !connect.contains(&e) {
                connect.push(e);
            }
        }
        let mut listen: Vec<String> = Vec::new();
        for e in c.zenoh.listen.iter().filter_map(|e| any_port(e)) {
            if !listen.contains(&e) {
                listen.push(e);
            }
        }
        c.zenoh.connect = connect;
        c.zenoh.listen = listen;
    }
    c
}

/// Whether dialling `endpoint` reaches one of `listen`: the same
/// endpoint, or this host's own address on the port of a listener on every
/// interface (`tcp/0.0.0.0:7447`, as one launch file for every host has
/// each dial all hosts).
fn dials_itself(endpoint: &str, listen: &[String]) -> bool {
    let split = |e: &str| -> Option<(std::net::IpAddr, u16)> {
        let a: std::net::SocketAddr = graspline_bus::endpoint_parts(e)?.1.parse().ok()?;
        Some((a.ip(), a.port()))
    };
    listen.iter().any(|l| {
        l == endpoint
            || matches!((split(l), split(endpoint)), (Some((any, port)), Some((ip, p)))
                if any.is_unspecified() && port == p
                    // Only an address of this host can be bound.
                    && std::net::UdpSocket::bind((ip, 0)).is_ok())
    })
}

/// `endpoint` on the same address and any free port (`tcp/10.0.0.1:7447`
/// -> `tcp/10.0.0.1:0`); `None` for one without a port.
fn any_port(endpoint: &str) -> Option<String> {
    let (protocol, address, suffix) = graspline_bus::endpoint_parts(endpoint)?;
    let (host, port) = address.rsplit_once(':')?;
    port.parse::<u16>().ok()?;
    Some(format!("{protocol}/{host}:0{suffix}"))
}

/// A zenoh endpoint on a loopback port free now.
pub fn free_loopback_endpoint() -> anyhow::Result<String> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .context("finding a free loopback port for zenoh")?
        .port();
    Ok(format!("tcp/127.0.0.1:{port}"))
}

fn backoff(restarts: u32) -> Duration {
    Duration::from_millis(100u64.saturating_mul(1 << restarts.min(6))).min(Duration::from_secs(5))
}

/// Orders a child to stop (drain and exit): the supervisor's own signal,
/// which a group's or a cgroup's SIGTERM or SIGINT is not
/// ([`graspline_pipeline::stop`]).
fn order_stop(child: &Child) {
    // The process may already be gone; nothing to do then.
    let _ = kill(Pid::from_raw(child.id() as i32), Signal::SIGUSR1);
}

impl Supervisor {
    /// Starts every process `launch` puts on this host.
    pub fn start(launch: LaunchFile, options: SupervisorOptions) -> anyhow::Result<Self> {
        let hosts = launch.hosts();
        if !hosts.contains(options.host.as_str()) {
            // A misspelt or forgotten --host would run a supervisor with
            // nothing to supervise, silently.
            bail!(
                "the launch file puts nothing on host {:?}; its hosts: {} (give one with --host)",
                options.host,
                hosts.into_iter().collect::<Vec<_>>().join(", ")
            );
        }
        let mut config = launch.bus_config()?;
        if config.transport == graspline_bus::Transport::Zenoh && config.zenoh.listen.is_empty() {
            // Its children meet at its listener (`child_bus`): with none
            // named they would dial nothing and never hear each other.
            config.zenoh.listen = vec![free_loopback_endpoint()?];
        }
        // Dialling its own listener is an error zenoh logs loudly.
        let mut own = config.clone();
        let listen = own.zenoh.listen.clone();
        own.zenoh.connect.retain(|e| !dials_itself(e, &listen));
        let exe = std::env::current_exe().context("finding the graspline executable")?;
        std::fs::create_dir_all(&options.log_dir)
            .with_context(|| format!("creating {}", options.log_dir.display()))?;
        let bus = Bus::open(&own, &format!("supervisor-{}", std::process::id()))
            .context("joining the bus")?;
        bus.reap_dead_nodes();
        let status_bar = if options.status {
            indicatif::ProgressBar::new_spinner()
        } else {
            indicatif::ProgressBar::hidden()
        };
        let mut s = Self {
            exe,
            ledger: bus.subscriber(topics::LEDGER)?,
            control: bus.subscriber(topics::CONTROL)?,
            replies: bus.publisher(topics::CONTROL_REPLIES)?,
            bus,
            config,
            options,
            procs: Vec::new(),
            next_member: 1,
            last: None,
            swaps: VecDeque::new(),
            answered: VecDeque::new(),
            rate: VecDeque::new(),
            started: Instant::now(),
            status_bar,
            last_line: std::cell::Cell::new(Instant::now()),
            room: Room::of(launch.recorder.as_ref())?,
            logs_checked: Instant::now(),
            _leftovers: RootLeftovers(own.clone()),
            launch,
        };
        // A journal left by a run that did not finish (its `up` killed,
        // its host restarted) is taken over by this run's source, which
        // first finishes the work that run admitted.
        if std::fs::metadata(s.journal()).is_ok_and(|m| m.len() > 0) {
            eprintln!(
                "graspline {}: {} holds an unfinished run: its work in flight is finished first, then its feed goes on (delete the file to start afresh)",
                s.options.command,
                s.journal().display()
            );
        }
        let here = s.options.host.clone();
        if s.launch.recorder.as_ref().is_some_and(|r| r.host == here) {
            s.spawn(Role::Recorder, "mcap".into())?;
        }
        let stages: Vec<(String, crate::launchfile::StageSection)> = s
            .launch
            .stages
            .iter()
            .filter(|(_, st)| st.host == here)
            .map(|(n, st)| (n.clone(), st.clone()))
            .collect();
        for (name, st) in stages {
            let role = stage_role(&name)?;
            for _ in 0..st.instances {
                s.spawn(role, st.implementation.clone())?;
            }
        }
        if s.launch.source.host == here {
            s.spawn(Role::Source, "sim".into())?;
        }
        Ok(s)
    }

    /// The bus configuration of the pipeline.
    pub fn bus_config(&self) -> &BusConfig {
        &self.config
    }

    fn command(
        &self,
        role: Role,
        member: u32,
        implementation: &str,
        restart: bool,
    ) -> anyhow::Result<Command> {
        let mut cmd = Command::new(&self.exe);
        // A group of its own: Ctrl-C at the terminal (SIGINT to the
        // foreground group) or `timeout` reaches the supervisor alone,
        // which then stops the children in order, so that the source
        // sees its work in flight finished before the stages go.
        std::os::unix::process::CommandExt::process_group(&mut cmd, 0);
        cmd.arg("stage")
            .arg(role.as_str())
            .args(["--impl", implementation, "--member", &member.to_string()])
            .args(BusArgs::to_flags(&self.child_bus()))
            .env(SUPERVISED_ENV, "1")
            // Processes are the unit of parallelism: a stage's networks on
            // one thread each, rather than every process's thread pool
            // fighting over the same cores (the user's setting wins).
            .env(
                "RAYON_NUM_THREADS",
                std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "1".into()),
            )
            .stdin(Stdio::null())
            .stdout(Stdio::null());
        match role {
            Role::Source => {
                cmd.args(["--objects", &self.launch.source.objects.to_string()])
                    .args(["--seed", &self.launch.source.seed.to_string()])
                    .arg("--journal")
                    .arg(self.journal());
                cmd.arg("--gripper").arg(self.gripper_file()?);
                if let Some(kib) = self.launch.source.journal_rewrite_kib {
                    cmd.args(["--journal-rewrite-kib", &kib.to_string()]);
                }
                if self.launch.recorder.is_some() {
                    cmd.arg("--await-recorder");
                }
            }
            Role::Recorder => {
                let out = self
                    .launch
                    .recorder
                    .as_ref()
                    .map(|r| r.out.clone())
                    .unwrap_or_default();
                cmd.arg("--out").arg(out);
                if restart {
                    cmd.arg("--resume");
                }
                if let Some(r) = &self.launch.recorder {
                    if let Some(m) = r.rotate_minutes {
                        cmd.args(["--rotate-minutes", &m.to_string()]);
                    }
                    if let Some(d) = r.keep_days {
                        cmd.args(["--keep-days", &d.to_string()]);
                    }
                    if let Some(g) = r.keep_gib {
                        cmd.args(["--keep-gib", &g.to_string()]);
                    }
                    let mib = r.min_free_mib().map_err(anyhow::Error::msg)?;
                    cmd.args(["--min-free-mib", &mib.to_string()]);
                }
            }
            Role::Closing | Role::Lifting => {
                if let Some(n) = self
                    .launch
                    .stages
                    .get(role.as_str())
                    .and_then(|s| s.mirrors)
                {
                    cmd.args(["--mirrors", &n.to_string()]);
                }
            }
            Role::Lowering => {}
        }
        let log = self
            .options
            .log_dir
            .join(format!("{}-{member}.log", role.as_str()));
        let file: File = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log)
            .with_context(|| format!("opening {}", log.display()))?;
        cmd.stderr(file);
        Ok(cmd)
    }

    /// The bus of the processes it starts: [`child_bus`].
    fn child_bus(&self) -> BusConfig {
        child_bus(&self.config)
    }

    /// The source's journal: a restarted source takes it over; a new run
    /// starts without one.
    /// The launch file's `[gripper]` as a gripper file for the source,
    /// written beside the journal.
    fn gripper_file(&self) -> anyhow::Result<PathBuf> {
        let path = self.journal().with_file_name("gripper.toml");
        std::fs::write(&path, self.launch.gripper.to_toml())
            .with_context(|| format!("writing {}", path.display()))?;
        Ok(path)
    }

    fn journal(&self) -> PathBuf {
        self.options.log_dir.join("source.journal")
    }

    fn spawn(&mut self, role: Role, implementation: String) -> anyhow::Result<u32> {
        let member = self.next_member;
        self.next_member += 1;
        let child = self
            .command(role, member, &implementation, false)?
            .spawn()
            .with_context(|| format!("starting {} {member}", role.as_str()))?;
        self.procs.push(Proc {
            role,
            member,
            implementation,
            child: Some(child),
            started: Instant::now(),
            restarts: 0,
            restart_at: None,
            retiring: false,
            waiting_for_room: false,
        });
        Ok(member)
    }

    /// The latest ledger heard, however old: after a stop, the run's
    /// last totals (the source has gone, and the stages took a while to
    /// drain).
    pub fn last_ledger(&self) -> Option<&LedgerStatus> {
        self.last.as_ref().map(|(_, s)| s)
    }

    /// The latest ledger heard, if fresh.
    pub fn ledger(&self) -> Option<&LedgerStatus> {
        self.last
            .as_ref()
            .filter(|(t, _)| t.elapsed() < Duration::from_secs(2))
            .map(|(_, s)| s)
    }

    /// Process ids of the running processes of `role`.
    pub fn pids(&self, role: Role) -> Vec<u32> {
        self.procs
            .iter()
            .filter(|p| p.role == role && !p.retiring)
            .filter_map(|p| p.child.as_ref().map(Child::id))
            .collect()
    }

    /// Processes restarted after a crash, so far.
    pub fn restarts(&self) -> u32 {
        self.procs.iter().map(|p| p.restarts).sum()
    }

    /// One round of supervision (call every ~100 ms).
    pub fn step(&mut self) -> anyhow::Result<()> {
        let now = Instant::now();
        while let Some(s) = self.ledger.recv_timeout(Duration::ZERO)? {
            self.rate.push_back((now, s.objects_done));
            self.last = Some((now, s));
        }
        while self
            .rate
            .front()
            .is_some_and(|(t, _)| now.duration_since(*t) > Duration::from_secs(5))
        {
            self.rate.pop_front();
        }
        // Crashes and restarts.
        let mut restart = Vec::new();
        let mut reap = false;
        let room = &mut self.room;
        let mut failed_swaps = Vec::new();
        for (i, p) in self.procs.iter_mut().enumerate() {
            if let Some(child) = &mut p.child
                && let Some(status) = child.try_wait()?
            {
                p.child = None;
                reap = true;
                if !p.retiring {
                    let log =
                        self.options
                            .log_dir
                            .join(format!("{}-{}.log", p.role.as_str(), p.member));
                    let why = last_words(&log).map_or_else(String::new, |w| format!(": {w}"));
                    // A swap's new instance that exits before the old ones
                    // retire (new weights that do not load, say) ends the
                    // swap: the old ones go on serving, and it is not
                    // restarted into the same failure.
                    if let Some(k) = self
                        .swaps
                        .iter()
                        .position(|w| !w.retired && w.new_members.contains(&p.member))
                    {
                        p.retiring = true;
                        failed_swaps.push((
                            k,
                            format!(
                                "the new {} instance exited ({status}{why}); the old ones go on \
                                 serving; its log: {}",
                                p.role.as_str(),
                                log.display()
                            ),
                        ));
                        continue;
                    }
                    if p.role == Role::Recorder && status.code() == Some(crate::EXIT_DISK_FULL) {
                        eprintln!(
                            "graspline {}: the recorder stopped: its disk is full{why}. The line \
                             holds, admitting nothing new, until {} has {:.1} MiB free; the \
                             recording then goes on",
                            self.options.command,
                            room.folder.display(),
                            room.needed() as f64 / f64::from(1 << 20)
                        );
                        p.waiting_for_room = true;
                        continue;
                    }
                    let in_a_row = if p.started.elapsed() > STEADY_RUN {
                        1
                    } else {
                        p.restarts + 1
                    };
                    if self.options.give_up_after.is_some_and(|n| in_a_row >= n) {
                        bail!(
                            "the {} stage exits as it starts ({status}{why}); its log: {}",
                            p.role.as_str(),
                            log.display()
                        );
                    }
                    let delay = backoff(p.restarts);
                    eprintln!(
                        "graspline {}: {} {} exited ({status}{why}); restarting in {} ms",
                        self.options.command,
                        p.role.as_str(),
                        p.member,
                        delay.as_millis()
                    );
                    p.restart_at = Some(now + delay);
                }
            }
            if p.waiting_for_room && room.has_room(now) {
                eprintln!(
                    "graspline {}: {} has room again: the recording goes on",
                    self.options.command,
                    room.folder.display()
                );
                p.waiting_for_room = false;
                p.restart_at = Some(now);
            }
            if p.child.is_none() && p.restart_at.is_some_and(|t| now >= t) {
                restart.push(i);
            }
        }
        // Latest first, so the earlier indices stay valid.
        failed_swaps.sort_by_key(|&(k, _)| std::cmp::Reverse(k));
        failed_swaps.dedup_by_key(|(k, _)| *k);
        for (k, error) in failed_swaps {
            let swap = self.swaps.remove(k).expect("found above");
            let what = match swap.request {
                ControlRequest::Swap { .. } => "swap",
                ControlRequest::Scale { .. } => "scale",
            };
            eprintln!(
                "graspline {}: {what} of {} refused: {error}",
                self.options.command,
                swap.stage.as_str()
            );
            for p in self
                .procs
                .iter_mut()
                .filter(|p| swap.new_members.contains(&p.member))
            {
                p.retiring = true;
                if let Some(c) = &p.child {
                    order_stop(c);
                }
            }
            self.answer(ControlReply {
                request: swap.request,
                error: Some(error),
            })?;
        }
        if reap {
            // A killed process leaves its ports in shared memory; removing
            // them at once keeps publishers from waiting on its queues.
            self.bus.reap_dead_nodes();
        }
        for i in restart {
            // A restarted stage is a new member: the source then tells the
            // dead one's work from the new one's and replays it.
            let member = self.next_member;
            self.next_member += 1;
            let (role, implementation) = (self.procs[i].role, self.procs[i].implementation.clone());
            let child = self.command(role, member, &implementation, true)?.spawn()?;
            let p = &mut self.procs[i];
            // Backoff grows with crashes in a row; a steady run resets it.
            p.restarts = if p.started.elapsed() > STEADY_RUN {
                1
            } else {
                p.restarts + 1
            };
            p.member = member;
            p.child = Some(child);
            p.started = now;
            p.restart_at = None;
        }
        self.procs
            .retain(|p| p.child.is_some() || p.restart_at.is_some() || p.waiting_for_room);
        // Requests. Every host's supervisor hears each one; the one whose
        // host the launch file puts the stage on carries it out and answers
        // (another would start the stage where it does not belong).
        while let Some(request) = self.control.recv_timeout(Duration::ZERO)? {
            if !self.runs_here(request.stage()) {
                continue;
            }
            // An asker sends again until answered: once under way, a
            // request is not begun again; once answered, it is answered
            // again (the answer may not have reached the asker).
            if self.swaps.iter().any(|s| s.request == request) {
                continue;
            }
            if let Some(reply) = self.answered.iter().find(|r| r.request == request) {
                self.replies.publish(reply)?;
                continue;
            }
            if let Err(e) = self.begin(request.clone()) {
                self.answer(ControlReply {
                    request,
                    error: Some(format!("{e:#}")),
                })?;
            }
        }
        self.advance_swaps(now)?;
        if self.logs_checked.elapsed() >= LOG_CHECK_EVERY {
            self.logs_checked = now;
            rotate_logs(&self.options.log_dir, MAX_LOG_BYTES);
        }
        self.show();
        Ok(())
    }

    fn begin(&mut self, request: ControlRequest) -> anyhow::Result<()> {
        let (stage, implementation, count) = match &request {
            ControlRequest::Swap {
                stage,
                implementation,
                ..
            } => {
                let role = Role::of_stage(*stage)
                    .with_context(|| format!("the {} cannot be swapped", stage.as_str()))?;
                if !role.implementations().contains(&implementation.as_str()) {
                    anyhow::bail!(
                        "{} has no implementation {implementation:?}: use one of {:?}",
                        stage.as_str(),
                        role.implementations()
                    );
                }
                let n = self.members_of(*stage).len().max(1);
                (*stage, implementation.clone(), n)
            }
            ControlRequest::Scale {
                stage, instances, ..
            } => {
                let role = Role::of_stage(*stage)
                    .with_context(|| format!("the {} cannot be scaled", stage.as_str()))?;
                anyhow::ensure!(
                    (1..=crate::launchfile::MAX_INSTANCES).contains(instances),
                    "{instances} instances: a stage runs 1 to {}",
                    crate::launchfile::MAX_INSTANCES
                );
                let current = self.members_of(*stage);
                let implementation = self
                    .procs
                    .iter()
                    .find(|p| p.role == role && !p.retiring)
                    .map(|p| p.implementation.clone())
                    .unwrap_or_else(|| "learned".into());
                let want = *instances as usize;
                if want < current.len() {
                    // Scale down: retire the newest; they drain.
                    let old = current[want..].to_vec();
                    let stage = *stage;
                    self.swaps.push_back(Swap {
                        request,
                        stage,
                        new_members: Vec::new(),
                        old_members: old,
                        retired: false,
                        deadline: Instant::now() + Duration::from_secs(120),
                    });
                    return Ok(());
                }
                (*stage, implementation, want - current.len())
            }
        };
        let role = Role::of_stage(stage).expect("checked");
        let old = match request {
            ControlRequest::Swap { .. } => self.members_of(stage),
            ControlRequest::Scale { .. } => Vec::new(),
        };
        let mut new_members = Vec::new();
        for _ in 0..count {
            new_members.push(self.spawn(role, implementation.clone())?);
        }
        self.swaps.push_back(Swap {
            request,
            stage,
            new_members,
            old_members: old,
            retired: false,
            deadline: Instant::now() + Duration::from_secs(120),
        });
        Ok(())
    }

    /// Publishes `reply`, and keeps it for an asker that asks again.
    fn answer(&mut self, mut reply: ControlReply) -> anyhow::Result<()> {
        // An instance's last words may be long: the reply must still send.
        graspline_proto::limits::Clamp::clamp(&mut reply);
        self.replies.publish(&reply)?;
        if self.answered.len() == 64 {
            self.answered.pop_front();
        }
        self.answered.push_back(reply);
        Ok(())
    }

    /// Whether the launch file puts `stage` on this host.
    fn runs_here(&self, stage: Stage) -> bool {
        self.launch
            .stages
            .get(stage.as_str())
            .is_some_and(|s| s.host == self.options.host)
    }

    fn members_of(&self, stage: Stage) -> Vec<u32> {
        let role = Role::of_stage(stage);
        self.procs
            .iter()
            .filter(|p| Some(p.role) == role && !p.retiring)
            .map(|p| p.member)
            .collect()
    }

    fn advance_swaps(&mut self, now: Instant) -> anyhow::Result<()> {
        let Some(swap) = self.swaps.front_mut() else {
            return Ok(());
        };
        if !swap.retired {
            // The old ones go only once the source addresses the new ones.
            let serving = |m: u32| {
                self.last.as_ref().is_some_and(|(_, s)| {
                    s.members.iter().any(|l| {
                        l.stage == swap.stage && l.member == m && l.state == MemberState::Serving
                    })
                })
            };
            if swap.new_members.iter().all(|&m| serving(m)) {
                for p in self
                    .procs
                    .iter_mut()
                    .filter(|p| swap.old_members.contains(&p.member))
                {
                    p.retiring = true;
                    if let Some(c) = &p.child {
                        order_stop(c);
                    }
                }
                swap.retired = true;
            }
        }
        let old_gone = swap.retired
            && !self
                .procs
                .iter()
                .any(|p| swap.old_members.contains(&p.member) && p.child.is_some());
        let timed_out = now > swap.deadline;
        if old_gone || timed_out {
            let swap = self.swaps.pop_front().expect("front exists");
            self.answer(ControlReply {
                request: swap.request,
                error: timed_out.then(|| "timed out waiting for the new instances to serve".into()),
            })?;
        }
        Ok(())
    }

    fn show(&self) {
        let Some(s) = self.ledger() else {
            self.status_bar
                .set_message("waiting for the source's ledger...");
            self.status_bar.tick();
            return;
        };
        let rate = match (self.rate.front(), self.rate.back()) {
            (Some((t0, n0)), Some((t1, n1))) if t1 > t0 => {
                (n1 - n0) as f64 / t1.duration_since(*t0).as_secs_f64()
            }
            _ => 0.0,
        };
        let drops: Vec<String> = s
            .dropped
            .iter()
            .map(|d| format!("{} {}", d.reason.as_str(), d.count))
            .collect();
        let members = members_by_stage(&s.members);
        let held = if self.procs.iter().any(|p| p.waiting_for_room) {
            " | HELD: the recorder waits for disk room"
        } else {
            ""
        };
        let line = format!(
            "{:.1} objects/s | {} done | {} in flight | {} accepted | dropped: {} | serving: {} | {} replays | up {:.0} s{held}",
            rate,
            s.objects_done,
            s.candidates_in_flight,
            s.accepted,
            if drops.is_empty() {
                "none".into()
            } else {
                drops.join(", ")
            },
            members,
            s.replays,
            self.started.elapsed().as_secs_f64()
        );
        if self.status_bar.is_hidden() {
            // No terminal (a service's log): a plain line every 10 s.
            if self.options.status && self.last_line.get().elapsed() >= Duration::from_secs(10) {
                eprintln!("graspline {}: {line}", self.options.command);
                self.last_line.set(Instant::now());
            }
        } else {
            self.status_bar.set_message(line);
            self.status_bar.tick();
        }
    }

    /// Whether a finite source has finished every object.
    pub fn done(&self) -> bool {
        // A recorder waiting for room has records still to take (the
        // source resends them to the one started then).
        self.swaps.is_empty()
            && !self.procs.iter().any(|p| p.waiting_for_room)
            && self.ledger().is_some_and(|s| {
                s.objects_left == 0
                    && s.candidates_in_flight == 0
                    && s.objects_done >= self.launch.source.objects
                    && s.objects_done == s.objects_admitted
            })
    }

    /// Runs until `stop` (or, with `until_done`, until every object is
    /// done), then shuts down; on an error too, before returning it.
    pub fn run(&mut self, stop: &StopFlag) -> anyhow::Result<()> {
        loop {
            let finished = self.options.until_done && self.done();
            if stop.is_set() || finished {
                break;
            }
            if let Err(e) = self.step() {
                // Stopped as a finished run is, not killed: the recorder
                // closes its file, and a stage killed as it stops can leave
                // its iceoryx2 node behind (ARCHITECTURE.md, the bus).
                if let Err(stop) = self.shutdown() {
                    tracing::warn!("stopping after the error: {stop:#}");
                }
                return Err(e);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        self.shutdown()?;
        self.keep_or_clear_journal();
        Ok(())
    }

    /// A run that finished leaves its journal as `source.journal.finished`
    /// (its accounting, to read), so the next `up` starts afresh; one
    /// stopped with its feed or work unfinished keeps it, for the next
    /// `up` on this launch file to go on from.
    fn keep_or_clear_journal(&self) {
        let journal = self.journal();
        if !journal.exists() {
            return;
        }
        if self.done() {
            let finished = journal.with_extension("journal.finished");
            if let Err(e) = std::fs::rename(&journal, &finished) {
                tracing::warn!("could not move {} aside: {e}", journal.display());
            }
        } else {
            eprintln!(
                "graspline {}: the run is unfinished; {} keeps its place for the next `up` on this launch file",
                self.options.command,
                journal.display()
            );
        }
    }

    /// Deletes the log directory: for throwaway runs (`plan`, `bench`)
    /// once they ended well; a failed one keeps its logs to read. A
    /// folder that cannot be deleted is a warning: the run's results stand.
    pub fn remove_logs(&self) {
        if let Err(e) = std::fs::remove_dir_all(&self.options.log_dir) {
            tracing::warn!("could not remove {}: {e}", self.options.log_dir.display());
        }
    }

    /// Stops every process in order and waits for each.
    pub fn shutdown(&mut self) -> anyhow::Result<()> {
        self.status_bar.finish_and_clear();
        for (roles, limit) in [
            (&[Role::Source][..], Duration::from_secs(40)),
            (
                &[Role::Lowering, Role::Closing, Role::Lifting][..],
                Duration::from_secs(15),
            ),
            // The recorder writes what it heard before the stop however
            // long its queue is, and a killed one leaves no summary.
            (&[Role::Recorder][..], Duration::from_secs(60)),
        ] {
            for p in self.procs.iter_mut().filter(|p| roles.contains(&p.role)) {
                p.retiring = true;
                p.restart_at = None;
                if let Some(c) = &p.child {
                    order_stop(c);
                }
            }
            let deadline = Instant::now() + limit;
            for p in self.procs.iter_mut().filter(|p| roles.contains(&p.role)) {
                if let Some(mut c) = p.child.take() {
                    loop {
                        if c.try_wait()?.is_some() {
                            break;
                        }
                        if Instant::now() > deadline {
                            eprintln!(
                                "graspline {}: {} {} did not stop in {} s; killed",
                                self.options.command,
                                p.role.as_str(),
                                p.member,
                                limit.as_secs()
                            );
                            let _ = c.kill();
                            let _ = c.wait();
                            break;
                        }
                        // Read on while waiting: a stopping source
                        // publishes its ledger, and a full queue would hold
                        // it for the bus's stall timeout (30 s).
                        while let Ok(Some(s)) = self.ledger.recv_timeout(Duration::ZERO) {
                            self.last = Some((Instant::now(), s));
                        }
                        std::thread::sleep(Duration::from_millis(20));
                    }
                }
            }
        }
        self.procs.clear();
        Ok(())
    }
}

impl Drop for Supervisor {
    fn drop(&mut self) {
        // An error path must not leave processes behind, nor their ports
        // in shared memory: they are killed, so they cannot remove them.
        let mut killed = false;
        for p in &mut self.procs {
            if let Some(c) = &mut p.child {
                let _ = c.kill();
                let _ = c.wait();
                killed = true;
            }
        }
        if killed {
            self.bus.reap_dead_nodes();
        }
    }
}

/// Where a run's logs go by default: next to its recording, or `runs/`.
pub fn default_log_dir(launch: &LaunchFile) -> PathBuf {
    launch
        .recorder
        .as_ref()
        .and_then(|r| r.out.parent().map(Path::to_owned))
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or_else(|| PathBuf::from("runs"))
        .join("logs")
}

/// How many members each stage has, in the pipeline's order (`lowering 2,
/// closing 1, lifting 1, recorder 1`): a plant that scaled a stage reads
/// its count there, and the recorder, which decides nothing, is named
/// rather than counted as a stage's.
fn members_by_stage(members: &[graspline_proto::MemberLoad]) -> String {
    let mut counts = std::collections::BTreeMap::<Stage, usize>::new();
    for m in members {
        *counts.entry(m.stage).or_default() += 1;
    }
    if counts.is_empty() {
        return "none".into();
    }
    counts
        .iter()
        .map(|(stage, n)| format!("{} {n}", stage.as_str()))
        .collect::<Vec<_>>()
        .join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    #[test]
    fn over_zenoh_children_dial_the_supervisor_and_listen_where_other_hosts_reach_them() {
        let mut config = BusConfig {
            transport: graspline_bus::Transport::Zenoh,
            ..BusConfig::default()
        };
        config.zenoh.listen = vec!["tcp/10.77.0.1:7447".into(), "tcp/0.0.0.0:7448".into()];
        config.zenoh.connect = vec!["tcp/10.77.0.1:7447".into(), "tcp/10.77.0.2:7447".into()];
        let child = child_bus(&config);
        assert_eq!(
            child.zenoh.connect,
            [
                "tcp/10.77.0.1:7447",
                "tcp/127.0.0.1:7448",
                "tcp/10.77.0.2:7447"
            ]
        );
        assert_eq!(child.zenoh.listen, ["tcp/10.77.0.1:0", "tcp/0.0.0.0:0"]);
        assert_eq!(
            any_port("tcp/[::1]:7447#iface=eth0").as_deref(),
            Some("tcp/[::1]:0#iface=eth0")
        );
        assert_eq!(any_port("unixsock-stream/run/graspline.sock"), None);
        let every = ["tcp/0.0.0.0:7447".to_owned()];
        assert!(dials_itself("tcp/127.0.0.1:7447", &every));
        assert!(!dials_itself("tcp/127.0.0.1:7448", &every));
        assert!(!dials_itself("tcp/192.0.2.1:7447", &every));
        assert!(dials_itself(
            "tcp/10.77.0.1:7447",
            &["tcp/10.77.0.1:7447".to_owned()]
        ));
        // iceoryx2 has no endpoints to mend.
        let local = BusConfig::default();
        assert_eq!(child_bus(&local), local);
    }

    #[test]
    fn a_log_past_its_size_is_copied_aside_and_emptied_and_writing_goes_on() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("closing-2.log");
        let mut writer = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .unwrap();
        writer.write_all(&[b'a'; 100]).unwrap();
        std::fs::write(dir.path().join("source.journal"), [0; 500]).unwrap();
        rotate_logs(dir.path(), 50);
        assert_eq!(
            std::fs::read(path.with_extension("log.1")).unwrap(),
            [b'a'; 100]
        );
        assert_eq!(std::fs::metadata(&path).unwrap().len(), 0);
        // Not a log: left alone.
        assert_eq!(
            std::fs::metadata(dir.path().join("source.journal"))
                .unwrap()
                .len(),
            500
        );
        writer.write_all(b"next\n").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"next\n");
        rotate_logs(dir.path(), 50);
        assert_eq!(std::fs::read(&path).unwrap(), b"next\n");
    }

    #[test]
    fn the_status_line_counts_members_per_stage_in_pipeline_order() {
        let member = |stage, member| graspline_proto::MemberLoad {
            stage,
            member,
            state: MemberState::Serving,
            implementation: "learned".into(),
            in_flight: 0,
        };
        let members = [
            member(Stage::Recorder, 9),
            member(Stage::Lifting, 4),
            member(Stage::Lowering, 1),
            member(Stage::Closing, 3),
            member(Stage::Lowering, 2),
        ];
        assert_eq!(
            members_by_stage(&members),
            "lowering 2, closing 1, lifting 1, recorder 1"
        );
        assert_eq!(members_by_stage(&[]), "none");
    }
}
