//! The convolutional encoder both networks use, and the batching of
//! 2-channel images into its input.

use candle_core::{Device, Module, Tensor};
use candle_nn::{Conv2d, Conv2dConfig, VarBuilder, conv2d};

use crate::NetError;

/// Input side in pixels.
pub const SIDE: usize = 64;

/// Four stride-2 convolutions (w, 2w, 4w, 4w channels; 64 -> 4 px), ReLU,
/// flattened. Variables `c1`..`c4`.
#[derive(Debug)]
pub struct Encoder {
    convs: Vec<Conv2d>,
}

impl Encoder {
    /// `width` channels in the first layer.
    pub fn new(vb: &VarBuilder<'_>, width: usize) -> candle_core::Result<Self> {
        let cfg = |padding| Conv2dConfig {
            padding,
            stride: 2,
            ..Conv2dConfig::default()
        };
        let w = width;
        Ok(Self {
            convs: vec![
                conv2d(2, w, 5, cfg(2), vb.pp("c1"))?,
                conv2d(w, 2 * w, 3, cfg(1), vb.pp("c2"))?,
                conv2d(2 * w, 4 * w, 3, cfg(1), vb.pp("c3"))?,
                conv2d(4 * w, 4 * w, 3, cfg(1), vb.pp("c4"))?,
            ],
        })
    }

    /// Features per sample.
    pub fn features(width: usize) -> usize {
        4 * width * (SIDE / 16) * (SIDE / 16)
    }

    /// Multiply-adds for one sample.
    pub fn multiply_adds(width: usize) -> usize {
        let w = width;
        // (output side, out channels, in channels x kernel area) per layer.
        [
            (SIDE / 2, w, 2 * 25),
            (SIDE / 4, 2 * w, w * 9),
            (SIDE / 8, 4 * w, 2 * w * 9),
            (SIDE / 16, 4 * w, 4 * w * 9),
        ]
        .iter()
        .map(|&(s, o, k)| s * s * o * k)
        .sum()
    }

    /// [N, 2, 64, 64] in [0, 1] to [N, features].
    pub fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let mut h = x.clone();
        for c in &self.convs {
            h = c.forward(&h)?.relu()?;
        }
        h.flatten_from(1)
    }
}

/// Samples `idx` of packed U8 images (N x 2 x 64 x 64) as an input tensor
/// in [0, 1].
pub fn batch(bytes: &[u8], idx: &[usize], device: &Device) -> candle_core::Result<Tensor> {
    let per = 2 * SIDE * SIDE;
    let data: Vec<f32> = idx
        .iter()
        .flat_map(|&i| {
            bytes[i * per..(i + 1) * per]
                .iter()
                .map(|&b| b as f32 / 255.0)
        })
        .collect();
    Tensor::from_vec(data, (idx.len(), 2, SIDE, SIDE), device)
}

/// Packs images for [`batch`], refusing any that is not 64 x 64.
pub fn pack(
    images: &[&graspline_proto::TwoChannelImage],
    network: &str,
) -> Result<Vec<u8>, NetError> {
    let mut bytes = Vec::with_capacity(images.len() * 2 * SIDE * SIDE);
    for (k, im) in images.iter().enumerate() {
        if im.width() as usize != SIDE || im.height() as usize != SIDE {
            return Err(NetError::Input(format!(
                "image {k} is {} x {} px, the {network} network reads {SIDE} x {SIDE}",
                im.width(),
                im.height()
            )));
        }
        bytes.extend_from_slice(im.as_bytes());
    }
    Ok(bytes)
}

/// Matthews correlation coefficient of a confusion matrix (0 when a
/// margin is empty).
pub fn mcc(tp: u32, fp: u32, fn_: u32, tn: u32) -> f64 {
    let (tp, fp, fn_, tn) = (tp as f64, fp as f64, fn_ as f64, tn as f64);
    let d = ((tp + fp) * (tp + fn_) * (tn + fp) * (tn + fn_)).sqrt();
    if d == 0.0 {
        0.0
    } else {
        (tp * tn - fp * fn_) / d
    }
}
