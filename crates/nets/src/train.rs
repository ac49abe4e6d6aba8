//! The training loop both networks use: seeded shuffles, a validation
//! split, AdamW with the learning rate halved (by default) after each
//! epoch that does not improve the validation loss, early stopping on it
//! (the best weights are kept), and a PNG of the loss curves.

use std::path::Path;
use std::time::Instant;

use candle_core::backprop::GradStore;
use candle_core::{Tensor, Var};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarMap};
use image::{Rgb, RgbImage};
use imageproc::drawing::draw_line_segment_mut;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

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
    /// Epochs without a better validation loss before stopping (each of
    /// them scales the learning rate by `lr_decay`).
    pub patience: usize,
    /// Factor on the learning rate after an epoch that did not improve
    /// the validation loss (1 keeps it), under [`Schedule::Plateau`].
    pub lr_decay: f64,
    /// How the learning rate changes over the run.
    pub schedule: Schedule,
    /// Share of the training split held out for validation.
    pub validation: f64,
    /// Seed of the split and the shuffles.
    pub seed: u64,
    /// Stop before an epoch that, at the mean pace of the epochs so far,
    /// would end after this instant (the first epoch always runs). A run
    /// cut short this way depends on the machine's speed; `History`
    /// says so, and `epochs` set to the epochs it ran reproduces it.
    pub deadline: Option<Instant>,
    /// Pieces each batch is cut into, each run forward and backward on a
    /// thread of its own and the gradients summed, weighed by the pieces'
    /// sizes: the step of the whole batch (every loss here is a mean over
    /// samples and the augmentation is drawn per sample), to the float
    /// rounding. Why: candle 0.11 spreads one small network's kernels over
    /// two cores no faster than it runs them on one, while two pieces on
    /// two threads run side by side (the Closing network: 1.4x the
    /// samples per second on the full set, 1.6x on a small one; RESULTS.md
    /// "Session 17"). A count, not the machine's cores, so that the
    /// rounding, and with it the weights a seed gives, does not depend on
    /// the machine; 1 gives the weights of the code before it, bit for bit.
    pub shards: usize,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            epochs: 12,
            batch: 64,
            learning_rate: 2e-3,
            patience: 4,
            lr_decay: 0.5,
            schedule: Schedule::Plateau,
            validation: 0.1,
            seed: 1,
            deadline: None,
            shards: 2,
        }
    }
}

/// How the learning rate changes over a run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum Schedule {
    /// Constant, scaled by `lr_decay` after each epoch that did not
    /// improve the validation loss.
    #[default]
    Plateau,
    /// From the learning rate down to zero over all `epochs`' steps along
    /// half a cosine (`lr_decay` unused). Why: under `Plateau` the Closing
    /// network's losses fell most in the epochs right after a decay (0.84
    /// -> 0.78 and 0.72 -> 0.69 train), as if the constant rate held the
    /// fit back; on the same recipe this ends at a lower validation loss
    /// (0.699 against 0.718) but the same scores (RESULTS.md, session
    /// 14). A run cut short by the deadline ends above zero, and `epochs`
    /// set to the epochs it ran does not reproduce it (the schedule spans
    /// `epochs`).
    Cosine,
}

impl Schedule {
    /// The rate for step `step` of `total` under a base rate `lr`.
    fn rate(self, lr: f64, step: u64, total: u64) -> f64 {
        match self {
            Self::Plateau => lr,
            Self::Cosine => {
                let done = step as f64 / total.max(1) as f64;
                0.5 * lr * (1.0 + (std::f64::consts::PI * done.min(1.0)).cos())
            }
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
    /// Whether it stopped because the next epoch would have ended past
    /// the deadline.
    pub out_of_time: bool,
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

/// The loss of a batch of sample indices; `Some(step)` while training
/// (augmentation on, seeded by the step), `None` for validation. Called
/// from several threads at once, on disjoint pieces of one batch
/// ([`TrainConfig::shards`]); the mean over the samples.
pub type BatchLoss<'a> = dyn Fn(&[usize], Option<u64>) -> Result<Tensor, NetError> + Sync + 'a;

/// Trains `vars` on the samples `0..groups.len()`; `groups[i]` is the
/// part sample `i` was drawn from, and validation holds out whole parts
/// (samples of one part look alike, so a validation split drawn across
/// them measures memory, not generalisation to unseen parts). The train
/// loss closure gets the step number for seeded augmentation.
/// `progress(epoch, done, total)` after each step.
pub fn fit(
    vars: &VarMap,
    groups: &[u64],
    config: &TrainConfig,
    loss: &BatchLoss<'_>,
    progress: &dyn Fn(usize, usize, usize),
) -> Result<History, NetError> {
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let (val, mut train) = split_by_group(groups, config.validation, &mut rng);
    let mut opt = AdamW::new(
        vars.all_vars(),
        ParamsAdamW {
            lr: config.learning_rate,
            weight_decay: 1e-4,
            ..ParamsAdamW::default()
        },
    )?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(config.shards.max(1))
        .thread_name(|i| format!("train-shard-{i}"))
        .build()?;
    let vars_list = vars.all_vars();
    let mut history = History::default();
    let mut best: Option<(f32, Vec<(String, Tensor)>)> = None;
    let steps = train.len().div_ceil(config.batch.max(1));
    let mut step = 0u64;
    let total_steps = (steps * config.epochs) as u64;
    let started = Instant::now();
    for epoch in 0..config.epochs {
        if let (Some(deadline), true) = (config.deadline, epoch > 0) {
            let pace = started.elapsed() / epoch as u32;
            if Instant::now() + pace > deadline {
                history.out_of_time = true;
                break;
            }
        }
        train.shuffle(&mut rng);
        let mut sum = 0.0;
        for (k, chunk) in train.chunks(config.batch.max(1)).enumerate() {
            if config.schedule == Schedule::Cosine {
                let lr = config
                    .schedule
                    .rate(config.learning_rate, step, total_steps);
                opt.set_learning_rate(lr);
            }
            let (l, grads) = sharded_step(
                &pool,
                &pieces(chunk, config.shards),
                chunk.len(),
                step,
                loss,
                &vars_list,
            )?;
            step += 1;
            opt.step(&grads)?;
            sum += l * chunk.len() as f32;
            progress(epoch, k + 1, steps);
        }
        history.train.push(sum / train.len().max(1) as f32);
        let mut vsum = 0.0;
        for chunk in val.chunks(config.batch.max(1)) {
            let losses: Vec<Result<f32, NetError>> = pool.install(|| {
                pieces(chunk, config.shards)
                    .par_iter()
                    .map(|p| Ok(loss(p, None)?.to_scalar::<f32>()? * p.len() as f32))
                    .collect()
            });
            for l in losses {
                vsum += l?;
            }
        }
        let v = vsum / val.len().max(1) as f32;
        history.validation.push(v);
        if best.as_ref().is_none_or(|(b, _)| v < *b) {
            history.best = epoch;
            best = Some((v, snapshot(vars)?));
        } else if epoch - history.best >= config.patience {
            break;
        } else if config.schedule == Schedule::Plateau {
            // The validation loss wanders at this step size (measured on
            // the Lifting network: +-0.02 from epoch to epoch): smaller
            // steps settle into the minimum the epoch overshot.
            opt.set_learning_rate(opt.learning_rate() * config.lr_decay);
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

/// Keeps candle's kernels on the thread that calls them (no GEMM threads,
/// no pool of candle's own), so that the pieces of a batch
/// ([`TrainConfig::shards`]) run side by side: candle 0.11 reads these
/// variables on every matrix product and when it starts its pool, and
/// two threads calling into that pool queue for it. Without this call
/// training still works, more slowly.
///
/// # Safety
/// Sets environment variables: call before the process starts any other
/// thread (first thing in `main`).
pub unsafe fn kernels_on_calling_thread() {
    for var in ["RAYON_NUM_THREADS", "CANDLE_NUM_THREADS"] {
        // SAFETY: the caller guarantees no other thread reads or writes
        // the environment now.
        unsafe { std::env::set_var(var, "1") };
    }
}

/// `chunk` cut into `shards` pieces of near-equal size (the last one
/// shorter), none empty.
fn pieces(chunk: &[usize], shards: usize) -> Vec<&[usize]> {
    chunk
        .chunks(chunk.len().div_ceil(shards.max(1)).max(1))
        .collect()
}

/// One training step's loss (the batch's mean) and gradients of `vars`,
/// from `pieces` of a batch of `n` samples run side by side on `pool`,
/// each piece's loss weighed by its share of the batch before its
/// backward pass so the gradients add up to the batch's. Summed in the
/// pieces' order: the same numbers on every run.
fn sharded_step(
    pool: &rayon::ThreadPool,
    pieces: &[&[usize]],
    n: usize,
    step: u64,
    loss: &BatchLoss<'_>,
    vars: &[Var],
) -> Result<(f32, GradStore), NetError> {
    let parts: Vec<Result<(f32, GradStore), NetError>> = pool.install(|| {
        pieces
            .par_iter()
            .map(|p| {
                let l = (loss(p, Some(step))? * (p.len() as f64 / n as f64))?;
                Ok((l.to_scalar::<f32>()?, l.backward()?))
            })
            .collect()
    });
    let mut total = 0.0;
    let mut stores = Vec::with_capacity(parts.len());
    for part in parts {
        let (l, g) = part?;
        total += l;
        stores.push(g);
    }
    // The first piece's store (candle's stores cannot be made empty)
    // takes the others' gradients of the variables.
    let mut grads = stores.remove(0);
    for var in vars {
        for store in &stores {
            if let Some(g) = store.get(var) {
                let sum = match grads.get(var) {
                    Some(s) => (s + g)?,
                    None => g.clone(),
                };
                grads.insert(var, sum);
            }
        }
    }
    Ok((total, grads))
}

/// (validation, training) sample indices: whole groups, shuffled, held
/// out until `share` of the samples is reached (at least one sample and
/// one group left for training when there are two groups or more).
fn split_by_group(groups: &[u64], share: f64, rng: &mut ChaCha8Rng) -> (Vec<usize>, Vec<usize>) {
    let mut ids: Vec<u64> = groups.to_vec();
    ids.sort_unstable();
    ids.dedup();
    ids.shuffle(rng);
    let want = ((groups.len() as f64 * share).round() as usize).max(1);
    let mut held = std::collections::HashSet::new();
    let mut count = 0;
    for id in ids.iter().take(ids.len().saturating_sub(1).max(1)) {
        if count >= want {
            break;
        }
        held.insert(*id);
        count += groups.iter().filter(|g| *g == id).count();
    }
    let (mut val, mut train): (Vec<usize>, Vec<usize>) =
        (0..groups.len()).partition(|&i| held.contains(&groups[i]));
    if ids.len() < 2 {
        // One part only: fall back to a sample split.
        let mut all: Vec<usize> = (0..groups.len()).collect();
        all.shuffle(rng);
        let k = want.min(all.len().saturating_sub(1)).max(1).min(all.len());
        train = all.split_off(k);
        val = all;
    }
    train.shuffle(rng);
    (val, train)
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
    img.save_with_format(path, image::ImageFormat::Png)
        .map_err(|e| NetError::File {
            path: path.display().to_string(),
            reason: e.to_string(),
        })
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn the_cosine_schedule_falls_from_the_rate_to_zero() {
        let r = |s| Schedule::Cosine.rate(2e-3, s, 100);
        assert!((r(0) - 2e-3).abs() < 1e-12);
        assert!((r(50) - 1e-3).abs() < 1e-12);
        assert!(r(75) < r(50) && r(99) < r(75) && r(99) > 0.0);
        assert!(r(100).abs() < 1e-12 && r(130).abs() < 1e-12);
        assert_eq!(Schedule::Plateau.rate(2e-3, 50, 100), 2e-3);
    }

    #[test]
    fn a_deadline_stops_before_an_epoch_that_would_end_past_it() {
        let vars = VarMap::new();
        let w = vars
            .get(
                1,
                "w",
                candle_nn::Init::Const(1.0),
                candle_core::DType::F32,
                &Device::Cpu,
            )
            .unwrap();
        let loss = |_: &[usize], _: Option<u64>| Ok(w.sqr()?.sum_all()?);
        let groups: Vec<u64> = (0..20).collect();
        let passed = TrainConfig {
            epochs: 3,
            deadline: Some(Instant::now()),
            ..TrainConfig::default()
        };
        let h = fit(&vars, &groups, &passed, &loss, &|_, _, _| {}).unwrap();
        assert_eq!((h.train.len(), h.out_of_time), (1, true));
        let far = TrainConfig {
            deadline: Some(Instant::now() + std::time::Duration::from_secs(3600)),
            ..passed
        };
        let h = fit(&vars, &groups, &far, &loss, &|_, _, _| {}).unwrap();
        assert_eq!((h.train.len(), h.out_of_time), (3, false));
    }

    #[test]
    fn a_batch_cut_into_pieces_takes_the_step_of_the_whole_batch() {
        let d = Device::Cpu;
        // A least-squares fit whose samples pull the weights apart, so a
        // piece weighed wrong moves them elsewhere.
        let xs: Vec<[f32; 3]> = (0..50)
            .map(|i| {
                let t = i as f32;
                [t.sin(), (0.3 * t).cos(), 1.0]
            })
            .collect();
        let ys: Vec<f32> = xs
            .iter()
            .enumerate()
            .map(|(i, x)| 2.0 * x[0] - x[1] + 0.5 + if i % 3 == 0 { 1.0 } else { -0.4 })
            .collect();
        let run = |shards: usize| {
            let vars = VarMap::new();
            let w = vars
                .get(
                    3,
                    "w",
                    candle_nn::Init::Const(0.0),
                    candle_core::DType::F32,
                    &d,
                )
                .unwrap();
            let loss = |idx: &[usize], _: Option<u64>| -> Result<Tensor, NetError> {
                let x: Vec<f32> = idx.iter().flat_map(|&i| xs[i]).collect();
                let x = Tensor::from_vec(x, (idx.len(), 3), &d)?;
                let y: Vec<f32> = idx.iter().map(|&i| ys[i]).collect();
                let y = Tensor::from_vec(y, idx.len(), &d)?;
                let fit = x.matmul(&w.unsqueeze(1)?)?.squeeze(1)?;
                Ok((fit - y)?.sqr()?.mean_all()?)
            };
            let groups: Vec<u64> = (0..50).collect();
            // Batches of 10 in three pieces of 4, 4 and 2.
            let config = TrainConfig {
                epochs: 3,
                batch: 10,
                learning_rate: 0.05,
                shards,
                ..TrainConfig::default()
            };
            let h = fit(&vars, &groups, &config, &loss, &|_, _, _| {}).unwrap();
            (w.to_vec1::<f32>().unwrap(), h)
        };
        let (whole, h1) = run(1);
        let (cut, h3) = run(3);
        assert!(whole.iter().any(|v| v.abs() > 0.1), "it trained: {whole:?}");
        for (a, b) in whole.iter().zip(&cut) {
            assert!((a - b).abs() < 1e-5, "{whole:?} vs {cut:?}");
        }
        for (a, b) in h1
            .train
            .iter()
            .chain(&h1.validation)
            .zip(h3.train.iter().chain(&h3.validation))
        {
            assert!((a - b).abs() < 1e-5, "{h1:?} vs {h3:?}");
        }
    }

    #[test]
    fn validation_holds_out_whole_parts() {
        let groups: Vec<u64> = (0..1000).map(|i| i % 37).collect();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (val, train) = split_by_group(&groups, 0.1, &mut rng);
        assert_eq!(val.len() + train.len(), 1000);
        assert!((90..160).contains(&val.len()), "{}", val.len());
        let held: std::collections::HashSet<u64> = val.iter().map(|&i| groups[i]).collect();
        assert!(train.iter().all(|&i| !held.contains(&groups[i])));
        let (val, train) = split_by_group(&[5; 10], 0.2, &mut rng);
        assert_eq!((val.len(), train.len()), (2, 8));
    }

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
