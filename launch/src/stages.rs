//! `graspline stage <role>`: one pipeline process (what `graspline up`
//! starts, and what a plant runs by hand on another host). Each role is
//! the runtime loop of `graspline-pipeline` around a service library's
//! logic; nothing here decides a candidate.

use std::collections::{HashMap, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, bail};
use graspline_bus::{Bus, BusArgs};
use graspline_camera::CeilingCamera;
use graspline_closing::net::ClosingModel;
use graspline_closing::stage::ClosingStage;
use graspline_lifting::net::LiftingModel;
use graspline_lifting::stage::LiftingStage;
use graspline_lowering::bits::TipTable;
use graspline_lowering::candidates::{CandidateConfig, patch_at, pick_candidates};
use graspline_lowering::elm::Elm;
use graspline_lowering::exact::SearchGrid;
use graspline_lowering::search::Optimiser;
use graspline_lowering::stage::LoweringStage;
use graspline_nets::mirror::{Mirror, SERVED_VIEWS};
use graspline_pipeline::{
    Decider, MemberSpec, ObjectFeed, SourceOptions, StageOptions, StopFlag, run_source, run_stage,
};
use graspline_proto::{Candidate, CandidateId, ObjectId, ObjectImage, PartExtent, Stage, Verdict};
use graspline_sim::objects::Families;
use graspline_sim::stage::{GroundTruth, PlacedPart};

/// A process of the pipeline.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, clap::ValueEnum, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// Objects in, candidates out; the ledger.
    Source,
    /// Step 1.
    Lowering,
    /// Step 2.
    Closing,
    /// Step 3.
    Lifting,
    /// Every stream into MCAP.
    Recorder,
}

impl Role {
    /// Lower-case name.
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Source => "source",
            Role::Lowering => "lowering",
            Role::Closing => "closing",
            Role::Lifting => "lifting",
            Role::Recorder => "recorder",
        }
    }

    /// The pipeline stage it is, if a deciding one.
    pub fn stage(self) -> Option<Stage> {
        match self {
            Role::Lowering => Some(Stage::Lowering),
            Role::Closing => Some(Stage::Closing),
            Role::Lifting => Some(Stage::Lifting),
            Role::Source | Role::Recorder => None,
        }
    }

    /// The role of a deciding stage.
    pub fn of_stage(stage: Stage) -> Option<Self> {
        match stage {
            Stage::Lowering => Some(Role::Lowering),
            Stage::Closing => Some(Role::Closing),
            Stage::Lifting => Some(Role::Lifting),
            Stage::Source | Stage::Recorder => None,
        }
    }

    /// Implementations it accepts, the default first.
    pub fn implementations(self) -> &'static [&'static str] {
        match self {
            Role::Lowering => &["learned", "learned-nsga2", "learned-nsga3", "exact", "sim"],
            Role::Closing | Role::Lifting => &["learned", "sim"],
            Role::Source => &["sim"],
            Role::Recorder => &["mcap"],
        }
    }
}

/// Minutes, in (0, a week].
pub fn positive_minutes(s: &str) -> Result<f64, String> {
    let m: f64 = s
        .parse()
        .map_err(|_| format!("{s:?}: give a number of minutes"))?;
    check_minutes(m).map_err(|why| format!("{s:?}: {why}"))
}

/// `m` if it is a segment length in (0, a week] minutes, else why not.
pub fn check_minutes(m: f64) -> Result<f64, String> {
    check_positive(m, crate::launchfile::MAX_ROTATE_MINUTES, "minutes")
}

/// `x` as written, 1e300 not as 301 digits.
fn shown(x: f64) -> String {
    if x.abs() >= 1e9 {
        format!("{x:e}")
    } else {
        x.to_string()
    }
}

/// `x` if it is in (0, `most`], else why not, in `unit`s.
fn check_positive(x: f64, most: f64, unit: &str) -> Result<f64, String> {
    if x.is_finite() && x > 0.0 && x <= most {
        Ok(x)
    } else {
        Err(format!(
            "must be a number of {unit} in (0, {most}], got {}",
            shown(x)
        ))
    }
}

/// `d` if it is a retention in (0, ten years] days, else why not.
pub fn check_keep_days(d: f64) -> Result<f64, String> {
    check_positive(d, crate::launchfile::MAX_KEEP_DAYS, "days")
}

/// `g` if it is a retention in (0, a PiB] GiB, else why not.
pub fn check_keep_gib(g: f64) -> Result<f64, String> {
    check_positive(g, crate::launchfile::MAX_KEEP_GIB, "GiB")
}

/// `mib` if it is a free space to keep in [0, a TiB] MiB, else why not.
pub fn check_min_free_mib(mib: u64) -> Result<u64, String> {
    let most = crate::launchfile::MAX_MIN_FREE_MIB;
    if mib <= most {
        Ok(mib)
    } else {
        Err(format!("must be 0 to {most} MiB, got {mib}"))
    }
}

/// A flag's number parsed and checked by `check`.
fn parsed<T: std::str::FromStr>(
    s: &str,
    what: &str,
    check: fn(T) -> Result<T, String>,
) -> Result<T, String> {
    let x: T = s.parse().map_err(|_| format!("{s:?}: give {what}"))?;
    check(x).map_err(|why| format!("{s:?}: {why}"))
}

/// The recorder's retention of `days` and `gib`, checked numbers.
pub fn retention(days: Option<f64>, gib: Option<f64>) -> graspline_recorder::Retention {
    graspline_recorder::Retention {
        keep_for: days.map(|d| Duration::from_secs_f64(d * 86_400.0)),
        keep_bytes: gib.map(|g| (g * (1u64 << 30) as f64) as u64),
    }
}

/// `--keep-days`.
pub fn keep_days(s: &str) -> Result<f64, String> {
    parsed(s, "a number of days", check_keep_days)
}

/// `--keep-gib`.
pub fn keep_gib(s: &str) -> Result<f64, String> {
    parsed(s, "a number of GiB", check_keep_gib)
}

/// `--min-free-mib`.
pub fn min_free_mib(s: &str) -> Result<u64, String> {
    parsed(s, "a whole number of MiB", check_min_free_mib)
}

/// `kib` if it is a journal growth in [1, 1 GiB] KiB, else why not.
pub fn check_rewrite_kib(kib: u64) -> Result<u64, String> {
    let most = crate::launchfile::MAX_REWRITE_KIB;
    if (1..=most).contains(&kib) {
        Ok(kib)
    } else {
        Err(format!("must be 1 to {most} KiB, got {kib}"))
    }
}

/// [`check_rewrite_kib`] of a flag's text.
pub fn rewrite_kib(s: &str) -> Result<u64, String> {
    let kib: u64 = s
        .parse()
        .map_err(|_| format!("{s:?}: give a whole number of KiB"))?;
    check_rewrite_kib(kib).map_err(|why| format!("{s:?}: {why}"))
}

/// A wait in seconds, as a flag gives it: 1 s to a day.
pub fn timeout_s(s: &str) -> Result<u64, String> {
    match s.parse::<u64>() {
        Ok(t) if (1..=crate::launchfile::MAX_TIMEOUT_S).contains(&t) => Ok(t),
        _ => Err(format!(
            "{s:?}: give a whole number of seconds from 1 to {}",
            crate::launchfile::MAX_TIMEOUT_S
        )),
    }
}

/// A stage's instance count, as a flag gives it.
pub fn instances(s: &str) -> Result<u16, String> {
    match s.parse::<u16>() {
        Ok(n) if (1..=crate::launchfile::MAX_INSTANCES).contains(&n) => Ok(n),
        _ => Err(format!(
            "{s:?}: give 1 to {} instances (each topic takes 16 subscribers, and a swap runs old and new together)",
            crate::launchfile::MAX_INSTANCES
        )),
    }
}

/// A clearance in millimetres, as a flag gives it: a number in [0, 40].
pub fn clearance_mm(s: &str) -> Result<f32, String> {
    let mm: f32 = s.parse().map_err(|_| clearance_refused(s))?;
    check_clearance_mm(mm)
}

/// `mm` if it is a clearance in [0, 40] mm, else why not.
pub fn check_clearance_mm(mm: f32) -> Result<f32, String> {
    match graspline_proto::clearance_problem(mm / 1e3) {
        None => Ok(mm),
        Some(_) => Err(clearance_refused(&mm.to_string())),
    }
}

fn clearance_refused(given: &str) -> String {
    format!(
        "{given:?}: give a clearance of 0 to {} mm",
        graspline_proto::MAX_CLEARANCE_M * 1e3
    )
}

#[derive(clap::Args, Debug, Clone)]
pub struct StageArgs {
    /// Which process.
    #[arg(value_enum)]
    pub role: Role,
    /// Implementation (lowering: learned = ELM + GDE3, learned-nsga2,
    /// learned-nsga3, exact, sim; closing/lifting: learned, sim).
    #[arg(long = "impl", default_value = "learned")]
    pub implementation: String,
    /// Member id, unique in the run (the supervisor numbers them).
    #[arg(long, default_value_t = 1)]
    pub member: u32,
    /// Source: simulated objects to send (0: only clients' requests).
    #[arg(long, default_value_t = 0)]
    pub objects: u64,
    /// Source: seed of the simulated objects and their candidates.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Source: clearance the open tips keep from the simulated parts'
    /// edges, mm (Lowering keeps it plus 1.5 px from every part pixel's
    /// centre of their masks; default the gripper file's, else 2).
    #[arg(long, value_parser = clearance_mm)]
    pub clearance_mm: Option<f32>,
    /// Source: the cell's gripper file (tips, b_max, force, tip friction,
    /// clearance; `graspline::gripper`); default the design gripper.
    #[arg(long, value_name = "FILE")]
    pub gripper: Option<std::path::PathBuf>,
    /// Source: exit once every object is done.
    #[arg(long)]
    pub exit_when_done: bool,
    /// Source: the journal to take over at start and append to (a
    /// restarted source then loses nothing in flight).
    #[arg(long)]
    pub journal: Option<PathBuf>,
    /// Source: sum the journal up (the ledger's totals and the objects in
    /// flight) once this many KiB were appended since it last was, so it
    /// stays small however long the run.
    #[arg(long, default_value_t = graspline_pipeline::source::JOURNAL_REWRITE_AFTER >> 10, value_parser = rewrite_kib)]
    pub journal_rewrite_kib: u64,
    /// Source: send nothing while no recorder beats (a recorded run: the
    /// bus keeps no history, so what is sent before the recorder
    /// subscribed is not recorded).
    #[arg(long)]
    pub await_recorder: bool,
    /// Recorder: a restart within a run (write the next segment and ask
    /// the source for the records missed meanwhile).
    #[arg(long)]
    pub resume: bool,
    /// Recorder: go on into the next segment (`<stem>-N.mcap`) after
    /// this many minutes, so that a long run is in bounded files (a
    /// restart rereads only the newest: the last three minutes' and one
    /// before them).
    #[arg(long, value_parser = positive_minutes)]
    pub rotate_minutes: Option<f64>,
    /// Recorder: delete recordings last written more than this many days
    /// ago (this run's segments and earlier runs kept beside them).
    #[arg(long, value_parser = keep_days)]
    pub keep_days: Option<f64>,
    /// Recorder: delete the oldest recordings while all of them together
    /// take more than this many GiB.
    #[arg(long, value_parser = keep_gib)]
    pub keep_gib: Option<f64>,
    /// Recorder: MiB to keep free on the recording's file system; below
    /// it the recording stops, its file finished (exit 3), and `up`
    /// holds the line until there is room.
    #[arg(long, default_value_t = crate::launchfile::DEFAULT_MIN_FREE_MIB, value_parser = min_free_mib)]
    pub min_free_mib: u64,
    /// Recorder: the MCAP file to write.
    #[arg(long, default_value = "runs/latest.mcap")]
    pub out: PathBuf,
    /// Weights directory (default: $GRASPLINE_MODELS or the shipped models/).
    #[arg(long, env = "GRASPLINE_MODELS")]
    pub models: Option<PathBuf>,
    /// Closing / Lifting: mirror images each network's prediction
    /// averages over (1 to 4; each costs one forward pass of each network,
    /// about 0.2-0.4 ms per candidate; default: 2, and 1 for the Closing
    /// refiner; scores per N in RESULTS.md).
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=4))]
    pub mirrors: Option<u8>,
    #[command(flatten)]
    pub bus: BusArgs,
}

/// The simulator's object stream: `n` parts cycling through every family.
pub struct SimFeed {
    // Drawn as sent: a soak of hours would otherwise hold every part.
    parts: Box<dyn Iterator<Item = graspline_sim::objects::Part>>,
    next: u64,
    n: u64,
    camera: CeilingCamera,
    gripper: crate::gripper::GripperFile,
}

impl SimFeed {
    /// `n` simulated parts from `seed`, for `gripper` (its tips,
    /// clearance, force and tip friction).
    pub fn new(n: u64, seed: u64, gripper: crate::gripper::GripperFile) -> Self {
        Self {
            // Every family: the held-out and reach ones show each step's
            // drop-out, not only Closing's and Lifting's.
            parts: Box::new(graspline_sim::objects::parts(Families::All, seed)),
            next: 0,
            n,
            camera: CeilingCamera::default(),
            gripper,
        }
    }
}

impl ObjectFeed for SimFeed {
    fn next_object(&mut self) -> Option<ObjectImage> {
        while self.next < self.n {
            let i = self.next;
            self.next += 1;
            let mut part = self.parts.next()?;
            self.gripper.apply(&mut part.physics);
            let placed = PlacedPart::new(&part, &self.camera.centred(), self.camera);
            let (clearance, tips) = (self.gripper.clearance_m(), self.gripper.tips());
            match placed.object_image(ObjectId(i), clearance, tips) {
                Ok(o) => return Some(o),
                Err(e) => tracing::warn!("simulated part {i} skipped: {e}"),
            }
        }
        None
    }

    fn left(&self) -> u64 {
        self.n - self.next
    }

    fn skip(&mut self, n: u64) {
        // The parts only: an object made from one would be thrown away.
        let n = n.min(self.left());
        self.parts.by_ref().take(n as usize).for_each(drop);
        self.next += n;
    }
}

/// The candidates of an object: up to 30 points 1 cm apart and a patch
/// around each, as wide as its tips reach.
pub fn make_candidates(object: &ObjectImage, seed: u64) -> Vec<Candidate> {
    let config = CandidateConfig::for_tips(
        &object.tips.into(),
        SearchGrid::default().t_max_m,
        object.m_per_px,
    );
    let points = pick_candidates(&object.mask, seed, &config);
    let of = points.len() as u16;
    // Once per object: every candidate carries the whole part's weight.
    let part = PartExtent::of_mask(&object.mask, object.m_per_px);
    points
        .into_iter()
        .enumerate()
        .filter_map(|(i, p)| {
            let patch = patch_at(&object.mask, p, &config).ok()?;
            Some(Candidate {
                id: CandidateId {
                    object: object.object_id,
                    index: i as u16,
                },
                of,
                point_px: [p[0] as f32, p[1] as f32],
                m_per_px: object.m_per_px,
                physics: object.physics,
                patch: Some(patch),
                pose: None,
                image: None,
                evidence: Vec::new(),
                route: Default::default(),
                attempt: 0,
                group: 1,
                part,
                clearance_m: object.clearance_m,
                tips: object.tips,
            })
        })
        .collect()
}

struct Lowering(LoweringStage);

impl Decider for Lowering {
    fn decide(&mut self, batch: &[Candidate]) -> Vec<Verdict> {
        batch.iter().map(|c| self.0.process(c)).collect()
    }
}

struct Closing(ClosingStage);

impl Decider for Closing {
    fn decide(&mut self, batch: &[Candidate]) -> Vec<Verdict> {
        self.0.decide(batch)
    }
}

struct Lifting(LiftingStage);

impl Decider for Lifting {
    fn decide(&mut self, batch: &[Candidate]) -> Vec<Verdict> {
        self.0.decide(batch)
    }
}

/// The simulator standing in for a step: it rebuilds each part from its
/// object image and simulates.
struct Twin {
    stage: Stage,
    truth: GroundTruth,
    known: VecDeque<ObjectId>,
    failed: HashMap<ObjectId, String>,
}

/// Objects a twin remembers (a window's worth, with room for replays).
const TWIN_MEMORY: usize = 256;

impl Decider for Twin {
    fn decide(&mut self, batch: &[Candidate]) -> Vec<Verdict> {
        batch
            .iter()
            .map(|c| {
                if let Some(why) = self.failed.get(&c.id.object) {
                    return Verdict::invalid(
                        c,
                        self.stage,
                        format!("the simulator cannot rebuild the part: {why}"),
                    );
                }
                match self.stage {
                    Stage::Lowering => self.truth.lowering(c),
                    Stage::Closing => self.truth.closing(c),
                    _ => self.truth.lifting(c),
                }
            })
            .collect()
    }

    fn wants_objects(&self) -> bool {
        true
    }

    fn object(&mut self, object: ObjectImage) {
        let id = object.object_id;
        if self.known.contains(&id) {
            return;
        }
        let side = object.mask.width().max(object.mask.height());
        let camera = CeilingCamera {
            size_px: side,
            m_per_px: object.m_per_px,
        };
        match graspline_sim::load::part_from_mask(&object.mask, object.m_per_px, object.physics) {
            Ok(part) => {
                self.truth.insert(id, PlacedPart { part, camera });
            }
            Err(e) => {
                self.failed.insert(id, e.to_string());
            }
        }
        self.known.push_back(id);
        if self.known.len() > TWIN_MEMORY
            && let Some(old) = self.known.pop_front()
        {
            self.truth.remove(old);
            self.failed.remove(&old);
        }
    }

    fn knows(&self, object: ObjectId) -> bool {
        self.known.contains(&object)
    }
}

fn model_path(dir: Option<&Path>, file: &str, default: PathBuf) -> PathBuf {
    dir.map_or(default, |d| d.join(file))
}

/// Builds the decider of `stage` running `implementation` (one of its
/// role's [`Role::implementations`]), its weights from `models` (default
/// the shipped ones), Closing and Lifting averaging over `mirrors` views.
/// The stage processes and `graspline eval overall` decide with these.
pub fn decider(
    stage: Stage,
    implementation: &str,
    models: Option<&Path>,
    mirrors: Option<u8>,
) -> anyhow::Result<Box<dyn Decider + Send>> {
    if implementation == "sim" {
        return Ok(Box::new(Twin {
            stage,
            truth: GroundTruth::default(),
            known: VecDeque::new(),
            failed: HashMap::new(),
        }));
    }
    Ok(match (stage, implementation) {
        (Stage::Lowering, "exact") => Box::new(Lowering(LoweringStage::exact())),
        (Stage::Lowering, learned) => {
            let optimiser = match learned {
                "learned" | "learned-gde3" => Optimiser::Gde3,
                "learned-nsga2" => Optimiser::Nsga2,
                "learned-nsga3" => Optimiser::Nsga3,
                other => bail!(
                    "unknown lowering implementation {other:?}: use one of {:?}",
                    Role::Lowering.implementations()
                ),
            };
            let path = model_path(
                models,
                "lowering_elm.safetensors",
                graspline_lowering::elm::default_model_path(),
            );
            let elm = Elm::load(&path)?;
            let table = TipTable::for_elm_cached(
                &elm,
                graspline_lowering::bits::default_cache_dir().as_deref(),
            );
            Box::new(Lowering(LoweringStage::learned_shared(
                Arc::new(elm),
                Arc::new(table),
                optimiser,
            )))
        }
        (Stage::Closing, "learned") => {
            let path = model_path(
                models,
                "closing.safetensors",
                graspline_closing::net::default_model_path(),
            );
            Box::new(Closing(ClosingStage::new(
                ClosingModel::load(&path)?.with_views(mirrors.map_or(&[][..], Mirror::first)),
            )))
        }
        (Stage::Lifting, "learned") => {
            let path = model_path(
                models,
                "lifting.safetensors",
                graspline_lifting::net::default_model_path(),
            );
            Box::new(Lifting(LiftingStage::new(
                LiftingModel::load(&path)?
                    .with_views(Mirror::first(mirrors.unwrap_or(SERVED_VIEWS))),
            )))
        }
        (stage, other) => bail!(
            "unknown {} implementation {other:?}: use one of {:?}",
            stage.as_str(),
            Role::of_stage(stage).map_or(&[][..], |r| r.implementations())
        ),
    })
}

pub fn run(args: &StageArgs) -> anyhow::Result<()> {
    let config = args.bus.to_config()?;
    let stop = StopFlag::from_signals().context("installing the signal handlers")?;
    let node = format!("{}-{}", args.role.as_str(), args.member);
    match args.role {
        Role::Source => {
            let bus = Bus::open(&config, &node).context("joining the bus")?;
            let mut gripper = match &args.gripper {
                Some(path) => crate::gripper::GripperFile::load(path)?,
                None => crate::gripper::GripperFile::default(),
            };
            gripper.clearance_mm = args.clearance_mm.unwrap_or(gripper.clearance_mm);
            let mut feed = SimFeed::new(args.objects, args.seed, gripper);
            let seed = args.seed;
            let options = SourceOptions {
                exit_when_done: args.exit_when_done,
                journal: args.journal.clone(),
                journal_rewrite_after: args.journal_rewrite_kib << 10,
                ledger: graspline_pipeline::ledger::LedgerConfig {
                    await_recorder: args.await_recorder,
                    ..Default::default()
                },
                ..SourceOptions::default()
            };
            let report = run_source(
                &bus,
                &mut feed,
                &|o| make_candidates(o, seed),
                &stop,
                &options,
            )?;
            tracing::info!(?report, "source done");
            Ok(())
        }
        Role::Recorder => {
            let bus = Bus::open(&config, &node).context("joining the bus")?;
            let options = graspline_recorder::RecordOptions {
                resume: args.resume,
                member: args.member,
                rotate_every: args
                    .rotate_minutes
                    .map(|m| Duration::from_secs_f64(m * 60.0)),
                retention: retention(args.keep_days, args.keep_gib),
                min_free_bytes: args.min_free_mib << 20,
            };
            let report = graspline_recorder::record(&bus, &args.out, &stop, options)
                .with_context(|| format!("recording to {}", args.out.display()))?;
            tracing::info!(?report, "recorder done");
            Ok(())
        }
        role => {
            let stage = role.stage().expect("deciding roles have a stage");
            // Load before joining: a missing weights file fails at once,
            // and the source never addresses a member that is not ready.
            let mut decider = decider(
                stage,
                &args.implementation,
                args.models.as_deref(),
                args.mirrors,
            )?;
            let bus = Bus::open(&config, &node).context("joining the bus")?;
            let spec = MemberSpec {
                stage,
                member: args.member,
                implementation: args.implementation.clone(),
            };
            let report = run_stage(
                &bus,
                &spec,
                decider.as_mut(),
                &stop,
                &StageOptions::default(),
            )?;
            tracing::info!(?report, "stage done");
            Ok(())
        }
    }
}
