//! `graspline eval overall`: the paper's Overall Model evaluation (its
//! Section 4.4 and Fig. 15), judged on the part rather than on its mask.
//!
//! Each part is an exact polygon of a new seed, drawn to a 2 mm mask at a
//! random rotation and sub-pixel offset (`--noisy` adds the paper's
//! morphological noise). The chain decides every candidate from the mask,
//! in process, with the deciders the stage processes run. The simulator
//! then judges the same candidates, at the chain's own poses, on the exact
//! polygon:
//! - Lowering: a pose the chain chose is right when its open tips do not
//!   touch the exact part; a candidate the chain dropped at Lowering was
//!   rightly dropped when no pose keeping the clearance exists on it;
//! - Closing and Lifting: the physics at that pose.
//!
//! A candidate is truly good when every step holds on the part. The
//! overall confusion counts the chain's acceptances against that; the
//! correct reason is, of the candidates the chain drops and the truth
//! fails too, the share dropped at the step where the truth first fails.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use anyhow::Context;
use graspline_camera::CeilingCamera;
use graspline_geometry::math::{Isometry, Real};
use graspline_nets::confusion::Confusion;
use graspline_pipeline::Decider;
use graspline_proto::{
    AcceptedGrasp, Candidate, DropEvent, ObjectId, ObjectImage, ReasonCode, Stage, Verdict,
};
use graspline_sim::objects::{Families, Part, set_of};
use graspline_sim::stage::{GroundTruth, PlacedPart};
use indicatif::{ProgressBar, ProgressStyle};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::gripper::GripperFile;
use crate::stages::{Role, decider, make_candidates};

/// A force-closure grasp point this near an accepted one agrees with it
/// (the paper's 5.5 px, 0.5 cm).
pub const AGREEMENT_M: f64 = 0.005;

/// Mixed into `--seed` for the parts: no training or test set is drawn
/// from these seeds.
const PART_SALT: u64 = 0x6f76_6572_616c_6c00;

#[derive(clap::Args)]
pub struct OverallArgs {
    /// Parts to evaluate (the paper: 50, with 420 candidates).
    #[arg(long, default_value_t = 50)]
    pub objects: usize,
    /// Seed of the parts, their poses, the noise and the candidates.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Add the paper's morphological noise to each mask.
    #[arg(long)]
    pub noisy: bool,
    /// Families the parts are drawn from: `all`, `training` (new parts of
    /// the families the networks trained on), `held-out` (families no
    /// network saw) or `reach` (made to fail at Lowering; no network saw
    /// them either).
    #[arg(long, default_value = "all")]
    pub families: Families,
    /// The gripper (a gripper file, `graspline plan --gripper`; default
    /// the design gripper).
    #[arg(long, value_name = "FILE")]
    pub gripper: Option<PathBuf>,
    /// Weights directory (default: $GRASPLINE_MODELS or the shipped models/).
    #[arg(long, env = "GRASPLINE_MODELS")]
    pub models: Option<PathBuf>,
    /// The Lowering implementation the chain runs (learned, learned-nsga2,
    /// learned-nsga3, exact, sim).
    #[arg(long, default_value = "learned")]
    pub lowering: String,
    /// The Closing implementation (learned, sim: the simulator on the
    /// part read back from the mask).
    #[arg(long, default_value = "learned")]
    pub closing: String,
    /// The Lifting implementation (learned, sim).
    #[arg(long, default_value = "learned")]
    pub lifting: String,
    /// Worker threads (default: one per core).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
}

/// The three steps in process: what each stage process would decide.
pub struct Chain {
    steps: [Box<dyn Decider + Send>; 3],
}

/// What the chain did with one candidate.
#[derive(Debug, Clone)]
pub struct Decided {
    /// The candidate as it entered Lowering.
    pub candidate: Candidate,
    /// As it left Lowering, with its pose, if it passed.
    pub lowered: Option<Candidate>,
    /// The terminal: the accepted grasp or the drop-out.
    pub end: Result<AcceptedGrasp, DropEvent>,
}

impl Decided {
    /// The step that dropped it, if one did.
    pub fn dropped_at(&self) -> Option<Stage> {
        self.end.as_ref().err().map(|d| d.stage)
    }

    /// The value of evidence `name` that `stage` gave, if it gave it.
    pub fn evidence(&self, stage: Stage, name: &str) -> Option<f32> {
        match &self.end {
            Ok(a) => &a.evidence,
            Err(e) => &e.evidence,
        }
        .iter()
        .find(|e| e.stage == stage && e.name == name)
        .map(|e| e.value)
    }
}

impl Chain {
    /// The chain of the named implementations, weights from `models`.
    pub fn new(
        implementations: [&str; 3],
        models: Option<&std::path::Path>,
    ) -> anyhow::Result<Self> {
        let stages = [Stage::Lowering, Stage::Closing, Stage::Lifting];
        let mut steps = Vec::new();
        for (stage, implementation) in stages.into_iter().zip(implementations) {
            let role = Role::of_stage(stage).expect("a deciding stage");
            anyhow::ensure!(
                role.implementations().contains(&implementation),
                "--{} {implementation:?}: give one of {}",
                role.as_str(),
                role.implementations().join(", ")
            );
            steps.push(decider(stage, implementation, models, None)?);
        }
        let steps: [Box<dyn Decider + Send>; 3] = steps
            .try_into()
            .unwrap_or_else(|_| unreachable!("three stages"));
        Ok(Self { steps })
    }

    /// Decides `candidates` of `object` step by step, as the pipeline
    /// would: each step sees the candidates the one before passed.
    pub fn decide(&mut self, object: &ObjectImage, candidates: Vec<Candidate>) -> Vec<Decided> {
        for step in &mut self.steps {
            if step.wants_objects() {
                step.object(object.clone());
            }
        }
        let mut out: Vec<Decided> = candidates
            .iter()
            .map(|c| Decided {
                candidate: c.clone(),
                lowered: None,
                end: Err(DropEvent::invalid(c, Stage::Lowering, "not decided")),
            })
            .collect();
        // (index into `out`, the candidate as it enters the step)
        let mut live: Vec<(usize, Candidate)> = candidates.into_iter().enumerate().collect();
        for (k, step) in self.steps.iter_mut().enumerate() {
            if live.is_empty() {
                break;
            }
            let batch: Vec<Candidate> = live.iter().map(|(_, c)| c.clone()).collect();
            let verdicts = step.decide(&batch);
            let mut next = Vec::new();
            for ((i, _), verdict) in live.into_iter().zip(verdicts) {
                match verdict {
                    Verdict::Pass(c) if k < 2 => {
                        if k == 0 {
                            out[i].lowered = Some((*c).clone());
                        }
                        next.push((i, *c));
                    }
                    Verdict::Pass(c) => {
                        out[i].end = Err(DropEvent::invalid(
                            &c,
                            Stage::Lifting,
                            "Lifting passed it on instead of accepting it",
                        ))
                    }
                    Verdict::Accept(a) => out[i].end = Ok(a),
                    Verdict::Drop(d) => out[i].end = Err(d),
                }
            }
            live = next;
        }
        out
    }
}

/// What the simulator says of one candidate on the exact part, along the
/// chain's path.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Truth {
    /// Lowering holds: the chain's pose is clear of the part, or (for a
    /// candidate the chain dropped there) a clear pose exists.
    lowering: bool,
    /// Closing holds at that pose (None: not simulated, Lowering failed
    /// with no pose to close at).
    closing: Option<bool>,
    /// Lifting holds (None: the part was not held after closing).
    lifting: Option<bool>,
    /// The simulator refused the candidate as malformed somewhere.
    invalid: bool,
}

impl Truth {
    fn good(&self) -> bool {
        self.lowering && self.closing == Some(true) && self.lifting == Some(true)
    }

    fn first_failure(&self) -> Option<Stage> {
        if !self.lowering {
            Some(Stage::Lowering)
        } else if self.closing != Some(true) {
            Some(Stage::Closing)
        } else if self.lifting != Some(true) {
            Some(Stage::Lifting)
        } else {
            None
        }
    }
}

fn invalid(v: &Verdict) -> bool {
    matches!(v, Verdict::Drop(d) if d.reason == ReasonCode::InvalidCandidate)
}

/// The simulator's judgement of `d` on the exact part registered in
/// `truth`.
fn judge(truth: &GroundTruth, d: &Decided) -> Truth {
    let mut invalid_seen = false;
    let (lowering, at) = match &d.lowered {
        Some(lowered) => {
            // The chain's pose, against the exact outline: touching it at
            // all is a wrong pose (the kept clearance is for the mask).
            let mut bare = lowered.clone();
            bare.clearance_m = 0.0;
            let v = truth.lowering(&bare);
            invalid_seen |= invalid(&v);
            (matches!(v, Verdict::Pass(_)), Some(lowered.clone()))
        }
        None => match truth.lowering(&d.candidate) {
            Verdict::Pass(c) => (true, Some(*c)),
            v => {
                invalid_seen |= invalid(&v);
                (false, None)
            }
        },
    };
    let Some(at) = at else {
        return Truth {
            lowering,
            closing: None,
            lifting: None,
            invalid: invalid_seen,
        };
    };
    let closing = truth.closing(&at);
    invalid_seen |= invalid(&closing);
    let closes = matches!(closing, Verdict::Pass(_));
    let lifting = closes.then(|| {
        let v = truth.lifting(&at);
        invalid_seen |= invalid(&v);
        matches!(v, Verdict::Accept(_))
    });
    Truth {
        lowering,
        closing: Some(closes),
        lifting,
        invalid: invalid_seen,
    }
}

/// One candidate's record.
#[derive(Debug, Clone)]
struct Record {
    family: &'static str,
    material: String,
    dropped_at: Option<Stage>,
    chain_invalid: bool,
    truth: Truth,
    /// Accepted with the open tips touching the exact part.
    touching: bool,
    /// Accepted, and a force-closure point lies within 5 mm of its final
    /// grasp point (None unless accepted).
    force_closure: Option<bool>,
    /// The Lifting network's probability of staying, where it decided.
    p_stays: Option<f32>,
    /// The Closing network's probability of closing on the part, where it
    /// decided.
    p_closed: Option<f32>,
}

/// A confusion and its MCC.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Scored {
    #[serde(flatten)]
    pub confusion: Confusion,
    pub mcc: f64,
}

impl From<Confusion> for Scored {
    fn from(confusion: Confusion) -> Self {
        Self {
            confusion,
            mcc: confusion.mcc(),
        }
    }
}

/// Force-closure agreement of the accepted grasps.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Agreement {
    pub accepted: u32,
    pub agreeing: u32,
    pub agreement: Option<f64>,
}

/// Every figure, over some candidates.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Figures {
    pub objects: usize,
    pub candidates: usize,
    pub confusion: Confusion,
    pub mcc: f64,
    /// Of the candidates dropped that the truth fails too, the share
    /// dropped at the step where the truth first fails.
    pub correct_reason: Option<f64>,
    /// The paper's definition: one less the share of all drop-outs made at
    /// a step the truth passes (the sum of each step's false negatives
    /// over every rejected candidate).
    pub correct_reason_paper: Option<f64>,
    /// Accepted grasps whose open tips touch the exact part.
    pub touching: u32,
    pub force_closure: Agreement,
    /// Each step inside the chain, on the candidates that reached it:
    /// Lowering on all, Closing on those the chain lowered, Lifting on
    /// those it closed that the truth closes too.
    pub by_stage: BTreeMap<&'static str, Scored>,
    /// Drop-outs per step.
    pub dropped: BTreeMap<&'static str, u32>,
    /// Of the candidates dropped that the truth fails too: by the step
    /// that dropped them, how many the truth fails first at each step
    /// (the diagonal is the correct reason).
    pub reasons: BTreeMap<&'static str, BTreeMap<&'static str, u32>>,
    /// Candidates a step or the simulator refused as malformed.
    pub invalid: u32,
}

fn share(part: u32, whole: u32) -> Option<f64> {
    (whole > 0).then(|| f64::from(part) / f64::from(whole))
}

impl Figures {
    fn of<'a>(objects: usize, records: impl Iterator<Item = &'a Record>) -> Self {
        let mut overall = Confusion::default();
        let mut stages = [Confusion::default(); 3];
        let (mut correct, mut both_fail, mut wrong_step, mut rejected) = (0, 0, 0, 0);
        let mut f = Figures {
            objects,
            ..Default::default()
        };
        for stage in ["lowering", "closing", "lifting"] {
            f.dropped.insert(stage, 0);
        }
        for r in records {
            f.candidates += 1;
            let accepted = r.dropped_at.is_none();
            overall.add(r.truth.good(), accepted);
            f.invalid += u32::from(r.chain_invalid || r.truth.invalid);
            // Lowering on every candidate.
            stages[0].add(r.truth.lowering, r.dropped_at != Some(Stage::Lowering));
            if r.dropped_at != Some(Stage::Lowering)
                && let Some(closes) = r.truth.closing
            {
                stages[1].add(closes, r.dropped_at != Some(Stage::Closing));
                if r.dropped_at != Some(Stage::Closing)
                    && let Some(holds) = r.truth.lifting
                {
                    stages[2].add(holds, accepted);
                }
            }
            f.touching += u32::from(r.touching);
            if let Some(agrees) = r.force_closure {
                f.force_closure.accepted += 1;
                f.force_closure.agreeing += u32::from(agrees);
            }
            if let Some(at) = r.dropped_at {
                rejected += 1;
                *f.dropped.entry(at.as_str()).or_default() += 1;
                let step_holds = match at {
                    Stage::Lowering => r.truth.lowering,
                    Stage::Closing => r.truth.closing == Some(true),
                    _ => r.truth.lifting == Some(true),
                };
                wrong_step += u32::from(step_holds);
                if let Some(first) = r.truth.first_failure() {
                    both_fail += 1;
                    correct += u32::from(first == at);
                    *f.reasons
                        .entry(at.as_str())
                        .or_default()
                        .entry(first.as_str())
                        .or_default() += 1;
                }
            }
        }
        f.confusion = overall;
        f.mcc = overall.mcc();
        f.correct_reason = share(correct, both_fail);
        f.correct_reason_paper = share(rejected - wrong_step, rejected);
        f.force_closure.agreement = share(f.force_closure.agreeing, f.force_closure.accepted);
        for (name, c) in ["lowering", "closing", "lifting"].into_iter().zip(stages) {
            f.by_stage.insert(name, c.into());
        }
        f
    }
}

/// The whole report.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub seed: u64,
    pub noisy: bool,
    pub families: Families,
    pub implementations: BTreeMap<&'static str, String>,
    #[serde(flatten)]
    pub all: Figures,
    pub by_family: BTreeMap<&'static str, Figures>,
    pub by_material: BTreeMap<String, Figures>,
    /// Wall time of the chain's three steps per candidate, one thread.
    pub chain_ms_per_candidate: f64,
    /// The Lifting step inside the chain at other thresholds than it
    /// serves at, on the candidates it decided that the truth closes:
    /// how its threshold is calibrated (on a validation run).
    pub lifting_sweep: Vec<Sweep>,
    /// The same for the Closing step, on the candidates it decided.
    pub closing_sweep: Vec<Sweep>,
}

/// The Lifting step's score at one threshold.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Sweep {
    pub threshold: f32,
    #[serde(flatten)]
    pub scored: Scored,
}

/// A step's confusion at thresholds 0.05..0.95 over the (probability,
/// truth) pairs of the candidates it decided.
fn sweep(pairs: &[(f32, bool)]) -> Vec<Sweep> {
    (1..20)
        .map(|k| {
            let threshold = k as f32 * 0.05;
            let mut c = Confusion::default();
            for &(p, truth) in pairs {
                c.add(truth, p >= threshold);
            }
            Sweep {
                threshold,
                scored: c.into(),
            }
        })
        .collect()
}

fn lifting_sweep(records: &[&Record]) -> Vec<Sweep> {
    let pairs: Vec<(f32, bool)> = records
        .iter()
        .filter_map(|r| match (r.p_stays, r.truth.closing, r.truth.lifting) {
            (Some(p), Some(true), Some(holds)) => Some((p, holds)),
            _ => None,
        })
        .collect();
    sweep(&pairs)
}

fn closing_sweep(records: &[&Record]) -> Vec<Sweep> {
    let pairs: Vec<(f32, bool)> = records
        .iter()
        .filter_map(|r| Some((r.p_closed?, r.truth.closing?)))
        .collect();
    sweep(&pairs)
}

/// What to evaluate.
#[derive(Debug, Clone)]
pub struct Setup {
    pub objects: usize,
    pub seed: u64,
    pub noisy: bool,
    pub families: Families,
    pub gripper: GripperFile,
    pub implementations: [String; 3],
    pub models: Option<PathBuf>,
    pub threads: usize,
}

/// The part of object `i` and its pose in the image: a random turn and a
/// sub-pixel offset from the centre.
fn placed(part: &Part, camera: CeilingCamera, seed: u64, i: usize) -> PlacedPart {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ PART_SALT ^ (i as u64).rotate_left(32));
    let turn: Real = rng.random_range(0.0..std::f32::consts::TAU);
    let offset = [0, 1].map(|_| rng.random_range(-0.5..0.5) * camera.m_per_px);
    let centre = camera.centred();
    let pose = Isometry::new(
        centre.translation.vector + nalgebra::Vector2::new(offset[0], offset[1]),
        turn,
    );
    PlacedPart::new(part, &pose, camera)
}

/// Evaluates object `i` of `parts` through `chain`; its records and the
/// chain's time.
fn evaluate_object(
    setup: &Setup,
    chain: &mut Chain,
    part: &Part,
    i: usize,
) -> anyhow::Result<(Vec<Record>, f64)> {
    let mut part = part.clone();
    setup.gripper.apply(&mut part.physics);
    let camera = CeilingCamera::default();
    let placed = placed(&part, camera, setup.seed, i);
    let id = ObjectId(i as u64);
    let mut object = placed
        .object_image(id, setup.gripper.clearance_m(), setup.gripper.tips())
        .with_context(|| format!("part {i}: drawing its mask"))?;
    if setup.noisy {
        object.mask = graspline_lowering::noise::morph(&object.mask, setup.seed ^ i as u64)
            .with_context(|| format!("part {i}: adding noise"))?;
    }
    let candidates = make_candidates(&object, setup.seed);
    let started = Instant::now();
    let decided = chain.decide(&object, candidates);
    let chain_s = started.elapsed().as_secs_f64();
    let mut truth = GroundTruth::default();
    truth.insert(id, placed.clone());
    let accepted_any = decided.iter().any(|d| d.end.is_ok());
    let closure = if accepted_any {
        let tips = setup.gripper.tips();
        let mu = f64::from(part.physics.mu_tip);
        // The reference is the part itself, drawn finer than the chain's
        // mask, as `graspline forceclosure` draws the outline it reads.
        crate::forceclosure::of_outline(&placed.part.polygon, mu, f64::from(tips.b_max_m)).ok()
    } else {
        None
    };
    let family = part.family.map_or("loaded", |f| f.name());
    let material = format!("{:?}", part.physics.material).to_lowercase();
    let records = decided
        .iter()
        .map(|d| {
            let t = judge(&truth, d);
            let accepted = d.end.as_ref().ok();
            Record {
                family,
                material: material.clone(),
                dropped_at: d.dropped_at(),
                chain_invalid: matches!(&d.end, Err(e) if e.reason == ReasonCode::InvalidCandidate),
                truth: t,
                p_stays: d.evidence(Stage::Lifting, "p_stays"),
                p_closed: d.evidence(Stage::Closing, "p_closed"),
                touching: accepted.is_some() && !t.lowering,
                force_closure: accepted.map(|a| {
                    let p = [f64::from(a.grasp_m[0]), f64::from(a.grasp_m[1])];
                    closure
                        .as_ref()
                        .and_then(|fc| fc.nearest_m(p))
                        .is_some_and(|d| d <= AGREEMENT_M)
                }),
            }
        })
        .collect();
    Ok((records, chain_s))
}

/// One object's index, records and chain time, s.
type ObjectDone = (usize, Vec<Record>, f64);

/// Runs the evaluation; `progress` is called once per object done.
pub fn evaluate(setup: &Setup, progress: &(dyn Fn() + Sync)) -> anyhow::Result<Report> {
    anyhow::ensure!(setup.objects > 0, "--objects must be at least 1");
    let parts = set_of(setup.families, setup.objects, setup.seed ^ PART_SALT);
    let implementations = setup.implementations.each_ref().map(String::as_str);
    // Each worker its own chain; objects are handed out in order and
    // their results put back in order, so the report does not depend on
    // the number of threads.
    let next = AtomicUsize::new(0);
    let threads = setup.threads.clamp(1, parts.len());
    let results: Vec<anyhow::Result<Vec<ObjectDone>>> = std::thread::scope(|s| {
        let workers: Vec<_> = (0..threads)
            .map(|_| {
                s.spawn(|| {
                    let mut chain = Chain::new(implementations, setup.models.as_deref())?;
                    let mut done = Vec::new();
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        let Some(part) = parts.get(i) else {
                            return Ok(done);
                        };
                        let (records, s) = evaluate_object(setup, &mut chain, part, i)?;
                        done.push((i, records, s));
                        progress();
                    }
                })
            })
            .collect();
        workers
            .into_iter()
            .map(|w| {
                w.join()
                    .unwrap_or_else(|_| Err(anyhow::anyhow!("a worker panicked")))
            })
            .collect()
    });
    let mut per_object: Vec<ObjectDone> = Vec::new();
    for r in results {
        per_object.extend(r?);
    }
    per_object.sort_by_key(|(i, ..)| *i);
    let records: Vec<&Record> = per_object.iter().flat_map(|(_, r, _)| r).collect();
    let chain_s: f64 = per_object.iter().map(|(.., s)| s).sum();
    let objects_of = |keep: &dyn Fn(&Record) -> bool| {
        per_object
            .iter()
            .filter(|(_, r, _)| r.first().is_some_and(keep))
            .count()
    };
    let mut by_family = BTreeMap::new();
    for family in setup.families.list() {
        let name = family.name();
        let keep = |r: &Record| r.family == name;
        by_family.insert(
            name,
            Figures::of(
                objects_of(&keep),
                records.iter().copied().filter(|r| keep(r)),
            ),
        );
    }
    let mut by_material = BTreeMap::new();
    for material in records
        .iter()
        .map(|r| r.material.clone())
        .collect::<std::collections::BTreeSet<_>>()
    {
        let keep = |r: &Record| r.material == material;
        by_material.insert(
            material.clone(),
            Figures::of(
                objects_of(&keep),
                records.iter().copied().filter(|r| keep(r)),
            ),
        );
    }
    let all = Figures::of(per_object.len(), records.iter().copied());
    Ok(Report {
        seed: setup.seed,
        noisy: setup.noisy,
        families: setup.families,
        implementations: ["lowering", "closing", "lifting"]
            .into_iter()
            .zip(setup.implementations.iter().cloned())
            .collect(),
        chain_ms_per_candidate: if all.candidates > 0 {
            chain_s * 1e3 / all.candidates as f64
        } else {
            0.0
        },
        lifting_sweep: lifting_sweep(&records),
        closing_sweep: closing_sweep(&records),
        all,
        by_family,
        by_material,
    })
}

fn pct(x: Option<f64>) -> String {
    x.map_or("-".into(), |x| format!("{:.1} %", x * 100.0))
}

fn row(name: &str, f: &Figures) {
    let c = f.confusion;
    println!(
        "{:<14} {:>4} {:>5} {:>4} {:>4} {:>4} {:>5} {:>6.3} {:>8} {:>8} {:>5} {:>9}",
        name,
        f.objects,
        f.candidates,
        c.tp,
        c.fp,
        c.fn_,
        c.tn,
        f.mcc,
        pct(f.correct_reason),
        pct(f.correct_reason_paper),
        f.touching,
        pct(f.force_closure.agreement),
    );
}

pub fn run(args: &OverallArgs) -> anyhow::Result<()> {
    let gripper = match &args.gripper {
        Some(path) => GripperFile::load(path)?,
        None => GripperFile::default(),
    };
    let setup = Setup {
        objects: args.objects,
        seed: args.seed,
        noisy: args.noisy,
        families: args.families,
        gripper,
        implementations: [
            args.lowering.clone(),
            args.closing.clone(),
            args.lifting.clone(),
        ],
        models: args.models.clone(),
        threads: args
            .threads
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())),
    };
    // Refused before any work: a wrong name or missing weights.
    Chain::new(
        setup.implementations.each_ref().map(String::as_str),
        setup.models.as_deref(),
    )?;
    let bar = ProgressBar::new(args.objects as u64).with_style(
        ProgressStyle::with_template(
            "{bar:30} {pos}/{len} parts through the chain and the simulator, eta {eta}",
        )
        .expect("valid template"),
    );
    let report = evaluate(&setup, &|| bar.inc(1))?;
    bar.finish_and_clear();
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
        return Ok(());
    }
    let a = &report.all;
    println!(
        "{} parts ({} families{}), {} candidates; chain {} / {} / {}, {:.1} ms per candidate",
        a.objects,
        match args.families {
            Families::All => "all",
            Families::Training => "training",
            Families::HeldOut => "held-out",
            Families::Reach => "reach",
        },
        if args.noisy { ", noisy masks" } else { "" },
        a.candidates,
        args.lowering,
        args.closing,
        args.lifting,
        report.chain_ms_per_candidate
    );
    println!(
        "{:<14} {:>4} {:>5} {:>4} {:>4} {:>4} {:>5} {:>6} {:>8} {:>8} {:>5} {:>9}",
        "",
        "objs",
        "cands",
        "tp",
        "fp",
        "fn",
        "tn",
        "mcc",
        "reason",
        "paper's",
        "touch",
        "fc agree"
    );
    row("overall", a);
    for (name, f) in report.by_family.iter().filter(|(_, f)| f.objects > 0) {
        row(name, f);
    }
    for (name, f) in &report.by_material {
        row(name, f);
    }
    println!("inside the chain:");
    for (stage, s) in &a.by_stage {
        let c = s.confusion;
        println!(
            "  {stage:<9} tp {:>4} fp {:>4} fn {:>4} tn {:>4}  mcc {:.3}  dropped {}",
            c.tp, c.fp, c.fn_, c.tn, s.mcc, a.dropped[stage]
        );
    }
    println!("dropped at (rows) where the truth first fails (columns):");
    let steps = ["lowering", "closing", "lifting"];
    println!(
        "  {:<9} {:>9} {:>9} {:>9}",
        "", steps[0], steps[1], steps[2]
    );
    for at in steps {
        let row = a.reasons.get(at);
        let n = |first: &str| row.and_then(|r| r.get(first)).copied().unwrap_or(0);
        println!(
            "  {at:<9} {:>9} {:>9} {:>9}",
            n(steps[0]),
            n(steps[1]),
            n(steps[2])
        );
    }
    if a.invalid > 0 {
        println!(
            "{} candidates were refused as malformed by a step or the simulator",
            a.invalid
        );
    }
    println!(
        "force closure: {} of {} accepted grasps have a force-closure point within {:.0} mm",
        a.force_closure.agreeing,
        a.force_closure.accepted,
        AGREEMENT_M * 1e3
    );
    Ok(())
}
