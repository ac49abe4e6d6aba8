//! The Lifting network: strided convolutions to one logit, trained with
//! binary cross-entropy on the simulator's lifting dataset (held or
//! slipped), and beside it a second output that learns the grip's
//! margin, -ln(utilisation) of the simulator's limit surface. A held /
//! slipped label says nothing about how close a grasp was; the margin
//! does, and learning it teaches the shared features what the decision
//! depends on (weight, lever arm, contact patch) rather than memorising
//! which shapes held.

use std::path::Path;

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
pub use graspline_nets::confusion::Confusion;
use graspline_nets::data::Split;
use graspline_nets::encoder::{
    PHYSICS_INPUTS, Physics, PhysicsNet, PhysicsNetShape, VIEW_M_PER_PX, pack, picture_terms,
    served_pieces,
};
use graspline_nets::mirror::{
    Mirror, SERVED_VIEWS, batch_mirrored, batch_mixed, mean_over_mirrors, picks_other,
};
use graspline_nets::train::{History, TrainConfig, bce_with_logits, fit};
use graspline_nets::whole::{WHOLE_PART_INPUTS, WholePart};
use graspline_nets::{NetError, weights};
use graspline_proto::TwoChannelImage;

pub use graspline_nets::encoder::SIDE;
/// The command that makes the committed weights.
pub const TRAIN_COMMAND: &str = "graspline train lifting";

/// What the network's numbers mean, recorded in its weights file and
/// checked on load ([`weights::Terms`]).
pub fn terms() -> weights::Terms {
    weights::Terms {
        network: "lifting",
        terms: [
            picture_terms(
                "after closing, gripper and object",
                graspline_camera::GripperView::default().fov_m(VIEW_M_PER_PX),
            ),
            Physics::terms(),
            WholePart::terms(),
            "outputs: held logit, -ln(limit-surface utilisation) clipped to 2".into(),
        ]
        .join("; "),
        train: TRAIN_COMMAND,
    }
}

/// `$GRASPLINE_MODELS/lifting.safetensors`, else the source tree's
/// `models/`.
pub fn default_model_path() -> std::path::PathBuf {
    std::env::var_os("GRASPLINE_MODELS")
        .map_or_else(
            || Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models"),
            std::path::PathBuf::from,
        )
        .join("lifting.safetensors")
}

/// The network: the image's features, the part's physics (which the
/// camera cannot see: the weight the grip must hold and the tip friction
/// it holds with) and the whole part's extent (which the view may cut:
/// [`WholePart`]) into a logit and the predicted margin.
#[derive(Debug)]
pub struct LiftingNet(PhysicsNet);

/// Reads the 2-channel image after closing; gives the held logit and the
/// margin.
const SHAPE: PhysicsNetShape = PhysicsNetShape {
    inputs: 2,
    hidden: 64,
    layers: 1,
    outputs: 2,
    scalars: SCALARS,
};

/// Numbers beside the picture: the physics, then the whole part.
const SCALARS: usize = PHYSICS_INPUTS + WHOLE_PART_INPUTS;

/// The numbers beside samples `idx`'s pictures, each seen in its mirror,
/// as the network's [N, SCALARS] input.
fn scalars_at(
    physics: &[Physics],
    parts: &[WholePart],
    idx: &[usize],
    mirrors: &[Mirror],
    device: &Device,
) -> candle_core::Result<Tensor> {
    let d: Vec<f32> = idx
        .iter()
        .zip(mirrors)
        .flat_map(|(&i, &m)| {
            let p = &physics[i];
            p.inputs().into_iter().chain(parts[i].inputs(p, m))
        })
        .collect();
    Tensor::from_vec(d, (idx.len(), SCALARS), device)
}

/// Refuses physics or parts lists that do not cover all `images`.
fn check_scalars(physics: &[Physics], parts: &[WholePart], images: usize) -> Result<(), NetError> {
    if physics.len() != images || parts.len() != images {
        return Err(NetError::Input(format!(
            "physics for {} and whole-part extents for {} of the {images} images",
            physics.len(),
            parts.len()
        )));
    }
    Ok(())
}

impl LiftingNet {
    /// Builds (or loads) the network of `width` first-layer channels.
    pub fn new(vb: VarBuilder<'_>, width: usize) -> candle_core::Result<Self> {
        PhysicsNet::new(&vb, width, SHAPE).map(Self)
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

    /// Images [N, 2, 64, 64] in [0, 1] and the numbers beside them
    /// [N, SCALARS] (physics, then the whole part) to [N, 2]: the held
    /// logit, then the predicted margin.
    pub fn forward(&self, x: &Tensor, physics: &Tensor) -> candle_core::Result<Tensor> {
        self.0.forward(x, physics)
    }
}

/// Weight of the margin's squared error beside the cross-entropy.
const MARGIN_WEIGHT: f64 = 0.5;

/// The margin target: -ln(utilisation), clipped to +-2 (a grasp loaded to
/// 7 times its capacity is as lost as one at 100 times).
fn margin_target(utilisation: f32) -> f32 {
    (-utilisation.max(1e-6).ln()).clamp(-2.0, 2.0)
}

/// The Closing network's predicted images after closing for the training
/// split (packed like its `input`), and the whole part moved by its
/// predicted motion, drawn instead of the simulator's for `share` of the
/// samples in each training step: when serving, the Lifting network sees
/// predictions, whose errors it should have met. Validation keeps the
/// simulator's.
#[derive(Debug, Clone, Copy)]
pub struct PredictedMix<'a> {
    /// The predicted images, one per training sample.
    pub images: &'a [u8],
    /// The whole part after the predicted motion, one per training sample.
    pub parts: &'a [WholePart],
    /// Share of training draws that take the predicted image, in [0, 1].
    pub share: f64,
}

/// Trains on `dir`'s train split, with `mix` of predicted images if given,
/// from seeded random weights or from the Lifting weights file `from`
/// (same width; [`weights::warm_start`]).
pub fn train(
    dir: &Path,
    width: usize,
    config: &TrainConfig,
    mix: Option<PredictedMix<'_>>,
    from: Option<&Path>,
    progress: &dyn Fn(usize, usize, usize),
) -> Result<(VarMap, History), NetError> {
    let split = Split::open(dir, "train")?;
    let (inputs, shape) = split.u8s("input")?;
    if shape != [2, SIDE, SIDE] {
        return Err(NetError::Input(format!(
            "{}: inputs are {shape:?}, the Lifting network reads [2, {SIDE}, {SIDE}]",
            dir.display()
        )));
    }
    let (labels, _) = split.u8s("label")?;
    let physics = Physics::of_split(&split, dir, "Lifting")?;
    let parts = WholePart::of_split(&split, dir, "part_com")?;
    let (utilisation, _) = split.f32s("utilisation")?;
    let groups = split.u64s("object_id")?;
    if let Some(m) = mix
        && (m.images.len() != inputs.len()
            || m.parts.len() != parts.len()
            || !(0.0..=1.0).contains(&m.share))
    {
        return Err(NetError::Input(format!(
            "{}: {} predicted image bytes and {} parts for {} input bytes and {} samples, share {} (want equal sizes, share in [0, 1])",
            dir.display(),
            m.images.len(),
            m.parts.len(),
            inputs.len(),
            parts.len(),
            m.share
        )));
    }
    let device = Device::Cpu;
    let vars = VarMap::new();
    let net = LiftingNet::new(VarBuilder::from_varmap(&vars, DType::F32, &device), width)?;
    match from {
        Some(path) => weights::warm_start(&vars, path, TRAIN_COMMAND)?,
        None => weights::seeded_init(&vars, config.seed)?,
    }
    let loss = |idx: &[usize], step: Option<u64>| -> Result<Tensor, NetError> {
        // The label is mirror-invariant; validation sees the samples as drawn.
        let mirrors: Vec<Mirror> = idx
            .iter()
            .map(|&i| step.map_or_else(Mirror::default, |s| Mirror::draw(config.seed, s, i)))
            .collect();
        // Each sample's whole part from the source its picture came from.
        let drawn: Vec<WholePart> = idx
            .iter()
            .map(|&i| match (mix, step) {
                (Some(m), Some(s)) if picks_other(m.share, config.seed, s, i) => m.parts[i],
                _ => parts[i],
            })
            .collect();
        let local: Vec<usize> = (0..idx.len()).collect();
        let at: Vec<Physics> = idx.iter().map(|&i| physics[i]).collect();
        let d = scalars_at(&at, &drawn, &local, &mirrors, &device)?;
        let x = match (mix, step) {
            (Some(m), Some(s)) => batch_mixed(
                inputs,
                (m.images, m.share),
                config.seed,
                s,
                idx,
                &mirrors,
                &device,
            )?,
            _ => batch_mirrored(inputs, idx, &mirrors, &device)?,
        };
        let out = net.forward(&x, &d)?;
        let held: Vec<f32> = idx.iter().map(|&i| labels[i] as f32).collect();
        let held = Tensor::from_vec(held, idx.len(), &device)?;
        let margin: Vec<f32> = idx.iter().map(|&i| margin_target(utilisation[i])).collect();
        let margin = Tensor::from_vec(margin, idx.len(), &device)?;
        let bce = bce_with_logits(&out.narrow(1, 0, 1)?.squeeze(1)?, &held)?;
        let mse = (out.narrow(1, 1, 1)?.squeeze(1)? - margin)?
            .sqr()?
            .mean_all()?;
        Ok((bce + (mse * MARGIN_WEIGHT)?)?)
    };
    let history = fit(&vars, &groups, config, &loss, progress)?;
    Ok((vars, history))
}

/// The trained network, ready to serve.
#[derive(Debug)]
pub struct LiftingModel {
    net: LiftingNet,
    /// The mirror images each prediction averages over.
    views: Vec<Mirror>,
    device: Device,
}

impl LiftingModel {
    /// Loads weights at the width they were trained at, refusing a file
    /// on other terms or that does not fit the network.
    pub fn load(path: &Path) -> Result<Self, NetError> {
        let device = Device::Cpu;
        let file = weights::WeightsFile::open(path, &device)?;
        file.check(&terms())?;
        let net = LiftingNet::new(file.vars.clone(), file.width("", TRAIN_COMMAND)?)
            .map_err(|e| weights::refused(path, e, TRAIN_COMMAND))?;
        Self::serving(net, device)
    }

    /// Wraps a freshly trained network.
    pub fn from_vars(vars: &VarMap, width: usize) -> Result<Self, NetError> {
        let device = Device::Cpu;
        let net = LiftingNet::new(VarBuilder::from_varmap(vars, DType::F32, &device), width)?;
        Self::serving(net, device)
    }

    fn serving(net: LiftingNet, device: Device) -> Result<Self, NetError> {
        Ok(Self {
            net: net.frozen()?,
            views: Mirror::first(SERVED_VIEWS).to_vec(),
            device,
        })
    }

    /// Averages each prediction's logit over `views` instead of the served
    /// ones ([`SERVED_VIEWS`]): one forward pass each (an empty list keeps
    /// them).
    pub fn with_views(mut self, views: &[Mirror]) -> Self {
        if !views.is_empty() {
            self.views = views.to_vec();
        }
        self
    }

    /// The mirror images each prediction averages over.
    pub fn views(&self) -> &[Mirror] {
        &self.views
    }

    /// Probability that the part stays, per image, part physics and whole
    /// part after closing (one batch).
    pub fn predict(
        &self,
        batch: &[&TwoChannelImage],
        physics: &[Physics],
        parts: &[WholePart],
    ) -> Result<Vec<f32>, NetError> {
        let bytes = pack(batch, "Lifting")?;
        let idx: Vec<usize> = (0..batch.len()).collect();
        self.predict_bytes(&bytes, physics, parts, &idx)
    }

    /// Probabilities for samples `idx` of packed U8 images with per-sample
    /// `physics` and whole `parts` (indexed like the images), computed a
    /// few samples at a time ([`served_pieces`]).
    pub fn predict_bytes(
        &self,
        bytes: &[u8],
        physics: &[Physics],
        parts: &[WholePart],
        idx: &[usize],
    ) -> Result<Vec<f32>, NetError> {
        check_scalars(physics, parts, bytes.len() / (2 * SIDE * SIDE))?;
        let mut p = Vec::with_capacity(idx.len());
        for piece in served_pieces(idx) {
            p.extend(self.predict_piece(bytes, physics, parts, piece)?);
        }
        Ok(p)
    }

    fn predict_piece(
        &self,
        bytes: &[u8],
        physics: &[Physics],
        parts: &[WholePart],
        idx: &[usize],
    ) -> Result<Vec<f32>, NetError> {
        // Staying is the same in every mirror: the logit needs no mapping
        // back, but the centre of mass beside the picture moves with it.
        let out = mean_over_mirrors(
            bytes,
            idx,
            &self.views,
            &self.device,
            &|x, m| {
                let d = scalars_at(physics, parts, idx, &vec![m; idx.len()], &self.device)?;
                self.net.forward(x, &d)
            },
            &|_, _| {},
        )?;
        Ok(out.iter().map(|o| 1.0 / (1.0 + (-o[0]).exp())).collect())
    }
}

/// Held or not (probability 0.5 or more) for each of packed images
/// `bytes` (N x 2 x 64 x 64) of parts of `physics` and whole `parts`.
pub fn decide(
    model: &LiftingModel,
    bytes: &[u8],
    physics: &[Physics],
    parts: &[WholePart],
) -> Result<Vec<bool>, NetError> {
    let idx: Vec<usize> = (0..bytes.len() / (2 * SIDE * SIDE)).collect();
    let mut said = Vec::with_capacity(idx.len());
    for chunk in idx.chunks(64) {
        said.extend(
            model
                .predict_bytes(bytes, physics, parts, chunk)?
                .into_iter()
                .map(|p| p >= 0.5),
        );
    }
    Ok(said)
}

/// The confusion of held / slipped of `model` on packed images `bytes`
/// of parts of `physics` and whole `parts` against `labels`.
pub fn confusion(
    model: &LiftingModel,
    bytes: &[u8],
    physics: &[Physics],
    parts: &[WholePart],
    labels: &[u8],
) -> Result<Confusion, NetError> {
    let mut c = Confusion::default();
    for (&label, said) in labels.iter().zip(decide(model, bytes, physics, parts)?) {
        c.add(label == 1, said);
    }
    Ok(c)
}
