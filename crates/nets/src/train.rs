//! The training loop both networks use: seeded shuffles, a validation
//! split, AdamW, early stopping on the validation loss (the best weights
//! are kept), and a PNG of the loss curves.

use std::path::Path;

use candle_core::Tensor;
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarMap};
use image::{Rgb, RgbImage};
use imageproc::drawing::draw_line_segment_mut;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use crate::NetError;

/// Training settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrainConfig {
    /// Most passes over the training samples.
    pub epochs: usize,
    /// Samples per step.
    pub batch: usize,
    /// AdamW learning rate.
    pub learning_rate: f64,
    /// Epochs without a better validation loss before stopping.
    pub patience: usize,
    /// Share of the training split held out for validation.
    pub validation: f64,
    /// Seed of the split and the shuffles.
    pub seed: u64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            epochs: 12,
            batch: 64,
            learning_rate: 2e-3,
            patience: 3,
            validation: 0.1,
            seed: 1,
        }
    }
}

/// Loss per epoch, and the epoch whose weights were kept.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct History {
    /// Mean training loss per epoch.
    pub train: Vec<f32>,
    /// Mean validation loss per epoch.
    pub validation: Vec<f32>,
    /// Index of the kept epoch.
    pub best: usize,
}

/// Mean binary cross-entropy of `logits` against 0/1 `targets`, in the
/// stable form max(x, 0) - x y + ln(1 + e^-|x|): candle 0.11's
/// `binary_cross_entropy_with_logit` takes the log of a sigmoid, which
/// underflows to -inf for confident logits (the Lifting network's loss
/// turned NaN in its sixth epoch that way).
pub fn bce_with_logits(logits: &Tensor, targets: &Tensor) -> candle_core::Result<Tensor> {
    let soft = (logits.abs()?.neg()?.exp()? + 1.0)?.log()?;
    ((logits.relu()? - (logits * targets)?)? + soft)?.mean_all()
}

/// The loss of a batch of sample indices (`training`: dropout and the
/// like on).
pub type BatchLoss<'a> = dyn Fn(&[usize], bool) -> Result<Tensor, NetError> + 'a;

/// Trains `vars` on samples `0..n`; `progress(epoch, done, total)` after
/// each step.
pub fn fit(
    vars: &VarMap,
    n: usize,
    config: &TrainConfig,
    loss: &BatchLoss<'_>,
    progress: &dyn Fn(usize, usize, usize),
) -> Result<History, NetError> {
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let mut order: Vec<usize> = (0..n).collect();
    order.shuffle(&mut rng);
    let n_val =
        ((n as f64 * config.validation).round() as usize).clamp(1, n.saturating_sub(1).max(1));
    let (val, train) = order.split_at(n_val);
    let mut train = train.to_vec();
    let mut opt = AdamW::new(
        vars.all_vars(),
        ParamsAdamW {
            lr: config.learning_rate,
            weight_decay: 1e-4,
            ..ParamsAdamW::default()
        },
    )?;
    let mut history = History::default();
    let mut best: Option<(f32, Vec<(String, Tensor)>)> = None;
    let steps = train.len().div_ceil(config.batch.max(1));
    for epoch in 0..config.epochs {
        train.shuffle(&mut rng);
        let mut sum = 0.0;
        for (k, chunk) in train.chunks(config.batch.max(1)).enumerate() {
            let l = loss(chunk, true)?;
            opt.backward_step(&l)?;
            sum += l.to_scalar::<f32>()? * chunk.len() as f32;
            progress(epoch, k + 1, steps);
        }
        history.train.push(sum / train.len().max(1) as f32);
        let mut vsum = 0.0;
        for chunk in val.chunks(config.batch.max(1)) {
            vsum += loss(chunk, false)?.to_scalar::<f32>()? * chunk.len() as f32;
        }
        let v = vsum / val.len().max(1) as f32;
        history.validation.push(v);
        if best.as_ref().is_none_or(|(b, _)| v < *b) {
            history.best = epoch;
            best = Some((v, snapshot(vars)?));
        } else if epoch - history.best >= config.patience {
            break;
        }
    }
    if let Some((_, weights)) = best {
        let data = vars
            .data()
            .lock()
            .expect("the var map lock is not poisoned");
        for (name, value) in weights {
            data[&name].set(&value)?;
        }
    }
    Ok(history)
}

fn snapshot(vars: &VarMap) -> Result<Vec<(String, Tensor)>, NetError> {
    let data = vars
        .data()
        .lock()
        .expect("the var map lock is not poisoned");
    data.iter()
        .map(|(n, v)| Ok((n.clone(), v.as_tensor().copy()?)))
        .collect()
}

/// The loss curves as a PNG: training in blue, validation in orange, the
/// kept epoch marked by a grey line; log scale.
pub fn loss_curve(history: &History, path: &Path) -> Result<(), NetError> {
    let (w, h, pad) = (480u32, 320u32, 30.0f32);
    let mut img = RgbImage::from_pixel(w, h, Rgb([255, 255, 255]));
    let all: Vec<f32> = history
        .train
        .iter()
        .chain(&history.validation)
        .map(|v| v.max(1e-9).ln())
        .collect();
    if all.is_empty() {
        return Ok(());
    }
    let (lo, hi) = all
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        });
    let span = (hi - lo).max(1e-6);
    let epochs = history.train.len().max(2) - 1;
    let x = |e: usize| pad + e as f32 / epochs as f32 * (w as f32 - 2.0 * pad);
    let y = |v: f32| h as f32 - pad - (v.max(1e-9).ln() - lo) / span * (h as f32 - 2.0 * pad);
    let axis = Rgb([0, 0, 0]);
    draw_line_segment_mut(
        &mut img,
        (pad, h as f32 - pad),
        (w as f32 - pad, h as f32 - pad),
        axis,
    );
    draw_line_segment_mut(&mut img, (pad, pad), (pad, h as f32 - pad), axis);
    let best = x(history.best);
    draw_line_segment_mut(
        &mut img,
        (best, pad),
        (best, h as f32 - pad),
        Rgb([180, 180, 180]),
    );
    for (series, colour) in [
        (&history.train, Rgb([31, 119, 180])),
        (&history.validation, Rgb([255, 127, 14])),
    ] {
        for (e, pair) in series.windows(2).enumerate() {
            draw_line_segment_mut(&mut img, (x(e), y(pair[0])), (x(e + 1), y(pair[1])), colour);
        }
    }
    img.save(path).map_err(|e| NetError::File {
        path: path.display().to_string(),
        reason: e.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn the_stable_cross_entropy_matches_the_textbook_one_and_stays_finite() {
        let d = Device::Cpu;
        let x = Tensor::new(&[0.3f32, -1.2, 2.0], &d).unwrap();
        let y = Tensor::new(&[1.0f32, 0.0, 0.0], &d).unwrap();
        let got = bce_with_logits(&x, &y).unwrap().to_scalar::<f32>().unwrap();
        let p = |v: f32| 1.0 / (1.0 + (-v).exp());
        let want = -((p(0.3)).ln() + (1.0 - p(-1.2)).ln() + (1.0 - p(2.0)).ln()) / 3.0;
        assert!((got - want).abs() < 1e-5, "{got} vs {want}");
        let extreme = Tensor::new(&[200.0f32, -200.0], &d).unwrap();
        let wrong = Tensor::new(&[0.0f32, 1.0], &d).unwrap();
        let l = bce_with_logits(&extreme, &wrong)
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert!((l - 200.0).abs() < 1e-3, "{l}");
    }
}
