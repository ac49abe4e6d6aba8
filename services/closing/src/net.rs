//! The Closing network: a small strided-convolution encoder from the
//! 2-channel image after lowering to five numbers (closed logit, final
//! width, the part's shift x and y and its turn), trained on the
//! simulator's closing dataset.
//!
//! Loss: binary cross-entropy on closed / pushed out, plus mean squared
//! error on the width and motion, each scaled to about unit range (width
//! by b_max, shift by 1 cm, turn by 0.5 rad). The image after closing is a
//! deterministic function of these numbers for a rigid part, so fitting
//! them fits the image; a pixel loss would spend its capacity redrawing
//! what did not move.

use std::path::Path;

use candle_core::{D, DType, Device, Module, Tensor};
use candle_nn::{Linear, VarBuilder, VarMap, linear};
use graspline_geometry::math::Real;
use graspline_nets::data::Split;
use graspline_nets::encoder::{Encoder, batch, pack};
use graspline_nets::train::{History, TrainConfig, bce_with_logits, fit};
use graspline_nets::{NetError, weights};
use graspline_proto::TwoChannelImage;

use crate::after::ClosingOutcome;

pub use graspline_nets::encoder::SIDE;
const WIDTH_SCALE: f32 = 0.08;
const SHIFT_SCALE: f32 = 0.01;
const TURN_SCALE: f32 = 0.5;
/// The command that makes the committed weights.
pub const TRAIN_COMMAND: &str = "graspline train closing";

/// First-layer channels of the shipped weights (the files do not record
/// it; `graspline train` takes `--width`, 16 by default).
pub const DEFAULT_WIDTH: usize = 16;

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
#[derive(Debug)]
pub struct ClosingNet {
    encoder: Encoder,
    hidden: Linear,
    head: Linear,
}

impl ClosingNet {
    /// Builds (or loads, from a file's var builder) the network of `width`
    /// channels in the first layer.
    pub fn new(vb: VarBuilder<'_>, width: usize) -> candle_core::Result<Self> {
        Ok(Self {
            encoder: Encoder::new(&vb, width)?,
            hidden: linear(Encoder::features(width), 128, vb.pp("fc"))?,
            head: linear(128, 5, vb.pp("head"))?,
        })
    }

    /// Multiply-adds of one forward pass for one candidate.
    pub fn multiply_adds(width: usize) -> usize {
        Encoder::multiply_adds(width) + Encoder::features(width) * 128 + 128 * 5
    }

    /// [N, 2, 64, 64] in [0, 1] to [N, 5].
    pub fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let h = self.encoder.forward(x)?;
        self.head.forward(&self.hidden.forward(&h)?.relu()?)
    }
}

/// Trains on `dir`'s train split; returns the variables and the history.
pub fn train(
    dir: &Path,
    width: usize,
    config: &TrainConfig,
    progress: &dyn Fn(usize, usize, usize),
) -> Result<(VarMap, History), NetError> {
    let split = Split::open(dir, "train")?;
    let (inputs, shape) = split.u8s("input")?;
    if shape != [2, SIDE, SIDE] {
        return Err(NetError::Input(format!(
            "{}: inputs are {shape:?}, the Closing network reads [2, {SIDE}, {SIDE}]",
            dir.display()
        )));
    }
    let (labels, _) = split.u8s("label")?;
    let (outcome, _) = split.f32s("outcome")?;
    let device = Device::Cpu;
    let vars = VarMap::new();
    let net = ClosingNet::new(VarBuilder::from_varmap(&vars, DType::F32, &device), width)?;
    weights::seeded_init(&vars, config.seed)?;
    let loss = |idx: &[usize], _training: bool| -> Result<Tensor, NetError> {
        let x = batch(inputs, idx, &device)?;
        let out = net.forward(&x)?;
        let closed: Vec<f32> = idx.iter().map(|&i| labels[i] as f32).collect();
        let targets: Vec<f32> = idx
            .iter()
            .flat_map(|&i| {
                let o = &outcome[i * 4..i * 4 + 4];
                [
                    o[0] / WIDTH_SCALE,
                    o[1] / SHIFT_SCALE,
                    o[2] / SHIFT_SCALE,
                    o[3] / TURN_SCALE,
                ]
            })
            .collect();
        let closed = Tensor::from_vec(closed, idx.len(), &device)?;
        let targets = Tensor::from_vec(targets, (idx.len(), 4), &device)?;
        let logit = out.narrow(1, 0, 1)?.squeeze(1)?;
        let bce = bce_with_logits(&logit, &closed)?;
        let mse = (out.narrow(1, 1, 4)? - targets)?.sqr()?.mean_all()?;
        Ok((bce + mse)?)
    };
    let history = fit(&vars, split.len, config, &loss, progress)?;
    Ok((vars, history))
}

/// The trained network, ready to serve.
#[derive(Debug)]
pub struct ClosingModel {
    net: ClosingNet,
    device: Device,
}

impl ClosingModel {
    /// Loads weights, refusing a file that does not fit the network.
    pub fn load(path: &Path, width: usize) -> Result<Self, NetError> {
        let device = Device::Cpu;
        let vb = weights::load(path, &device)?;
        let net =
            ClosingNet::new(vb, width).map_err(|e| weights::refused(path, e, TRAIN_COMMAND))?;
        Ok(Self { net, device })
    }

    /// Wraps a freshly trained network.
    pub fn from_vars(vars: &VarMap, width: usize) -> Result<Self, NetError> {
        let device = Device::Cpu;
        let net = ClosingNet::new(VarBuilder::from_varmap(vars, DType::F32, &device), width)?;
        Ok(Self { net, device })
    }

    /// The outcome for each image (one batch).
    pub fn predict(&self, batch: &[&TwoChannelImage]) -> Result<Vec<ClosingOutcome>, NetError> {
        let bytes = pack(batch, "Closing")?;
        let idx: Vec<usize> = (0..batch.len()).collect();
        self.predict_bytes(&bytes, &idx)
    }

    /// The outcome for samples `idx` of packed U8 images.
    pub fn predict_bytes(
        &self,
        bytes: &[u8],
        idx: &[usize],
    ) -> Result<Vec<ClosingOutcome>, NetError> {
        if idx.is_empty() {
            return Ok(Vec::new());
        }
        let out = self.net.forward(&batch(bytes, idx, &self.device)?)?;
        let p = candle_nn::ops::sigmoid(&out.narrow(1, 0, 1)?)?.squeeze(D::Minus1)?;
        let p: Vec<f32> = p.to_vec1()?;
        let rest: Vec<Vec<f32>> = out.narrow(1, 1, 4)?.to_vec2()?;
        Ok(p.iter()
            .zip(rest)
            .map(|(&p, r)| ClosingOutcome {
                closed: p >= 0.5,
                p_closed: p as Real,
                width_m: (r[0] * WIDTH_SCALE).max(0.0),
                shift_m: [r[1] * SHIFT_SCALE, r[2] * SHIFT_SCALE],
                turn_rad: r[3] * TURN_SCALE,
            })
            .collect())
    }
}
