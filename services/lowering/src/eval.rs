//! The paper's Tables 1 and 2 with our numbers: each optimiser and the
//! exact twin against the grid-search truth, on clean and on noisy patches.
//!
//! Truth is always the clean patch's (noise stands for a segmentation
//! error; the part did not change), by [`truth_grid`] on the patch world:
//! what lies outside the 51 x 51 patch is unknown to every method and
//! counts as free.

use std::time::Instant;

use graspline_geometry::GripperGeometry;
use graspline_geometry::math::Real;
use graspline_proto::BinaryMask;
use serde::Serialize;

use crate::bits::TipTable;
use crate::exact::{SearchGrid, decide, decide_on_grid};
use crate::noise::morph;
use crate::search::{Optimiser, Problem, SearchConfig, SearchError, search};

/// The exhaustive ground-truth grid: every degree, every 0.5 mm of t over
/// +-2 cm, and at each (theta, t) the exact smallest opening (so every b
/// is searched, not a b grid).
pub fn truth_grid() -> SearchGrid {
    SearchGrid {
        theta_step_rad: 1f32.to_radians(),
        t_step_m: 0.0005,
        t_max_m: 0.02,
    }
}

/// A method of the evaluation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Method {
    /// The Lowering Model with one optimiser.
    Model(Optimiser),
    /// The exact twin at the stage's grid.
    Exact,
}

impl Method {
    /// Every method, in table order.
    pub const ALL: [Method; 4] = [
        Method::Model(Optimiser::Gde3),
        Method::Model(Optimiser::Nsga2),
        Method::Model(Optimiser::Nsga3),
        Method::Exact,
    ];

    /// Name in the JSON.
    pub fn name(self) -> &'static str {
        match self {
            Method::Model(o) => o.name(),
            Method::Exact => "exact",
        }
    }
}

/// One row of the table.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Row {
    /// Method name.
    pub method: &'static str,
    /// On the morphed patches?
    pub noisy: bool,
    /// Lowerable, found lowerable.
    pub tp: u32,
    /// Not lowerable, found lowerable.
    pub fp: u32,
    /// Lowerable, not found.
    #[serde(rename = "fn")]
    pub fn_: u32,
    /// Not lowerable, not found.
    pub tn: u32,
    /// Matthews correlation coefficient.
    pub mcc: f64,
    /// Median time per candidate, ms, one thread.
    pub median_ms: f64,
    /// 99th percentile, ms.
    pub p99_ms: f64,
}

/// The whole evaluation.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// Patches evaluated.
    pub patches: usize,
    /// Patches the truth finds lowerable.
    pub truth_positives: usize,
    /// Patches where the patch truth and the simulator's whole-part truth
    /// agree (the part beyond the patch can block a pose the patch allows).
    pub part_truth_agrees: usize,
    /// One row per method and noise.
    pub results: Vec<Row>,
}

/// Matthews correlation of a confusion matrix (0 when a margin is empty).
pub fn mcc(tp: u32, fp: u32, fn_: u32, tn: u32) -> f64 {
    let (tp, fp, fn_, tn) = (tp as f64, fp as f64, fn_ as f64, tn as f64);
    let d = ((tp + fp) * (tp + fn_) * (tn + fp) * (tn + fn_)).sqrt();
    if d == 0.0 {
        0.0
    } else {
        (tp * tn - fp * fn_) / d
    }
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

/// One patch to evaluate.
#[derive(Debug, Clone)]
pub struct EvalPatch {
    /// The clean patch.
    pub patch: BinaryMask,
    /// Metres per pixel.
    pub m_per_px: Real,
    /// The simulator's whole-part truth, when known.
    pub part_truth: Option<bool>,
    /// Clearance the tips keep from its object pixel centres, m.
    pub clearance_m: Real,
}

/// Runs every method in `methods` on clean and noisy copies of `patches`;
/// `progress` is called once per (method, noise, patch). `table` holds the
/// model's tips at the patches' clearance ([`TipTable::for_clearance`]).
pub fn evaluate(
    patches: &[EvalPatch],
    table: &TipTable,
    geometry: &GripperGeometry,
    config: &SearchConfig,
    methods: &[Method],
    seed: u64,
    progress: &dyn Fn(),
) -> Result<Report, SearchError> {
    let truth: Vec<bool> = patches
        .iter()
        .map(|p| {
            decide_on_grid(&p.patch, p.m_per_px, geometry, &truth_grid(), p.clearance_m)
                .pose
                .is_some()
        })
        .collect();
    let noisy: Vec<BinaryMask> = patches
        .iter()
        .enumerate()
        .map(|(i, p)| morph(&p.patch, seed ^ (i as u64).wrapping_mul(0x9e37_79b9)))
        .collect::<Result<_, _>>()
        .expect("a valid patch morphs into one of the same size");
    let mut results = Vec::new();
    for &method in methods {
        for is_noisy in [false, true] {
            let (mut tp, mut fp, mut fn_, mut tn) = (0, 0, 0, 0);
            let mut times = Vec::with_capacity(patches.len());
            for (i, p) in patches.iter().enumerate() {
                let patch = if is_noisy { &noisy[i] } else { &p.patch };
                let t0 = Instant::now();
                let found = match method {
                    Method::Exact => decide(
                        patch,
                        p.m_per_px,
                        geometry,
                        &SearchGrid::default(),
                        p.clearance_m,
                    )
                    .pose
                    .is_some(),
                    Method::Model(optimiser) => {
                        // As the stage does: the guards' images, searched
                        // with the guards' geometry.
                        let guard = geometry.guarded(p.clearance_m);
                        // A patch the noise emptied cannot be searched: a
                        // candidate with nothing under it is not found.
                        match Problem::new(table, patch, p.m_per_px, &guard, config.t_max_m) {
                            Ok(problem) => search(&problem, optimiser, config, seed ^ i as u64)?
                                .pose
                                .is_some(),
                            Err(_) => false,
                        }
                    }
                };
                times.push(t0.elapsed().as_secs_f64() * 1e3);
                match (truth[i], found) {
                    (true, true) => tp += 1,
                    (false, true) => fp += 1,
                    (true, false) => fn_ += 1,
                    (false, false) => tn += 1,
                }
                progress();
            }
            times.sort_by(f64::total_cmp);
            results.push(Row {
                method: method.name(),
                noisy: is_noisy,
                tp,
                fp,
                fn_,
                tn,
                mcc: mcc(tp, fp, fn_, tn),
                median_ms: percentile(&times, 0.5),
                p99_ms: percentile(&times, 0.99),
            });
        }
    }
    Ok(Report {
        patches: patches.len(),
        truth_positives: truth.iter().filter(|&&t| t).count(),
        part_truth_agrees: patches
            .iter()
            .zip(&truth)
            .filter(|(p, t)| p.part_truth == Some(**t))
            .count(),
        results,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mcc_is_one_for_a_perfect_split_minus_one_for_an_inverted_one() {
        assert_eq!(mcc(10, 0, 0, 5), 1.0);
        assert_eq!(mcc(0, 10, 5, 0), -1.0);
        assert_eq!(mcc(10, 5, 0, 0), 0.0);
        assert!((mcc(90, 5, 10, 95) - 0.851).abs() < 1e-3);
    }
}
