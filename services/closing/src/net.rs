//! The Closing network: a small strided-convolution encoder from the
//! 2-channel image after lowering and the part's physics to five numbers
//! (closed logit, final width, the part's shift x and y and its turn),
//! trained on the simulator's closing dataset beside nine it learns and
//! does not serve (the motion part-way through, [`PATH_OUTPUTS`]).
//!
//! The physics (weight per area, tip and table friction,
//! [`graspline_nets::encoder::Physics`]) is an input because the picture
//! cannot show it and the outcome depends on it: the same grasp of the
//! same test parts simulated in the next material ends in a different
//! image (pair IoU 0.84) and differs in closed / pushed out one time in
//! eight (`closing_spread` example, RESULTS.md). Each tip is force-limited
//! and the table's friction grows with the part's weight.
//!
//! The served width is not the regressed one: the tips stop where the
//! moved part is, so it is measured on the predicted image after closing
//! ([`crate::after::contact_width`]; the regressed width is the fallback
//! where no part lies between the tips).
//!
//! Loss: binary cross-entropy on closed / pushed out, squared error on the
//! width (scaled by b_max), and for the motion the root mean square
//! distance between where the predicted and the true motion put the
//! visible part's pixels (in cm). The image after closing is a
//! deterministic function of these numbers for a rigid part, so fitting
//! them fits the image; a pixel loss would spend its capacity redrawing
//! what did not move. The displacement weighs a turn by how far the part
//! reaches from the gripper centre, which is what the image's IoU feels
//! (an error in the motion numbers themselves would weigh a 0.1 rad error
//! alike on a 1 cm washer and an 8 cm bar). A small squared error on the
//! motion numbers stays beside it so the turn is learned even where the
//! visible part is a dot. Training draws one of the four mirror images of
//! each sample per step ([`graspline_nets::mirror`]), its motion mirrored.

use std::path::Path;

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use graspline_camera::GripperView;
use graspline_geometry::GripperGeometry;
use graspline_geometry::math::Real;
use graspline_nets::data::Split;
use graspline_nets::encoder::{
    PHYSICS_INPUTS, Physics, PhysicsNet, PhysicsNetShape, batch, pack, physics_at, picture_terms,
    served_pieces,
};
use graspline_nets::mirror::{Mirror, SERVED_VIEWS, mean_over_mirrors, mirrored, mixed};
use graspline_nets::train::{History, TrainConfig, bce_with_logits, fit};
use graspline_nets::whole::WholePart;
use graspline_nets::{NetError, weights};
use graspline_proto::TwoChannelImage;

use crate::after::{ClosingOutcome, contact_width, moved, render, tip_gap};
use crate::refine::{ClosingRefiner, REFINER_PREFIX, REFINER_TRAIN_COMMAND};

pub use graspline_nets::encoder::SIDE;
/// The ceiling scale the view is drawn at (`graspline plan` redraws any
/// mask at it); the motion and width are in metres at this scale.
pub use graspline_nets::encoder::VIEW_M_PER_PX;
const WIDTH_SCALE: f32 = 0.08;
pub(crate) const SHIFT_SCALE: f32 = 0.01;
pub(crate) const TURN_SCALE: f32 = 0.5;
/// Mirror images the refiner reads, of the first network's estimate
/// averaged over [`SERVED_VIEWS`]: one (two cost 1.1 ms per candidate on
/// one thread with the first network on two, for +0.004 IoU; scores and
/// costs in RESULTS.md).
pub const REFINED_VIEWS: u8 = 1;
/// The command that makes the committed weights.
pub const TRAIN_COMMAND: &str = "graspline train closing";

/// What the network's numbers mean, recorded in its weights file and
/// checked on load ([`weights::Terms`]).
pub fn terms() -> weights::Terms {
    weights::Terms {
        network: "closing",
        terms: [
            picture_terms("before closing, gripper and object", view_field_m()),
            Physics::terms(),
            format!(
                "outputs: closed logit, width / {WIDTH_SCALE} m, shift x, y / {SHIFT_SCALE} m, \
                 turn / {TURN_SCALE} rad, then {PATH_OUTPUTS} of the path"
            ),
        ]
        .join("; "),
        train: TRAIN_COMMAND,
    }
}

/// The gripper view's side, m, at the networks' ceiling scale.
pub(crate) fn view_field_m() -> f32 {
    GripperView::default().fov_m(VIEW_M_PER_PX)
}

/// `$GRASPLINE_MODELS/closing.safetensors`, else the source tree's
/// `models/`.
pub fn default_model_path() -> std::path::PathBuf {
    std::env::var_os("GRASPLINE_MODELS")
        .map_or_else(
            || Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models"),
            std::path::PathBuf::from,
        )
        .join("closing.safetensors")
}

/// The network.
#[derive(Debug, Clone)]
pub struct ClosingNet(PhysicsNet);

/// Reads the 2-channel image; gives the closed logit, width, shift x, y
/// and turn. Two hidden layers of 256: the 4 x 4 grid of features to a
/// motion is where the network was short (against one layer of 128, the
/// same recipe: validation loss 0.718 -> 0.637, the motion's
/// `iou_true_width` 0.829 -> 0.851, for 5 % more multiply-adds; the
/// decision stayed where it was, RESULTS.md "Session 15").
const SHAPE: PhysicsNetShape = PhysicsNetShape {
    scalars: PHYSICS_INPUTS,
    inputs: 2,
    hidden: 256,
    layers: 2,
    outputs: OUTPUTS + PATH_OUTPUTS,
};
/// The outputs served: closed logit, width, shift x, y, turn.
pub(crate) const OUTPUTS: usize = 5;
/// Then the motion part-way through (shift x, y and turn at each of the
/// simulator's `closing::PATH_FRACTIONS`, the set's `path`), learned and
/// not served: a teacher for how the part gets where it ends, since half
/// the wrong decisions were where it swings. Measured: MCC 0.895 -> 0.902
/// at two views, the motion unchanged, and the decisions it saved are
/// where the part hardly turns (RESULTS.md, "Session 16").
pub(crate) const PATH_OUTPUTS: usize = 9;

impl ClosingNet {
    /// Builds (or loads, from a file's var builder) the network of `width`
    /// channels in the first layer.
    pub fn new(vb: VarBuilder<'_>, width: usize) -> candle_core::Result<Self> {
        PhysicsNet::new(&vb, width, SHAPE).map(Self)
    }

    /// The first network of a Closing weights file (`path`), at the width
    /// it was trained at, refused where the file's terms or shapes are
    /// not this network's.
    pub(crate) fn of_file(file: &weights::WeightsFile<'_>, path: &Path) -> Result<Self, NetError> {
        file.check(&terms())?;
        Self::new(file.vars.clone(), file.width("", TRAIN_COMMAND)?)
            .map_err(|e| weights::refused(path, e, TRAIN_COMMAND))
    }

    /// A copy for serving, its convolutions' weights laid out once
    /// ([`graspline_nets::encoder::Encoder::frozen`]).
    pub(crate) fn frozen(&self) -> candle_core::Result<Self> {
        self.0.frozen().map(Self)
    }

    /// Multiply-adds of one forward pass for one candidate.
    pub fn multiply_adds(width: usize) -> usize {
        PhysicsNet::multiply_adds(width, SHAPE)
    }

    /// Images [N, 2, 64, 64] in [0, 1] and physics [N, 3]
    /// ([`physics_at`]) to [N, 5].
    pub fn forward(&self, x: &Tensor, physics: &Tensor) -> candle_core::Result<Tensor> {
        self.0.forward(x, physics)?.narrow(1, 0, OUTPUTS)
    }

    /// [`Self::forward`] and the path after it, [N, 14]: what training
    /// fits.
    fn forward_with_path(&self, x: &Tensor, physics: &Tensor) -> candle_core::Result<Tensor> {
        self.0.forward(x, physics)
    }
}

/// What the Closing networks learn from in a closing set, beyond its
/// images and motions.
#[derive(Debug, Clone, Copy, Default)]
pub struct SetOptions {
    /// Share of the training draws that read the serving chain's image
    /// before closing (`input_ceiling`, drawn from the 2 mm ceiling mask,
    /// what the stage sees when it runs) instead of the gripper camera's
    /// (`input`), so the network meets both; validation reads `input`.
    pub ceiling_share: f64,
    /// Learn closed / pushed out from the set's `closed_share` (the share
    /// of runs with the gripper moved by less than the camera resolves
    /// that end closed; `graspline sim dataset --closed-share-runs`)
    /// instead of its label: where the simulator's answer turns on less
    /// than the picture shows, the network is taught how often, not a coin
    /// toss.
    pub closed_share: bool,
}

/// Trains on `dir`'s train split; returns the variables and the history.
/// It starts from seeded random weights, or from the first network in the
/// Closing weights file `from` (same width; [`weights::warm_start`], so a
/// network that read fewer physics inputs starts blind to the new ones):
/// to train on past an hour in steps anyone can rerun.
pub fn train(
    dir: &Path,
    width: usize,
    config: &TrainConfig,
    options: SetOptions,
    from: Option<&Path>,
    progress: &dyn Fn(usize, usize, usize),
) -> Result<(VarMap, History), NetError> {
    let set = TrainingSet::open(dir, options)?;
    if set.path.is_none() {
        return Err(NetError::Input(format!(
            "{}: the set has no `path` (the part's motion part-way through), which the \
             Closing network learns from; make it again with `graspline sim dataset --kind closing`",
            dir.display()
        )));
    }
    let device = Device::Cpu;
    let vars = VarMap::new();
    let net = ClosingNet::new(VarBuilder::from_varmap(&vars, DType::F32, &device), width)?;
    match from {
        // Only the first network's variables are read; a refiner beside
        // them in the file is left there.
        Some(path) => weights::warm_start(&vars, path, TRAIN_COMMAND)?,
        None => weights::seeded_init(&vars, config.seed)?,
    }
    let loss = |idx: &[usize], step: Option<u64>| -> Result<Tensor, NetError> {
        let (before, mirrors) = set.draw(idx, step, config.seed);
        let local: Vec<usize> = (0..idx.len()).collect();
        let x = batch(&before, &local, &device)?;
        let out = net.forward_with_path(&x, &set.physics(idx, &device)?)?;
        let targets = set.targets(idx, &mirrors, &device)?;
        let col = |t: &Tensor, k: usize| t.narrow(1, k, 1).and_then(|c| c.squeeze(1));
        // Squared, in units of b_max: weighed lightly, since the served
        // width comes from the predicted motion (`after::contact_width`).
        // An absolute error in cm here (with the halved learning rate)
        // measured a better regressed width (median error 3.5 against
        // 4.6 mm) but a worse motion (object IoU 0.676 against 0.697).
        let width = (col(&out, 1)? - col(&targets.truth, 0)?)?
            .sqr()?
            .mean_all()?;
        let rest = targets.loss(&col(&out, 0)?, &out.narrow(1, 2, 3)?)?;
        let path = targets.path_loss(&out.narrow(1, OUTPUTS, PATH_OUTPUTS)?)?;
        Ok(((rest + width)? + path)?)
    };
    let history = fit(&vars, &set.groups, config, &loss, progress)?;
    Ok((vars, history))
}

/// A closing set's train split, ready to draw batches from.
pub(crate) struct TrainingSet {
    inputs: Vec<u8>,
    /// The serving chain's images and the share of draws that read them.
    ceiling: Option<(Vec<u8>, f64)>,
    /// What the closed logit learns: the label (0 or 1) or its
    /// `closed_share`.
    closed: Vec<f32>,
    outcome: Vec<f32>,
    /// The motion part-way through, where the set has it.
    path: Option<Vec<f32>>,
    physics: Vec<Physics>,
    pub(crate) groups: Vec<u64>,
    spread: Vec<Spread>,
}

impl TrainingSet {
    pub(crate) fn open(dir: &Path, options: SetOptions) -> Result<Self, NetError> {
        let ceiling_share = options.ceiling_share;
        let mut split = Split::open(dir, "train")?;
        if !(0.0..=1.0).contains(&ceiling_share) {
            return Err(NetError::Input(format!(
                "the share of serving-chain images must be in [0, 1], got {ceiling_share}"
            )));
        }
        let physics = physics(&split, dir)?;
        let (outcome, groups) = (split.f32s("outcome")?.0, split.u64s("object_id")?);
        let path = if split.tensors.iter().any(|c| c.name == "path") {
            let (path, shape) = split.f32s("path")?;
            if shape.iter().product::<usize>() != PATH_OUTPUTS {
                return Err(NetError::Input(format!(
                    "{}: the path is {shape:?} per sample, the Closing network learns {PATH_OUTPUTS} numbers",
                    dir.display()
                )));
            }
            Some(path)
        } else {
            None
        };
        let closed = if options.closed_share {
            let share = closed_shares(&split)?.ok_or_else(|| {
                NetError::Input(format!(
                    "{}: the set has no `closed_share`; make it with \
                     `graspline sim dataset --kind closing --closed-share-runs 8`",
                    dir.display()
                ))
            })?;
            if let Some(bad) = share.iter().find(|p| !(0.0..=1.0).contains(*p)) {
                return Err(NetError::Input(format!(
                    "{}: a closed share of {bad} (must be in [0, 1])",
                    dir.display()
                )));
            }
            share
        } else {
            split
                .u8s("label")?
                .0
                .iter()
                .map(|&l| f32::from(l))
                .collect()
        };
        let (inputs, shape) = split.take_u8s("input")?;
        if shape != [2, SIDE, SIDE] {
            return Err(NetError::Input(format!(
                "{}: inputs are {shape:?}, the Closing network reads [2, {SIDE}, {SIDE}]",
                dir.display()
            )));
        }
        let ceiling = if ceiling_share > 0.0 {
            let (images, _) = split.take_u8s("input_ceiling").map_err(|e| {
                NetError::Input(format!(
                    "{e} (a share of serving-chain images needs a set made with `--camera gripper`)"
                ))
            })?;
            Some((images, ceiling_share))
        } else {
            None
        };
        let spread = inputs
            .chunks_exact(2 * SIDE * SIDE)
            .map(|s| Spread::of(&s[SIDE * SIDE..]))
            .collect();
        Ok(Self {
            inputs,
            ceiling,
            closed,
            outcome,
            path,
            physics,
            groups,
            spread,
        })
    }

    /// Samples `idx` packed, each in its mirror (drawn for a training
    /// `step`; none for validation) and read from the serving chain's
    /// image for the set's share of training draws.
    pub(crate) fn draw(
        &self,
        idx: &[usize],
        step: Option<u64>,
        seed: u64,
    ) -> (Vec<u8>, Vec<Mirror>) {
        let mirrors: Vec<Mirror> = idx
            .iter()
            .map(|&i| step.map_or_else(Mirror::default, |s| Mirror::draw(seed, s, i)))
            .collect();
        let before = match (&self.ceiling, step) {
            (Some((ceiling, share)), Some(s)) => {
                mixed(&self.inputs, (ceiling, *share), seed, s, idx, &mirrors)
            }
            _ => mirrored(&self.inputs, idx, &mirrors),
        };
        (before, mirrors)
    }

    pub(crate) fn physics(&self, idx: &[usize], device: &Device) -> Result<Tensor, NetError> {
        physics_at(&self.physics, idx, self.physics.len(), device)
    }

    pub(crate) fn targets(
        &self,
        idx: &[usize],
        mirrors: &[Mirror],
        device: &Device,
    ) -> candle_core::Result<Targets> {
        Targets::of(
            idx,
            mirrors,
            (&self.closed, &self.outcome, self.path.as_deref()),
            &self.spread,
            device,
        )
    }
}

/// A closing set's `closed_share` (`graspline sim dataset
/// --closed-share-runs`), where it has one.
pub fn closed_shares(split: &Split) -> Result<Option<Vec<f32>>, NetError> {
    if !split.tensors.iter().any(|c| c.name == "closed_share") {
        return Ok(None);
    }
    Ok(Some(split.f32s("closed_share")?.0))
}

/// A closing set's physics per sample, refusing a set made before the
/// network read it all.
pub fn physics(split: &Split, dir: &Path) -> Result<Vec<Physics>, NetError> {
    Physics::of_split(split, dir, "Closing")
}

/// What the simulator did to a batch of (mirrored) samples, scaled as the
/// networks predict it, and the loss of a prediction against it.
pub(crate) struct Targets {
    /// Closed (1) or pushed out (0), or the share of runs that closed,
    /// [N].
    closed: Tensor,
    /// Per sample: width, shift x, shift y, turn (mirrored, scaled), then
    /// the visible part's centre (mirrored, scaled like the shift) and
    /// mean square distance from the gripper centre (scaled squared),
    /// [N, 7].
    truth: Tensor,
    /// The motion part-way through (mirrored, scaled like the motion),
    /// [N, 9], where the set has it.
    path: Option<Tensor>,
}

impl Targets {
    fn of(
        idx: &[usize],
        mirrors: &[Mirror],
        (closed, outcome, path): (&[f32], &[f32], Option<&[f32]>),
        spread: &[Spread],
        device: &Device,
    ) -> candle_core::Result<Self> {
        let n = idx.len();
        let closed: Vec<f32> = idx.iter().map(|&i| closed[i]).collect();
        let mut truth = Vec::with_capacity(n * 7);
        for (&i, m) in idx.iter().zip(mirrors) {
            let o = &outcome[i * 4..i * 4 + 4];
            let c = m.point(spread[i].centre);
            truth.push(o[0] / WIDTH_SCALE);
            truth.extend(scaled_motion(*m, &o[1..4]));
            truth.extend([
                c[0] / SHIFT_SCALE,
                c[1] / SHIFT_SCALE,
                spread[i].mean_square / (SHIFT_SCALE * SHIFT_SCALE),
            ]);
        }
        let path = path
            .map(|path| {
                let rows = idx.iter().zip(mirrors).flat_map(|(&i, &m)| {
                    path[i * PATH_OUTPUTS..(i + 1) * PATH_OUTPUTS]
                        .chunks_exact(3)
                        .flat_map(move |p| scaled_motion(m, p))
                });
                Tensor::from_vec(rows.collect(), (n, PATH_OUTPUTS), device)
            })
            .transpose()?;
        Ok(Self {
            closed: Tensor::from_vec(closed, n, device)?,
            truth: Tensor::from_vec(truth, (n, 7), device)?,
            path,
        })
    }

    /// The displacement loss of each point of the predicted path, `path`
    /// [N, 9] (scaled like the motion), weighed a third each so the path
    /// counts once beside the end; zero where the set has no path.
    pub(crate) fn path_loss(&self, path: &Tensor) -> candle_core::Result<Tensor> {
        let Some(truth) = &self.path else {
            return Tensor::zeros((), DType::F32, path.device());
        };
        let mut sum = Tensor::zeros((), DType::F32, path.device())?;
        for k in 0..PATH_OUTPUTS / 3 {
            let d = self.displacement(&path.narrow(1, 3 * k, 3)?, &truth.narrow(1, 3 * k, 3)?)?;
            sum = (sum + d)?;
        }
        sum / (PATH_OUTPUTS / 3) as f64
    }

    /// Binary cross-entropy of the closed `logit` [N] plus the motion's
    /// loss, `motion` [N, 3] (shift x, y, turn; scaled).
    pub(crate) fn loss(&self, logit: &Tensor, motion: &Tensor) -> candle_core::Result<Tensor> {
        let truth = &self.truth;
        let bce = bce_with_logits(logit, &self.closed)?;
        let numbers = (motion - truth.narrow(1, 1, 3)?)?.sqr()?.mean_all()?;
        let displacement = self.displacement(motion, &truth.narrow(1, 1, 3)?)?;
        (bce + displacement)? + (numbers * 0.1)?
    }

    /// The root mean square distance (cm) between where `motion` and
    /// `truth` [N, 3] (shift x, y, turn; scaled) put the visible part's
    /// pixels, over the batch.
    fn displacement(&self, motion: &Tensor, truth: &Tensor) -> candle_core::Result<Tensor> {
        let col = |t: &Tensor, k: usize| t.narrow(1, k, 1).and_then(|c| c.squeeze(1));
        let spread = &self.truth;
        // E|A q + ds|^2 over the part's pixels q, A = R(turn_p) - R(turn_t)
        // (a scaled rotation [[a, -b], [b, a]], so |A q|^2 = (a^2 + b^2) |q|^2).
        let (tp, tt) = (
            (col(motion, 2)? * f64::from(TURN_SCALE))?,
            (col(truth, 2)? * f64::from(TURN_SCALE))?,
        );
        let a = (tp.cos()? - tt.cos()?)?;
        let b = (tp.sin()? - tt.sin()?)?;
        let (dx, dy) = (
            (col(motion, 0)? - col(truth, 0)?)?,
            (col(motion, 1)? - col(truth, 1)?)?,
        );
        let (cx, cy, q2) = (col(spread, 4)?, col(spread, 5)?, col(spread, 6)?);
        let ax = ((&a * &cx)? - (&b * &cy)?)?;
        let ay = ((&b * &cx)? + (&a * &cy)?)?;
        let cross = (((&dx * &ax)? + (&dy * &ay)?)? * 2.0)?;
        let square = ((a.sqr()? + b.sqr()?)? * q2)?;
        let d2 = ((square + cross)? + (dx.sqr()? + dy.sqr()?)?)?;
        (d2.relu()? + 1e-4)?.sqrt()?.mean_all()
    }
}

/// A motion (shift x, y in m, turn in rad) in mirror `m`, scaled as the
/// network predicts it.
fn scaled_motion(m: Mirror, motion: &[f32]) -> [f32; 3] {
    let shift = m.point([motion[0], motion[1]]);
    [
        shift[0] / SHIFT_SCALE,
        shift[1] / SHIFT_SCALE,
        m.turn(motion[2]) / TURN_SCALE,
    ]
}

/// Where the visible part lies in a view, the weights of the motion loss.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Spread {
    /// Centre of the object channel, gripper frame, m.
    pub(crate) centre: [f32; 2],
    /// Mean square distance of its pixels from the gripper centre, m^2.
    mean_square: f32,
}

impl Spread {
    pub(crate) fn of(object: &[u8]) -> Self {
        let fov = GripperView::default().fov_m(VIEW_M_PER_PX);
        let step = fov / SIDE as f32;
        let (mut w, mut sx, mut sy, mut sq) = (0.0f32, 0.0, 0.0, 0.0);
        for (k, &v) in object.iter().enumerate() {
            if v == 0 {
                continue;
            }
            let v = v as f32;
            let x = ((k % SIDE) as f32 + 0.5) * step - fov / 2.0;
            let y = ((k / SIDE) as f32 + 0.5) * step - fov / 2.0;
            w += v;
            sx += v * x;
            sy += v * y;
            sq += v * (x * x + y * y);
        }
        if w == 0.0 {
            return Self::default();
        }
        Self {
            centre: [sx / w, sy / w],
            mean_square: sq / w,
        }
    }
}

/// The network's outputs for a mirror image mapped back: the closed logit
/// and the width are the same in every mirror, the motion mirrors.
pub(crate) fn unmirror_motion(m: Mirror, out: &mut [f32]) {
    let shift = m.point([out[2], out[3]]);
    (out[2], out[3], out[4]) = (shift[0], shift[1], m.turn(out[4]));
}

/// The outcome a row of network outputs (closed logit, then width,
/// shift and turn, scaled) says for the 2-channel image `before`.
pub(crate) fn outcome_of(row: &[f32], before: &[u8]) -> ClosingOutcome {
    settled(row, before).0
}

/// [`outcome_of`] and the 2-channel image after closing it draws.
pub(crate) fn settled(row: &[f32], before: &[u8]) -> (ClosingOutcome, Vec<u8>) {
    let (view, geometry) = (GripperView::default(), GripperGeometry::default());
    let plane = SIDE * SIDE;
    let p = 1.0 / (1.0 + (-row[0]).exp());
    let mut outcome = ClosingOutcome {
        closed: p >= 0.5,
        p_closed: p as Real,
        width_m: (row[1] * WIDTH_SCALE).max(0.0),
        shift_m: [row[2] * SHIFT_SCALE, row[3] * SHIFT_SCALE],
        turn_rad: row[4] * TURN_SCALE,
    };
    let object = moved(&before[plane..], &outcome, &view, VIEW_M_PER_PX);
    // The tips stop where the moved part is: the width follows from the
    // predicted motion (the regressed one is the fallback where the band
    // between the tips is empty).
    if let Some(w) = tip_gap(&before[..plane], &view, VIEW_M_PER_PX)
        .and_then(|gap| contact_width(&object, gap, &view, &geometry, VIEW_M_PER_PX))
    {
        outcome.width_m = w;
    }
    let gap = if outcome.closed { outcome.width_m } else { 0.0 };
    let mut after = view.tips_plane(VIEW_M_PER_PX, &geometry, gap);
    after.extend(object);
    (outcome, after)
}

/// Network output rows, one per sample.
type Rows = Vec<Vec<f32>>;

/// The outcomes output `rows` say for samples `idx` of packed images.
fn outcomes(bytes: &[u8], idx: &[usize], rows: &[Vec<f32>]) -> Vec<ClosingOutcome> {
    let plane = SIDE * SIDE;
    idx.iter()
        .zip(rows)
        .map(|(&i, row)| outcome_of(row, &bytes[i * 2 * plane..(i + 1) * 2 * plane]))
        .collect()
}

/// The trained network, ready to serve.
#[derive(Debug)]
pub struct ClosingModel {
    net: ClosingNet,
    /// The second look, where the weights file has one.
    refiner: Option<ClosingRefiner>,
    /// The mirror images the first network's estimate averages over.
    views: Vec<Mirror>,
    /// Those the refiner's correction of it averages over.
    refiner_views: Vec<Mirror>,
    device: Device,
}

impl ClosingModel {
    /// Loads weights at the widths they were trained at, refusing a file
    /// on other terms or that does not fit the network.
    pub fn load(path: &Path) -> Result<Self, NetError> {
        let device = Device::Cpu;
        let file = weights::WeightsFile::open(path, &device)?;
        let net = ClosingNet::of_file(&file, path)?;
        let vb = file.vars.clone();
        let refiner = if vb.contains_tensor(&format!("{REFINER_PREFIX}.c1.weight")) {
            file.check(&crate::refine::terms())?;
            let width = file.width(&format!("{REFINER_PREFIX}."), REFINER_TRAIN_COMMAND)?;
            Some(
                ClosingRefiner::new(vb.pp(REFINER_PREFIX), width)
                    .map_err(|e| weights::refused(path, e, REFINER_TRAIN_COMMAND))?,
            )
        } else {
            None
        };
        Self::serving(net, refiner, device)
    }

    /// Wraps a freshly trained network.
    /// With a refiner where `vars` has one (named under
    /// [`REFINER_PREFIX`], as a weights file does).
    pub fn from_vars(vars: &VarMap, width: usize) -> Result<Self, NetError> {
        let device = Device::Cpu;
        let vb = VarBuilder::from_varmap(vars, DType::F32, &device);
        let net = ClosingNet::new(vb.clone(), width)?;
        let has_refiner = vars
            .data()
            .lock()
            .expect("the var map lock is not poisoned")
            .contains_key(&format!("{REFINER_PREFIX}.c1.weight"));
        let refiner = if has_refiner {
            Some(ClosingRefiner::new(vb.pp(REFINER_PREFIX), width)?)
        } else {
            None
        };
        Self::serving(net, refiner, device)
    }

    fn serving(
        net: ClosingNet,
        refiner: Option<ClosingRefiner>,
        device: Device,
    ) -> Result<Self, NetError> {
        Ok(Self {
            net: net.frozen()?,
            refiner: refiner.map(|r| r.frozen()).transpose()?,
            views: Mirror::first(SERVED_VIEWS).to_vec(),
            refiner_views: Mirror::first(REFINED_VIEWS).to_vec(),
            device,
        })
    }

    /// Averages each network's output over `views` instead of the served
    /// ones ([`SERVED_VIEWS`] for the first network, [`REFINED_VIEWS`] for
    /// a refiner): one forward pass of each network each (an empty list
    /// keeps them).
    pub fn with_views(mut self, views: &[Mirror]) -> Self {
        if !views.is_empty() {
            self.views = views.to_vec();
            self.refiner_views = views.to_vec();
        }
        self
    }

    /// The mirror images the first network's estimate averages over.
    pub fn views(&self) -> &[Mirror] {
        &self.views
    }

    /// Those a refiner's correction averages over (none without one).
    pub fn refiner_views(&self) -> &[Mirror] {
        match self.refiner {
            Some(_) => &self.refiner_views,
            None => &[],
        }
    }

    /// Whether a refiner corrects the first network's estimates.
    pub fn refined(&self) -> bool {
        self.refiner.is_some()
    }

    /// The first network alone, on the same views (what the refiner
    /// adds is the difference).
    pub fn without_refiner(&self) -> Self {
        Self {
            net: self.net.clone(),
            refiner: None,
            views: self.views.clone(),
            refiner_views: self.refiner_views.clone(),
            device: self.device.clone(),
        }
    }

    /// The outcome for each image and its part's physics (one batch).
    pub fn predict(
        &self,
        batch: &[&TwoChannelImage],
        physics: &[Physics],
    ) -> Result<Vec<ClosingOutcome>, NetError> {
        let bytes = pack(batch, "Closing")?;
        let idx: Vec<usize> = (0..batch.len()).collect();
        self.predict_bytes(&bytes, physics, &idx)
    }

    /// The outcome for samples `idx` of packed U8 images with per-sample
    /// `physics` (indexed like the images).
    pub fn predict_bytes(
        &self,
        bytes: &[u8],
        physics: &[Physics],
        idx: &[usize],
    ) -> Result<Vec<ClosingOutcome>, NetError> {
        let (first, refined) = self.rows(bytes, physics, idx)?;
        Ok(outcomes(bytes, idx, &refined.unwrap_or(first)))
    }

    /// [`Self::predict_bytes`] and, with a refiner, the first network's
    /// own outcomes before it corrected them, from the same passes (what
    /// the refiner adds is the difference).
    pub fn predict_bytes_and_unrefined(
        &self,
        bytes: &[u8],
        physics: &[Physics],
        idx: &[usize],
    ) -> Result<(Vec<ClosingOutcome>, Option<Vec<ClosingOutcome>>), NetError> {
        let (first, refined) = self.rows(bytes, physics, idx)?;
        let first = outcomes(bytes, idx, &first);
        Ok(match refined {
            Some(rows) => (outcomes(bytes, idx, &rows), Some(first)),
            None => (first, None),
        })
    }

    /// The first network's output rows for samples `idx`, and the
    /// refiner's correction of them where there is one, computed
    /// a few samples at a time ([`served_pieces`]).
    fn rows(
        &self,
        bytes: &[u8],
        physics: &[Physics],
        idx: &[usize],
    ) -> Result<(Rows, Option<Rows>), NetError> {
        let mut first = Vec::with_capacity(idx.len());
        let mut refined = self.refiner.as_ref().map(|_| Vec::with_capacity(idx.len()));
        for piece in served_pieces(idx) {
            let (f, r) = self.rows_of_piece(bytes, physics, piece)?;
            first.extend(f);
            if let (Some(all), Some(r)) = (refined.as_mut(), r) {
                all.extend(r);
            }
        }
        Ok((first, refined))
    }

    fn rows_of_piece(
        &self,
        bytes: &[u8],
        physics: &[Physics],
        idx: &[usize],
    ) -> Result<(Rows, Option<Rows>), NetError> {
        let images = bytes.len() / (2 * SIDE * SIDE);
        let d = physics_at(physics, idx, images, &self.device)?;
        let first = mean_over_mirrors(
            bytes,
            idx,
            &self.views,
            &self.device,
            &|x, _| self.net.forward(x, &d),
            &unmirror_motion,
        )?;
        let refined = match &self.refiner {
            Some(refiner) => Some(refiner.refine(bytes, idx, &first, &d, &self.refiner_views)?),
            None => None,
        };
        Ok((first, refined))
    }

    /// The predicted 2-channel images after closing, packed like `bytes`,
    /// for all its images and their parts' `physics`, and the whole
    /// `parts` moved by the predicted motions: what the Lifting stage
    /// sees when serving.
    pub fn predict_after_bytes(
        &self,
        bytes: &[u8],
        physics: &[Physics],
        parts: &[WholePart],
    ) -> Result<(Vec<u8>, Vec<WholePart>), NetError> {
        let plane = SIDE * SIDE;
        let (view, geometry) = (GripperView::default(), GripperGeometry::default());
        let idx: Vec<usize> = (0..bytes.len() / (2 * plane)).collect();
        if parts.len() != idx.len() {
            return Err(NetError::Input(format!(
                "whole-part extents for {} of the {} images",
                parts.len(),
                idx.len()
            )));
        }
        let mut after = Vec::with_capacity(idx.len() * 2 * plane);
        let mut moved = Vec::with_capacity(idx.len());
        for chunk in idx.chunks(64) {
            for (&i, o) in chunk.iter().zip(self.predict_bytes(bytes, physics, chunk)?) {
                let object = &bytes[i * 2 * plane + plane..(i + 1) * 2 * plane];
                after.extend(render(object, &o, &view, &geometry, VIEW_M_PER_PX));
                moved.push(parts[i].moved(o.shift_m, o.turn_rad));
            }
        }
        Ok((after, moved))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn targets(path: Option<&[f32]>, mirror: Mirror) -> Targets {
        let spread = [Spread {
            centre: [0.004, -0.002],
            mean_square: 1e-4,
        }];
        let outcome = [0.02, 0.003, -0.001, 0.2];
        Targets::of(
            &[0],
            &[mirror],
            (&[1.0], &outcome, path),
            &spread,
            &Device::Cpu,
        )
        .unwrap()
    }

    fn loss(t: &Targets, path: &[f32]) -> f32 {
        let p = Tensor::from_vec(path.to_vec(), (1, PATH_OUTPUTS), &Device::Cpu).unwrap();
        t.path_loss(&p).unwrap().to_scalar().unwrap()
    }

    #[test]
    fn the_path_loss_is_least_at_the_simulators_path_in_every_mirror() {
        let path = [0.001, 0.0, 0.05, 0.002, -0.0005, 0.1, 0.0025, -0.001, 0.15];
        // The prediction is scaled like the network's outputs.
        let scaled = |p: &[f32], m: Mirror| -> Vec<f32> {
            p.chunks_exact(3)
                .flat_map(|p| {
                    let s = m.point([p[0], p[1]]);
                    [
                        s[0] / SHIFT_SCALE,
                        s[1] / SHIFT_SCALE,
                        m.turn(p[2]) / TURN_SCALE,
                    ]
                })
                .collect()
        };
        let off: Vec<f32> = path.iter().map(|v| v + 0.002).collect();
        for m in Mirror::first(4) {
            let t = targets(Some(&path), *m);
            let (at, away) = (loss(&t, &scaled(&path, *m)), loss(&t, &scaled(&off, *m)));
            // The floor is the loss's sqrt(1e-4) regulariser.
            assert!(at < 0.011 && away > at + 0.1, "{m:?}: {at} {away}");
        }
        // A set without a path trains the rest alone.
        assert_eq!(loss(&targets(None, Mirror::default()), &path), 0.0);
    }
}
