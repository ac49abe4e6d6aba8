//! Training and test sets for the three models, straight from the
//! simulator: safetensors shards plus a JSON manifest recording how they
//! were made. Train and test parts are drawn from different seeds and carry
//! different object ids, so no test part is ever seen in training.
//!
//! Determinism: sample `i` of a split is drawn from a generator seeded by
//! (seed, split, i) and samples are kept in index order, so the files are
//! byte-identical for a seed whatever the number of threads.
//!
//! Balance: a split is half positive, by one quota over the split
//! ([`Balance::Overall`]). With one physics (the paper's sets, every test
//! set at the presets) that balances each physics too; a set whose
//! friction or force is drawn per sample keeps each physics' own share of
//! positives (at the presets, 42 % of the session-26 lifting set's grasps
//! held), which a network learns as a prior. [`Balance::PerPhysics`]
//! balances every draw instead.

use std::path::Path;

use graspline_camera::{CeilingCamera, GripperView};
use graspline_geometry::math::{Isometry, Point, Real, Vector, unit};
use graspline_proto::{BinaryMask, CandidateId, Material, ObjectId, PartExtent, PhysicalParams};
use nalgebra::Rotation2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use safetensors::{Dtype, tensor::TensorView};
use serde::Serialize;

use crate::calibrate::random_point;
use crate::closing;
use crate::grasp::{Grasp, GripperSpec, SimConfig};
use crate::lifting;
use crate::objects::{Families, Part, set_of};
use crate::stage::{GroundTruth, LoweringGrid, PlacedPart, Verdict};

/// Which camera draws the Closing and Lifting datasets' images.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ViewCamera {
    /// The paper's: a gripper camera draws the images before and after
    /// closing straight from the part's outline
    /// ([`GripperView::render_outline`]), so the image after closing is
    /// the image before it, moved. Closing sets also carry the serving
    /// chain's image before closing (`input_ceiling`), from the 2 mm
    /// ceiling mask, which is all a cell has when it runs.
    #[default]
    Gripper,
    /// Both images through the serving chain from ceiling masks (the
    /// after image is the moved part re-drawn on the 2 mm grid).
    Ceiling,
}

/// Which model a dataset is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum DatasetKind {
    /// 51 x 51 ceiling patches with the grid-search lowering truth.
    Lowering,
    /// Gripper images before and after closing, final width, closed or not.
    Closing,
    /// Gripper images after closing, held or slipped.
    Lifting,
}

impl DatasetKind {
    /// The paper's sizes: (train, test) samples, half positive each.
    pub fn paper_sizes(self) -> (usize, usize) {
        match self {
            DatasetKind::Lowering => (0, 343),
            DatasetKind::Closing => (30_000, 5_000),
            DatasetKind::Lifting => (10_000, 2_000),
        }
    }
}

/// How to make a dataset.
#[derive(Debug, Clone, Serialize)]
pub struct DatasetSpec {
    /// Which model.
    pub kind: DatasetKind,
    /// Training samples (half positive, half negative).
    pub n_train: usize,
    /// Test samples.
    pub n_test: usize,
    /// Master seed.
    pub seed: u64,
    /// Parts in the training set (default 110).
    pub parts_train: usize,
    /// Parts in the test set, disjoint from training (default 44).
    pub parts_test: usize,
    /// Samples per shard file (default 5000).
    pub shard_size: usize,
    /// Worker threads (not recorded: it changes nothing in the output).
    #[serde(skip)]
    pub threads: usize,
    /// The gripper.
    pub gripper: GripperSpec,
    /// Physics integration.
    pub sim: SimConfig,
    /// The gripper-camera view (model input size).
    #[serde(skip)]
    pub view: GripperView,
    /// Side of the model input image (from `view`), for the manifest.
    pub image_px: u32,
    /// Which camera draws the Closing and Lifting images.
    pub camera: ViewCamera,
    /// Lowering search grid.
    #[serde(skip)]
    pub grid: LoweringGrid,
    /// Closing sets: simulations of each kept grasp again with the gripper
    /// moved by less than its camera resolves ([`CLOSED_SHARE_SHIFT_M`],
    /// [`CLOSED_SHARE_TURN_RAD`]); the share of them that end closed is
    /// written as `closed_share`. 0 writes none.
    pub closed_share_runs: usize,
    /// Tip-part friction of every part instead of its material preset's
    /// (a world other than the networks learned, to test them on).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mu_tip: Option<Real>,
    /// Part-table friction of every part instead of its preset's.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mu_table: Option<Real>,
    /// Draw each sample's tip and table friction anew ([`sample_physics`]),
    /// where `mu_tip` / `mu_table` do not fix them: a set to learn the
    /// friction from, so the networks serve a cell whose jaws or table
    /// are not the presets'.
    pub vary_friction: bool,
    /// Draw each sample's grip force anew from [`GRIP_FORCE_RANGE`]
    /// ([`sample_physics`]) instead of `gripper.force_n` for all: a set to
    /// learn the force from, so the networks serve another gripper's.
    pub vary_force: bool,
    /// The physics the samples are drawn from ([`PhysicsWorld::Wide`]:
    /// the grippers, thicknesses and friction of real cells; not written
    /// for the presets, so the manifests of sets made before it are
    /// unchanged).
    #[serde(skip_serializing_if = "PhysicsWorld::is_presets")]
    pub world: PhysicsWorld,
    /// The families of the test split's parts (the training split's are
    /// always [`Families::Training`]): [`Families::HeldOut`] scores a
    /// network on kinds of part it never saw.
    pub test_families: Families,
    /// How positives and negatives are balanced (not written for
    /// [`Balance::Overall`], so the manifests of sets made before it are
    /// unchanged).
    #[serde(skip_serializing_if = "Balance::is_overall")]
    pub balance: Balance,
}

/// The physics a set's samples are drawn from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PhysicsWorld {
    /// The parts' material presets at 5 mm, the gripper's force, and the
    /// friction the spec gives (drawn with `vary_friction`, the force with
    /// `vary_force`).
    #[default]
    Presets,
    /// The cells' range: grip force per tip drawn from
    /// [`WIDE_GRIP_FORCE_RANGE`] and plate thickness from
    /// [`WIDE_THICKNESS_RANGE_M`] (each log-uniform, the thickness capped
    /// so the part weighs at most [`WIDE_MAX_MASS_KG`]), tip and table
    /// friction drawn as `vary_friction` draws them. A share
    /// [`PRESET_FRICTION_SHARE`] of samples keeps the presets' force and
    /// thickness (and, by its own draw, their friction), so the presets
    /// stay densely sampled.
    Wide,
}

impl PhysicsWorld {
    fn is_presets(&self) -> bool {
        *self == PhysicsWorld::Presets
    }
}

impl std::str::FromStr for PhysicsWorld {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "presets" => Ok(PhysicsWorld::Presets),
            "wide" => Ok(PhysicsWorld::Wide),
            _ => Err(format!("world {s:?}: want presets or wide")),
        }
    }
}

impl std::fmt::Display for PhysicsWorld {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            PhysicsWorld::Presets => "presets",
            PhysicsWorld::Wide => "wide",
        })
    }
}

/// Grip force per tip a [`PhysicsWorld::Wide`] sample draws from
/// (log-uniform), N: from a small electric gripper to a pneumatic one.
pub const WIDE_GRIP_FORCE_RANGE: std::ops::RangeInclusive<Real> = 1.0..=200.0;
/// Plate thickness a [`PhysicsWorld::Wide`] sample draws from
/// (log-uniform), m.
pub const WIDE_THICKNESS_RANGE_M: std::ops::RangeInclusive<Real> = 0.001..=0.02;
/// Heaviest part a [`PhysicsWorld::Wide`] sample makes, kg: its thickness
/// is capped to stay under it.
pub const WIDE_MAX_MASS_KG: Real = 1.0;

/// How a split is made half positive.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Balance {
    /// Half the split, whatever each sample's physics: the first positives
    /// and negatives drawn fill one quota each.
    #[default]
    Overall,
    /// Samples come in pairs that share one physics draw
    /// ([`sample_physics`]), grasps drawn under it until one is positive
    /// and one negative: every friction and force is balanced, as a test
    /// set made at it is. A physics that gives no pair within
    /// [`PAIR_DRAWS`] grasps is given up and counted
    /// ([`SplitSummary::physics_given_up`]).
    PerPhysics,
}

impl Balance {
    fn is_overall(&self) -> bool {
        *self == Balance::Overall
    }
}

/// Grasps a [`Balance::PerPhysics`] pair draws before its physics is given
/// up as one that (nearly) always ends the same way. The session-26
/// lifting set drew 3.2 grasps per kept sample.
pub const PAIR_DRAWS: usize = 256;

/// Tip-part friction a `vary_friction` sample draws from (uniform): from
/// hard, smooth jaws on oily steel to rubber-faced ones.
pub const MU_TIP_RANGE: std::ops::RangeInclusive<Real> = 0.15..=0.75;
/// Part-table friction a `vary_friction` sample draws from (uniform).
pub const MU_TABLE_RANGE: std::ops::RangeInclusive<Real> = 0.15..=0.6;
/// Share of `vary_friction` samples that keep their material's preset
/// friction (and of `vary_force` samples that keep the gripper's force):
/// every run that names none is served at the presets, so they stay as
/// densely sampled as the rest of the range together.
pub const PRESET_FRICTION_SHARE: f64 = 1.0 / 3.0;
/// Grip force per tip a `vary_force` sample draws from (uniform), N: half
/// to twice the design gripper's 2 N.
pub const GRIP_FORCE_RANGE: std::ops::RangeInclusive<Real> = 1.0..=4.0;

/// What of `physics` lies outside what the Closing and Lifting networks
/// learned (a [`PhysicsWorld::Wide`] set of the default parts), each said
/// in a line: their answers there are extrapolated.
pub fn unlearned_physics(physics: &PhysicalParams) -> Vec<String> {
    let (lo, hi) = crate::objects::density_range();
    let (t_lo, t_hi) = (
        *WIDE_THICKNESS_RANGE_M.start(),
        *WIDE_THICKNESS_RANGE_M.end(),
    );
    let areal = physics.density_kg_m3 * physics.thickness_m;
    let mut out = Vec::new();
    if !(lo * t_lo * 0.99..=hi * t_hi * 1.01).contains(&areal) {
        out.push(format!(
            "{:.0} kg/m^3 at {:.1} mm is {areal:.1} kg/m^2, outside the {:.1}-{:.0} the \
             Closing and Lifting networks learned ({lo:.0}-{hi:.0} kg/m^3 at {:.0}-{:.0} mm); \
             their answers for it are extrapolated",
            physics.density_kg_m3,
            physics.thickness_m * 1e3,
            lo * t_lo,
            hi * t_hi,
            t_lo * 1e3,
            t_hi * 1e3,
        ));
    }
    if !WIDE_GRIP_FORCE_RANGE.contains(&physics.grip_force_n) {
        out.push(format!(
            "grip force {} N per tip lies outside the {}-{} N the Closing and Lifting networks \
             learned; their answers for it are extrapolated",
            physics.grip_force_n,
            WIDE_GRIP_FORCE_RANGE.start(),
            WIDE_GRIP_FORCE_RANGE.end()
        ));
    }
    for (name, mu, range) in [
        ("tip", physics.mu_tip, MU_TIP_RANGE),
        ("table", physics.mu_table, MU_TABLE_RANGE),
    ] {
        if !range.contains(&mu) {
            out.push(format!(
                "{name} friction {mu} lies outside the {}-{} the Closing and Lifting networks \
                 learned; their answers for it are extrapolated",
                range.start(),
                range.end()
            ));
        }
    }
    out
}

/// A mass heavier than the networks learned, in a line (`mass_kg` of a
/// part of `physics`): their answers for it are extrapolated.
pub fn unlearned_mass(mass_kg: Real) -> Option<String> {
    (mass_kg > WIDE_MAX_MASS_KG * 1.05).then(|| {
        format!(
            "the part weighs {mass_kg:.2} kg, more than the {WIDE_MAX_MASS_KG} kg the Closing \
             and Lifting networks learned; their answers for it are extrapolated"
        )
    })
}

/// A log-uniform draw from `range`.
fn log_uniform(rng: &mut ChaCha8Rng, range: &std::ops::RangeInclusive<Real>) -> Real {
    rng.random_range(range.start().ln()..=range.end().ln())
        .exp()
}

/// Sample `i`'s physics: the part's, with the spec's fixed friction and
/// its gripper's force; for a `vary_friction` set friction drawn from
/// [`MU_TIP_RANGE`] and [`MU_TABLE_RANGE`], for a `vary_force` set a force
/// from [`GRIP_FORCE_RANGE`] (each kept at the preset in
/// [`PRESET_FRICTION_SHARE`] of the samples). Each draw has its own
/// stream, so the grasps drawn are those of the same set without it, and
/// a set that varies both has the friction of the set that varies that
/// alone. A [`PhysicsWorld::Wide`] set draws the force and the thickness
/// (of a part of `area_m2`) from the cells' range, and the friction as
/// `vary_friction` does.
pub fn sample_physics(
    spec: &DatasetSpec,
    part: &PhysicalParams,
    area_m2: Real,
    test: bool,
    i: usize,
) -> PhysicalParams {
    let mut physics = *part;
    physics.grip_force_n = spec.gripper.force_n;
    if spec.world == PhysicsWorld::Wide {
        let split = if test { 0x0a1d_e7e5 } else { 0x0a1d_e7a1 };
        let mut rng = sample_rng(spec, split, i);
        if !rng.random_bool(PRESET_FRICTION_SHARE) {
            physics.grip_force_n = log_uniform(&mut rng, &WIDE_GRIP_FORCE_RANGE);
            let heaviest = WIDE_MAX_MASS_KG / (area_m2 * physics.density_kg_m3).max(1e-9);
            let t = log_uniform(&mut rng, &WIDE_THICKNESS_RANGE_M);
            physics.thickness_m = t.min(heaviest).max(*WIDE_THICKNESS_RANGE_M.start());
        }
    } else if spec.vary_force {
        let split = if test { 0x0f0c_e7e5 } else { 0x0f0c_e7a1 };
        let mut rng = sample_rng(spec, split, i);
        if !rng.random_bool(PRESET_FRICTION_SHARE) {
            physics.grip_force_n = rng.random_range(GRIP_FORCE_RANGE);
        }
    }
    if spec.vary_friction || spec.world == PhysicsWorld::Wide {
        let split = if test { 0x00f1_c7e5 } else { 0x00f1_c7a1 };
        let mut rng = sample_rng(spec, split, i);
        if !rng.random_bool(PRESET_FRICTION_SHARE) {
            physics.mu_tip = rng.random_range(MU_TIP_RANGE);
            physics.mu_table = rng.random_range(MU_TABLE_RANGE);
        }
    }
    physics.mu_tip = spec.mu_tip.unwrap_or(physics.mu_tip);
    physics.mu_table = spec.mu_table.unwrap_or(physics.mu_table);
    physics
}

/// Sample `i`'s random stream of one kind (`split` tells the kinds and
/// the training and test splits apart): each draw of a sample its own, so
/// adding one leaves the others as they were.
fn sample_rng(spec: &DatasetSpec, split: u64, i: usize) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(spec.seed ^ split ^ (i as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15))
}

/// How far (at most, in a random direction) the gripper moves for the
/// runs behind `closed_share`: one sample of the gripper camera (a quarter
/// of its 1.47 mm pixel), so every run is a grasp the picture cannot tell
/// from the one drawn.
pub const CLOSED_SHARE_SHIFT_M: Real = 0.000_37;
/// How far (at most, either way) the gripper turns for those runs: about
/// a sample at the edge of the view (0.37 mm at 47 mm).
pub const CLOSED_SHARE_TURN_RAD: Real = 0.008;

impl DatasetSpec {
    /// The paper's sizes for `kind` with the default world.
    pub fn new(kind: DatasetKind, seed: u64) -> Self {
        let (n_train, n_test) = kind.paper_sizes();
        let view = GripperView::default();
        Self {
            kind,
            n_train,
            n_test,
            seed,
            parts_train: 110,
            parts_test: 44,
            shard_size: 5000,
            threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
            gripper: GripperSpec::default(),
            sim: SimConfig::default(),
            image_px: view.out_px,
            view,
            camera: ViewCamera::default(),
            grid: LoweringGrid::default(),
            closed_share_runs: 0,
            mu_tip: None,
            mu_table: None,
            vary_friction: false,
            vary_force: false,
            world: PhysicsWorld::Presets,
            test_families: Families::Training,
            balance: Balance::Overall,
        }
    }

    /// The gripper that simulates a sample of `physics`: this set's, at
    /// the sample's grip force.
    fn gripper_of(&self, physics: &PhysicalParams) -> GripperSpec {
        GripperSpec {
            force_n: physics.grip_force_n,
            ..self.gripper
        }
    }
}

/// Object ids of test parts start here; training parts count from 0.
pub const TEST_OBJECT_ID_BASE: u64 = 1_000_000;

/// What a split holds, for the manifest.
#[derive(Debug, Clone, Serialize)]
pub struct SplitSummary {
    /// Samples written.
    pub samples: usize,
    /// Of which positive (closed / held / a collision-free pose exists).
    pub positives: usize,
    /// Of which negative.
    pub negatives: usize,
    /// Candidates drawn to fill the quotas.
    pub drawn: usize,
    /// [`Balance::PerPhysics`]: physics draws given up after
    /// [`PAIR_DRAWS`] grasps without both a positive and a negative (not
    /// written when none were).
    #[serde(skip_serializing_if = "is_zero")]
    pub physics_given_up: usize,
    /// Object ids of the parts used.
    pub object_ids: Vec<u64>,
    /// Shard files, relative to the manifest.
    pub shards: Vec<String>,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

/// The manifest written beside the shards.
#[derive(Debug, Clone, Serialize)]
pub struct Manifest {
    /// Format version of this manifest and its shards.
    pub format: u32,
    /// How the data was made.
    pub spec: DatasetSpec,
    /// Tensors in every shard: name, dtype, shape per sample.
    pub tensors: Vec<(String, String, Vec<usize>)>,
    /// The training split.
    pub train: SplitSummary,
    /// The test split.
    pub test: SplitSummary,
}

/// Why a dataset could not be written.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// File system trouble.
    #[error("{path}: {error}")]
    Io {
        /// Where.
        path: String,
        /// Why (part of the message, not a separate cause, so a printed
        /// chain says it once).
        error: std::io::Error,
    },
    /// A shard could not be serialised.
    #[error("serialising {path}: {reason}")]
    Encode {
        /// Where.
        path: String,
        /// Why.
        reason: String,
    },
    /// Asked for an impossible split.
    #[error("the quota cannot be met: {0}")]
    Quota(String),
}

/// One generated sample, before it is known whether the quota wants it.
#[derive(Debug, Clone)]
struct Sample {
    positive: bool,
    object_id: u64,
    /// Image tensors, each flattened, in layout order (closing: input,
    /// target, then on gripper camera sets input_ceiling).
    images: Vec<Vec<u8>>,
    /// Float features (closing: width; lowering: b, theta, t).
    floats: Vec<f32>,
    /// Closing: what it takes to simulate the grasp again (for
    /// `closed_share`).
    again: Option<Again>,
}

/// A closing sample's part (its index in the world), grasp and draw
/// index, kept to simulate it again once the quotas have picked it.
#[derive(Debug, Clone)]
struct Again {
    part: usize,
    /// The sample's physics ([`sample_physics`]).
    physics: PhysicalParams,
    grasp: Grasp,
    drawn_at: usize,
}

struct World {
    parts: Vec<PlacedPart>,
    ids: Vec<u64>,
    masks: Vec<BinaryMask>,
    truth: GroundTruth,
}

fn world(spec: &DatasetSpec, test: bool) -> World {
    let (n, seed, base) = if test {
        (
            spec.parts_test,
            spec.seed.wrapping_mul(2).wrapping_add(1),
            TEST_OBJECT_ID_BASE,
        )
    } else {
        (spec.parts_train, spec.seed.wrapping_mul(2), 0)
    };
    let camera = CeilingCamera::default();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed);
    let mut truth = GroundTruth::default();
    truth.gripper = spec.gripper;
    truth.config = spec.sim;
    truth.view = spec.view;
    truth.grid = spec.grid;
    let mut parts = Vec::new();
    let mut ids = Vec::new();
    let mut masks = Vec::new();
    let families = if test {
        spec.test_families
    } else {
        Families::Training
    };
    for (i, mut part) in set_of(families, n, seed).into_iter().enumerate() {
        if spec.kind == DatasetKind::Lowering {
            // Lowering only fails where a part is wider than the opening
            // every way: grow each part to fill the 10 cm box so that such
            // places exist (grown parts stay valid: same shape, in bounds).
            let (lo, hi) = part.polygon.bounds();
            let grow = 0.098 / (hi - lo).max();
            let points = part
                .polygon
                .points()
                .iter()
                .map(|p| Point::from(p.coords * grow))
                .collect();
            part.polygon = graspline_geometry::Polygon::new(
                points,
                &graspline_geometry::ShapeLimits::default(),
            )
            .expect("a scaled valid part within the box stays valid");
        }
        // Anywhere near the image centre, so patches see the part whole.
        let shift =
            Isometry::translation(rng.random_range(-0.01..0.01), rng.random_range(-0.01..0.01));
        let placed = PlacedPart::new(&part, &(shift * CeilingCamera::default().centred()), camera);
        masks.push(
            camera
                .render(&placed.part.polygon, &Isometry::identity())
                .expect("128 px is a valid size"),
        );
        let id = base + i as u64;
        truth.insert(ObjectId(id), placed.clone());
        parts.push(placed);
        ids.push(id);
    }
    World {
        parts,
        ids,
        masks,
        truth,
    }
}

/// The smallest opening at (p, theta, t) whose open tips clear the part:
/// the pose the Lowering stage would choose there.
fn smallest_free_b(
    part: &Part,
    p: Point,
    theta: Real,
    t: Real,
    gripper: &GripperSpec,
) -> Option<Real> {
    let pieces = part.polygon.convex_pieces();
    gripper.geometry.smallest_free_opening_with_clearance(
        &pieces,
        p + unit(theta) * t,
        theta,
        2.0 * t.abs(),
        gripper.clearance_m,
    )
}

fn patch(mask: &BinaryMask, centre_px: [Real; 2], side: u32) -> Vec<u8> {
    let crop = mask
        .crop_centred(
            centre_px[0].round() as i64,
            centre_px[1].round() as i64,
            side,
        )
        .expect("the patch side is a valid size");
    (0..side * side)
        .map(|i| crop.get(i % side, i / side) as u8)
        .collect()
}

/// Draws sample `i` (its part and grasp) under physics draw `physics_at`
/// ([`sample_physics`]; `i` itself but for [`Balance::PerPhysics`] pairs).
fn draw(spec: &DatasetSpec, w: &World, test: bool, i: usize, physics_at: usize) -> Option<Sample> {
    let k = i % w.parts.len();
    let placed = &w.parts[k];
    let split = if test { 0xdead_beef } else { 0x00dd_ba11 };
    let mut rng = sample_rng(spec, split, i);
    let p = random_point(&placed.part, &mut rng);
    let theta = rng.random_range(0.0..std::f32::consts::PI);
    let object_id = w.ids[k];
    if spec.kind == DatasetKind::Lowering {
        let px = placed.camera.m_to_px(&p);
        let candidate = graspline_proto::Candidate {
            id: CandidateId {
                object: ObjectId(object_id),
                index: 0,
            },
            of: 1,
            point_px: px,
            m_per_px: placed.camera.m_per_px,
            physics: PhysicalParams::preset(Material::Steel),
            patch: None,
            pose: None,
            image: None,
            evidence: Vec::new(),
            route: Default::default(),
            attempt: 0,
            group: 1,
            part: None,
            clearance_m: spec.gripper.clearance_m,
            tips: spec.gripper.geometry.into(),
        };
        let (positive, floats) = match w.truth.lowering(&candidate) {
            Verdict::Pass(c) => {
                let pose = c.pose.expect("lowering sets the pose");
                (true, vec![pose.b_m, pose.theta_rad, pose.t_m])
            }
            _ => (false, vec![f32::NAN; 3]),
        };
        return Some(Sample {
            positive,
            object_id,
            images: vec![patch(&w.masks[k], px, 51)],
            floats,
            again: None,
        });
    }
    let t = rng.random_range(-0.01..0.01);
    let b = smallest_free_b(&placed.part, p, theta, t, &spec.gripper)?;
    let area_m2 = placed.part.polygon.area();
    let physics = sample_physics(spec, &placed.part.physics, area_m2, test, physics_at);
    let gripper = spec.gripper_of(&physics);
    let part = Part {
        physics,
        ..placed.part.clone()
    };
    let grasp = Grasp {
        point: [p.x, p.y],
        theta_rad: theta,
        b_m: b,
        t_m: t,
    };
    let m_per_px = placed.camera.m_per_px;
    let r = closing::close(&part, &grasp, &gripper, &spec.sim);
    let moved = placed.part.polygon.transformed(&r.object_motion(&grasp));
    let geometry = &spec.gripper.geometry;
    // What serving's Closing Model reads: the ceiling mask through the chain.
    let serving_before = spec
        .view
        .render(&w.masks[k], m_per_px, &grasp.pose(), geometry, b);
    // Lifting sets keep the serving chain's image before closing alone.
    let (before, after) = match spec.camera {
        ViewCamera::Gripper => (
            (spec.kind == DatasetKind::Closing).then(|| {
                spec.view
                    .render_outline(&placed.part.polygon, m_per_px, &grasp.pose(), geometry, b)
            }),
            spec.view
                .render_outline(&moved, m_per_px, &grasp.pose(), geometry, r.final_width_m),
        ),
        ViewCamera::Ceiling => {
            let after_mask = placed
                .camera
                .render(&moved, &Isometry::identity())
                .expect("valid size");
            let after = spec.view.render(
                &after_mask,
                m_per_px,
                &grasp.pose(),
                geometry,
                r.final_width_m,
            );
            (None, after)
        }
    };
    match spec.kind {
        DatasetKind::Closing => {
            // The part's rigid motion in the gripper frame about the
            // gripper centre: q -> R(turn) q + shift.
            let com = Vector::new(r.object_com[0], r.object_com[1]);
            let com0 = com - Vector::new(r.object_shift_m[0], r.object_shift_m[1]);
            let about_centre = |turn: Real, com: Vector| com - Rotation2::new(turn) * com0;
            let shift = about_centre(r.object_turn_rad, com);
            let path = r.path.iter().flat_map(|p| {
                let s = about_centre(p.turn_rad, com0 + Vector::new(p.shift_m[0], p.shift_m[1]));
                [s.x, s.y, p.turn_rad]
            });
            let serving = serving_before.as_bytes().to_vec();
            let images = match before {
                Some(before) => vec![
                    before.as_bytes().to_vec(),
                    after.as_bytes().to_vec(),
                    serving,
                ],
                None => vec![serving, after.as_bytes().to_vec()],
            };
            // The whole part's area as serving's source measures it on the
            // ceiling mask: with the density, the weight the grip meets.
            let extent = PartExtent::of_mask(&w.masks[k], m_per_px)?;
            Some(Sample {
                positive: !r.pushed_out,
                object_id,
                images,
                floats: [r.final_width_m, shift.x, shift.y, r.object_turn_rad]
                    .into_iter()
                    .chain(path)
                    .chain(physics_floats(&physics))
                    .chain([extent.area_m2])
                    .collect(),
                again: Some(Again {
                    part: k,
                    physics,
                    grasp,
                    drawn_at: i,
                }),
            })
        }
        DatasetKind::Lifting => {
            if r.pushed_out {
                return None;
            }
            let l = lifting::lift(&part, &r, &gripper, &spec.sim);
            // The whole part as serving's source measures it, on the
            // ceiling mask, in the gripper frame before and after closing.
            let extent = PartExtent::of_mask(&w.masks[k], m_per_px)?;
            let com = Point::from(extent.com_m(m_per_px));
            let to_gripper = grasp.pose().frame().inverse();
            let com_before = to_gripper * com;
            let com_after = to_gripper * (r.object_motion(&grasp) * com);
            Some(Sample {
                positive: l.holds,
                object_id,
                // The image before closing too, as serving's Closing Model
                // reads it, so the Lifting Model can be scored on (and
                // trained with) its predictions.
                images: vec![
                    after.as_bytes().to_vec(),
                    serving_before.as_bytes().to_vec(),
                ],
                // The physics: the camera cannot see the material or the
                // friction, and they decide whether the grip holds.
                floats: [l.utilisation]
                    .into_iter()
                    .chain(physics_floats(&physics))
                    .chain([
                        extent.area_m2,
                        com_before.x,
                        com_before.y,
                        com_after.x,
                        com_after.y,
                    ])
                    .collect(),
                again: None,
            })
        }
        DatasetKind::Lowering => unreachable!("handled above"),
    }
}

/// Tensor names, dtypes and per-sample shapes of a kind.
fn layout(spec: &DatasetSpec) -> Vec<(String, String, Vec<usize>)> {
    let s = spec.image_px as usize;
    let t = |n: &str, d: &str, shape: Vec<usize>| (n.to_owned(), d.to_owned(), shape);
    match spec.kind {
        DatasetKind::Lowering => vec![
            t("patch", "U8", vec![51, 51]),
            t("label", "U8", vec![]),
            t("pose", "F32", vec![3]),
            t("object_id", "U64", vec![]),
        ],
        DatasetKind::Closing => {
            let mut tensors = vec![
                t("input", "U8", vec![2, s, s]),
                t("target", "U8", vec![2, s, s]),
            ];
            if spec.camera == ViewCamera::Gripper {
                tensors.push(t("input_ceiling", "U8", vec![2, s, s]));
            }
            tensors.extend([
                t("label", "U8", vec![]),
                // final_width_m, then the part's motion in the gripper
                // frame about its centre: shift_x_m, shift_y_m, turn_rad.
                t("outcome", "F32", vec![4]),
                // The same motion part-way through (shift x, shift y,
                // turn at each of `closing::PATH_FRACTIONS` of the tips'
                // travel): a teacher for how the part swings.
                t("path", "F32", vec![closing::PATH_FRACTIONS.len(), 3]),
                // The part's density, kg/m^3, thickness, m, and tip and
                // table friction: the camera cannot see them, and how far
                // the tips push a part depends on its weight and the
                // table's friction against their force and grip.
                t("density", "F32", vec![]),
                t("thickness", "F32", vec![]),
                t("mu_tip", "F32", vec![]),
                t("mu_table", "F32", vec![]),
                // Grip force per tip, N (the gripper's, or drawn).
                t("grip_force", "F32", vec![]),
                // The whole part's area, m^2, from the ceiling mask: the
                // part's weight, with its density and thickness.
                t("part_area", "F32", vec![]),
                t("object_id", "U64", vec![]),
            ]);
            if spec.closed_share_runs > 0 {
                // Of `closed_share_runs` more runs of the grasp with the
                // gripper moved by less than its camera resolves, the
                // share that ends closed (the label where none could come
                // down): the label as far as the picture decides it, and
                // without the drawn run itself, so a test set's share is
                // a decider that never saw the label.
                tensors.push(t("closed_share", "F32", vec![]));
            }
            tensors
        }
        DatasetKind::Lifting => vec![
            t("input", "U8", vec![2, s, s]),
            t("before", "U8", vec![2, s, s]),
            t("label", "U8", vec![]),
            t("utilisation", "F32", vec![]),
            t("density", "F32", vec![]),
            t("thickness", "F32", vec![]),
            t("mu_tip", "F32", vec![]),
            t("mu_table", "F32", vec![]),
            t("grip_force", "F32", vec![]),
            // The whole part, from the ceiling mask (what the view may
            // cut): area, m^2, and centre of mass in the gripper frame, m,
            // before and after closing.
            t("part_area", "F32", vec![]),
            t("part_com_before", "F32", vec![2]),
            t("part_com", "F32", vec![2]),
            t("object_id", "U64", vec![]),
        ],
    }
}

/// The physics tensors of a sample, in layout order.
fn physics_floats(physics: &PhysicalParams) -> [f32; 5] {
    [
        physics.density_kg_m3,
        physics.thickness_m,
        physics.mu_tip,
        physics.mu_table,
        physics.grip_force_n,
    ]
}

fn write_shard(path: &Path, spec: &DatasetSpec, samples: &[Sample]) -> Result<(), DatasetError> {
    let name = path.display().to_string();
    let n = samples.len();
    let mut buffers: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> = Vec::new();
    let mut image_slot = 0;
    let mut float_at = 0;
    for (tensor, dtype, shape) in layout(spec) {
        let mut full = vec![n];
        full.extend(&shape);
        let bytes: Vec<u8> = match (tensor.as_str(), dtype.as_str()) {
            ("label", _) => samples.iter().map(|s| s.positive as u8).collect(),
            ("object_id", _) => samples
                .iter()
                .flat_map(|s| s.object_id.to_le_bytes())
                .collect(),
            (_, "F32") => {
                // Each F32 tensor takes its share of a sample's floats, in
                // layout order.
                let k: usize = shape.iter().product();
                let at = float_at;
                float_at += k;
                samples
                    .iter()
                    .flat_map(|s| s.floats[at..at + k].iter().flat_map(|f| f.to_le_bytes()))
                    .collect()
            }
            _ => {
                let slot = image_slot;
                image_slot += 1;
                samples
                    .iter()
                    .flat_map(|s| s.images[slot].iter().copied())
                    .collect()
            }
        };
        let dtype = match dtype.as_str() {
            "U8" => Dtype::U8,
            "F32" => Dtype::F32,
            _ => Dtype::U64,
        };
        buffers.push((tensor, dtype, full, bytes));
    }
    let views: Vec<(String, TensorView<'_>)> = buffers
        .iter()
        .map(|(name, dtype, shape, bytes)| {
            let view = TensorView::new(*dtype, shape.clone(), bytes)
                .expect("shape matches the bytes by construction");
            (name.clone(), view)
        })
        .collect();
    let bytes = safetensors::serialize(views, None).map_err(|e| DatasetError::Encode {
        path: name.clone(),
        reason: e.to_string(),
    })?;
    std::fs::write(path, bytes).map_err(|error| DatasetError::Io { path: name, error })
}

fn make_split(
    spec: &DatasetSpec,
    test: bool,
    out: Option<&Path>,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<(SplitSummary, Vec<Sample>), DatasetError> {
    let w = world(spec, test);
    let target = if test { spec.n_test } else { spec.n_train };
    let (kept, drawn, physics_given_up) = match spec.balance {
        Balance::Overall => {
            let (kept, drawn) = fill_quotas(spec, &w, test, target, progress)?;
            (kept, drawn, 0)
        }
        Balance::PerPhysics => fill_pairs(spec, &w, test, target, progress)?,
    };
    finish_split(spec, &w, test, out, kept, drawn, physics_given_up)
}

/// [`Balance::Overall`]: samples in draw order, each kept while its
/// label's quota has room; with the draws it took.
fn fill_quotas(
    spec: &DatasetSpec,
    w: &World,
    test: bool,
    target: usize,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<(Vec<Sample>, usize), DatasetError> {
    let (want_pos, want_neg) = (target / 2, target - target / 2);
    let (mut pos, mut neg) = (Vec::new(), Vec::new());
    let mut kept: Vec<Sample> = Vec::new();
    let mut next = 0usize;
    // Fixed, not per thread: `drawn` in the manifest must not depend on
    // the thread count.
    let batch = 128;
    let limit = 200 * target.max(1) + 10_000;
    while pos.len() < want_pos || neg.len() < want_neg {
        if next > limit {
            return Err(DatasetError::Quota(format!(
                "{} of {want_pos} positives and {} of {want_neg} negatives after {next} draws",
                pos.len(),
                neg.len()
            )));
        }
        let mut results: Vec<Option<Sample>> = vec![None; batch];
        std::thread::scope(|scope| {
            for (c, chunk) in results
                .chunks_mut(batch.div_ceil(spec.threads.max(1)))
                .enumerate()
            {
                let first = next + c * batch.div_ceil(spec.threads.max(1));
                scope.spawn(move || {
                    for (j, slot) in chunk.iter_mut().enumerate() {
                        *slot = draw(spec, w, test, first + j, first + j);
                    }
                });
            }
        });
        next += batch;
        for s in results.into_iter().flatten() {
            if s.positive && pos.len() < want_pos {
                pos.push(kept.len());
                kept.push(s);
                progress(1);
            } else if !s.positive && neg.len() < want_neg {
                neg.push(kept.len());
                kept.push(s);
                progress(1);
            }
        }
    }
    Ok((kept, next))
}

/// [`Balance::PerPhysics`]: pairs in physics-draw order, a positive then a
/// negative; with the grasps drawn and the physics given up.
fn fill_pairs(
    spec: &DatasetSpec,
    w: &World,
    test: bool,
    target: usize,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<(Vec<Sample>, usize, usize), DatasetError> {
    let pairs = target.div_ceil(2);
    let (mut kept, mut drawn, mut given_up) = (Vec::with_capacity(2 * pairs), 0, 0);
    // Fixed, not per thread, as in `fill_quotas`.
    let batch = 64;
    let mut next = 0usize;
    while kept.len() < target {
        if given_up > pairs + 100 {
            return Err(DatasetError::Quota(format!(
                "{} of {target} samples after giving up {given_up} physics draws without both outcomes in {PAIR_DRAWS} grasps each",
                kept.len()
            )));
        }
        let mut results: Vec<(Option<[Sample; 2]>, usize)> = vec![(None, 0); batch];
        let per = batch.div_ceil(spec.threads.max(1));
        std::thread::scope(|scope| {
            for (c, chunk) in results.chunks_mut(per).enumerate() {
                let first = next + c * per;
                scope.spawn(move || {
                    for (j, slot) in chunk.iter_mut().enumerate() {
                        *slot = draw_pair(spec, w, test, first + j);
                    }
                });
            }
        });
        next += batch;
        for (pair, draws) in results {
            if kept.len() >= target {
                break;
            }
            drawn += draws;
            match pair {
                Some(pair) => {
                    let room = (target - kept.len()).min(2);
                    kept.extend(pair.into_iter().take(room));
                    progress(room);
                }
                None => given_up += 1,
            }
        }
    }
    Ok((kept, drawn, given_up))
}

/// Physics draw `j`'s positive and negative, and the grasps it took; no
/// pair if [`PAIR_DRAWS`] grasps do not end both ways. Grasp `a` of it is
/// sample `j * PAIR_DRAWS + a`, so every grasp has its own stream.
fn draw_pair(spec: &DatasetSpec, w: &World, test: bool, j: usize) -> (Option<[Sample; 2]>, usize) {
    let (mut positive, mut negative) = (None, None);
    for a in 0..PAIR_DRAWS {
        if let Some(s) = draw(spec, w, test, j * PAIR_DRAWS + a, j) {
            if s.positive {
                positive.get_or_insert(s);
            } else {
                negative.get_or_insert(s);
            }
        }
        if let (Some(_), Some(_)) = (&positive, &negative) {
            return (positive.zip(negative).map(|(p, n)| [p, n]), a + 1);
        }
    }
    (None, PAIR_DRAWS)
}

/// Adds the closed shares, writes the shards and sums the split up.
fn finish_split(
    spec: &DatasetSpec,
    w: &World,
    test: bool,
    out: Option<&Path>,
    mut kept: Vec<Sample>,
    drawn: usize,
    physics_given_up: usize,
) -> Result<(SplitSummary, Vec<Sample>), DatasetError> {
    if spec.kind == DatasetKind::Closing && spec.closed_share_runs > 0 {
        add_closed_shares(spec, w, test, &mut kept);
    }
    let split_name = if test { "test" } else { "train" };
    let mut shards = Vec::new();
    if let Some(out) = out {
        for (k, chunk) in kept.chunks(spec.shard_size.max(1)).enumerate() {
            let file = format!("{split_name}-{k:05}.safetensors");
            write_shard(&out.join(&file), spec, chunk)?;
            shards.push(file);
        }
    }
    let positives = kept.iter().filter(|s| s.positive).count();
    Ok((
        SplitSummary {
            samples: kept.len(),
            positives,
            negatives: kept.len() - positives,
            drawn,
            physics_given_up,
            object_ids: w.ids.clone(),
            shards,
        },
        kept,
    ))
}

/// Appends each kept closing sample's `closed_share` to its floats (the
/// last F32 tensor): `closed_share_runs` more simulations each, with the
/// gripper moved, seeded by the sample's draw so the files stay
/// byte-identical whatever the thread count.
fn add_closed_shares(spec: &DatasetSpec, w: &World, test: bool, kept: &mut [Sample]) {
    let per = kept.len().div_ceil(spec.threads.max(1)).max(1);
    std::thread::scope(|scope| {
        for chunk in kept.chunks_mut(per) {
            scope.spawn(move || {
                for s in chunk {
                    let again = s.again.as_ref().expect("closing samples keep their grasp");
                    let part = Part {
                        physics: again.physics,
                        ..w.parts[again.part].part.clone()
                    };
                    let share = closed_share(spec, &part, again, test).unwrap_or(if s.positive {
                        1.0
                    } else {
                        0.0
                    });
                    s.floats.push(share);
                }
            });
        }
    });
}

/// The share of the moved runs that end closed; none where the moved
/// gripper could never come down.
fn closed_share(spec: &DatasetSpec, part: &Part, again: &Again, test: bool) -> Option<f32> {
    let split = if test { 0x0005_a1e5 } else { 0x0005_0f75 };
    let mut rng = sample_rng(spec, split, again.drawn_at);
    let g = &again.grasp;
    let gripper = spec.gripper_of(&part.physics);
    let closed = |grasp: &Grasp| !closing::close(part, grasp, &gripper, &spec.sim).pushed_out;
    let (mut runs, mut closes) = (0u32, 0u32);
    for _ in 0..spec.closed_share_runs {
        // Uniform over the disc of CLOSED_SHARE_SHIFT_M.
        let r = CLOSED_SHARE_SHIFT_M * rng.random_range(0.0..1.0 as Real).sqrt();
        let p = Point::new(g.point[0], g.point[1])
            + unit(rng.random_range(0.0..std::f32::consts::TAU)) * r;
        let theta = g.theta_rad + rng.random_range(-CLOSED_SHARE_TURN_RAD..CLOSED_SHARE_TURN_RAD);
        // The moved gripper opens as far as it must to come down there;
        // a pose where it cannot is not a grasp the picture shows.
        let Some(b) = smallest_free_b(part, p, theta, g.t_m, &spec.gripper) else {
            continue;
        };
        let moved = Grasp {
            point: [p.x, p.y],
            theta_rad: theta,
            b_m: b,
            t_m: g.t_m,
        };
        runs += 1;
        closes += u32::from(closed(&moved));
    }
    (runs > 0).then(|| closes as f32 / runs as f32)
}

fn contact_sheet(path: &Path, spec: &DatasetSpec, samples: &[Sample]) -> Result<(), DatasetError> {
    // Up to 8 positives then 8 negatives, one row each way; each image
    // tile: gripper in red, object in green (patches: object in white).
    let pick: Vec<&Sample> = samples
        .iter()
        .filter(|s| s.positive)
        .take(8)
        .chain(samples.iter().filter(|s| !s.positive).take(8))
        .collect();
    let (side, per) = match spec.kind {
        DatasetKind::Lowering => (51u32, 1u32),
        DatasetKind::Closing => (spec.image_px, 2),
        DatasetKind::Lifting => (spec.image_px, 1),
    };
    let (scale, gap) = (2u32, 4u32);
    let tile = side * scale * per + gap;
    let rows = 2u32;
    let mut img = image::RgbImage::from_pixel(
        tile * 8 + gap,
        (side * scale + gap) * rows + gap,
        image::Rgb([40, 40, 40]),
    );
    for (n, s) in pick.iter().enumerate() {
        let row = if s.positive { 0 } else { 1 };
        let col = (n % 8) as u32;
        for (k, data) in s.images.iter().take(per as usize).enumerate() {
            let plane = (side * side) as usize;
            for y in 0..side * scale {
                for x in 0..side * scale {
                    let i = ((y / scale) * side + x / scale) as usize;
                    let px = if spec.kind == DatasetKind::Lowering {
                        let v = data[i] * 255;
                        image::Rgb([v, v, v])
                    } else {
                        image::Rgb([data[i], data[plane + i], 0])
                    };
                    let ox = gap + col * tile + k as u32 * side * scale + x;
                    let oy = gap + row * (side * scale + gap) + y;
                    img.put_pixel(ox, oy, px);
                }
            }
        }
    }
    img.save_with_format(path, image::ImageFormat::Png)
        .map_err(|e| DatasetError::Io {
            path: path.display().to_string(),
            error: std::io::Error::other(e.to_string()),
        })
}

/// Writes the train and test splits of `spec` under `out`, with
/// `manifest.json` and `contact_sheet.png`; `progress` is called once per
/// kept sample.
pub fn write_dataset(
    spec: &DatasetSpec,
    out: &Path,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<Manifest, DatasetError> {
    std::fs::create_dir_all(out).map_err(io_at(out))?;
    remove_old_shards(out)?;
    let (train, train_samples) = make_split(spec, false, Some(out), progress)?;
    let (test, test_samples) = make_split(spec, true, Some(out), progress)?;
    let sheet_from = if train_samples.is_empty() {
        &test_samples
    } else {
        &train_samples
    };
    contact_sheet(&out.join("contact_sheet.png"), spec, sheet_from)?;
    let manifest = Manifest {
        format: 1,
        spec: spec.clone(),
        tensors: layout(spec),
        train,
        test,
    };
    let path = out.join("manifest.json");
    let text = serde_json::to_string_pretty(&manifest).expect("the manifest serialises");
    std::fs::write(&path, text).map_err(io_at(&path))?;
    Ok(manifest)
}

/// A file system error at `path`, for `map_err`.
fn io_at(path: &Path) -> impl FnOnce(std::io::Error) -> DatasetError {
    let path = path.display().to_string();
    move |error| DatasetError::Io { path, error }
}

/// Removes the shards an earlier run left in `out`: one that made more
/// shards than this one would leave some that the manifest no longer
/// names, and a folder read without its manifest would mix them in.
fn remove_old_shards(out: &Path) -> Result<(), DatasetError> {
    let mut removed = 0usize;
    for entry in std::fs::read_dir(out).map_err(io_at(out))? {
        let path = entry.map_err(io_at(out))?.path();
        let is_shard = path.file_name().and_then(|n| n.to_str()).is_some_and(|n| {
            (n.starts_with("train-") || n.starts_with("test-")) && n.ends_with(".safetensors")
        });
        if is_shard {
            std::fs::remove_file(&path).map_err(io_at(&path))?;
            removed += 1;
        }
    }
    if removed > 0 {
        tracing::info!(
            "{}: removed {removed} shards of an earlier run",
            out.display()
        );
    }
    Ok(())
}

/// One lowering test patch, as `write_dataset` stores it.
#[derive(Debug, Clone, PartialEq)]
pub struct LoweringPatch {
    /// The 51 x 51 ceiling patch, the candidate at its centre.
    pub patch: BinaryMask,
    /// Metres per patch pixel.
    pub m_per_px: Real,
    /// Whether the whole part (not just the patch) lets the open gripper
    /// down: the simulator's grid-search truth.
    pub part_truth: bool,
    /// The part's object id.
    pub object_id: u64,
}

/// The test split of the lowering dataset of `seed` with `n` patches, in
/// memory: the same patches, in the same order, that
/// `graspline sim dataset --kind lowering --n-test n --seed seed` writes.
/// Its part truth keeps `clearance_m` from the exact outline.
pub fn lowering_test_patches(
    seed: u64,
    n: usize,
    geometry: graspline_geometry::GripperGeometry,
    clearance_m: Real,
    threads: usize,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<Vec<LoweringPatch>, DatasetError> {
    let mut spec = DatasetSpec::new(DatasetKind::Lowering, seed);
    spec.n_test = n;
    spec.gripper.geometry = geometry;
    spec.gripper.clearance_m = clearance_m;
    spec.threads = threads;
    let (_, samples) = make_split(&spec, true, None, progress)?;
    let m_per_px = CeilingCamera::default().m_per_px;
    Ok(samples
        .into_iter()
        .map(|s| LoweringPatch {
            patch: BinaryMask::from_fn(51, 51, |u, v| s.images[0][(v * 51 + u) as usize] != 0)
                .expect("51 px is a valid size"),
            m_per_px,
            part_truth: s.positive,
            object_id: s.object_id,
        })
        .collect())
}
