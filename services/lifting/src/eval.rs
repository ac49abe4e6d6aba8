//! `graspline eval lifting`: held / slipped on a test split, on the
//! simulator's images after closing and on the Closing network's, with
//! how much the score owes to which parts, materials and views the split
//! holds.

use std::collections::BTreeMap;
use std::path::Path;

use graspline_nets::NetError;
use graspline_nets::confusion::Confusion;
use graspline_nets::data::Split;
use graspline_nets::encoder::{Physics, SIDE, reaches_the_edge};
use graspline_nets::interval;
use graspline_nets::whole::WholePart;
use serde::Serialize;

use crate::net::{LiftingModel, decide};

/// The scores.
#[derive(Debug, Clone, Serialize)]
pub struct LiftingScores {
    /// MCC of held against slipped, on the simulator's images.
    pub mcc: f64,
    /// Their confusion (`tp`, `fp`, `fn`, `tn` beside `mcc` in the JSON).
    #[serde(flatten)]
    pub on_sim: Confusion,
    /// On the Closing network's images: what the stage sees when serving.
    pub mcc_on_predicted: f64,
    /// Its confusion.
    pub predicted: Confusion,
    /// The central 95 % of `mcc` and of `mcc_on_predicted` over test sets
    /// of as many parts redrawn from this one's ([`interval`]).
    pub mcc_interval: [f64; 2],
    /// See `mcc_interval`.
    pub mcc_on_predicted_interval: [f64; 2],
    /// Test parts the samples are grasps of.
    pub parts: usize,
    /// MCC where the part lies wholly in view after closing, and where
    /// the view's edge cuts it (the network cannot see all it lifts).
    pub mcc_whole_in_view: f64,
    /// See `mcc_whole_in_view`.
    pub mcc_past_the_edge: f64,
    /// Samples whose part the view's edge cuts.
    pub past_the_edge: u32,
    /// MCC per part density (kg/m^3, the material).
    pub by_density: BTreeMap<u32, DensityScores>,
    /// Test samples.
    pub samples: usize,
}

/// The scores of the samples of one material.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct DensityScores {
    /// MCC of held against slipped, on the simulator's images.
    pub mcc: f64,
    /// Samples.
    pub samples: u32,
}

/// The Closing network's images and whole parts after closing, from
/// packed images before, their physics and the whole parts before.
pub type PredictAfter<'a> =
    &'a dyn Fn(&[u8], &[Physics], &[WholePart]) -> Result<(Vec<u8>, Vec<WholePart>), NetError>;

/// Scores `model` on `dir`'s test split: on the simulator's images after
/// closing (`input`, `part_com`), and on `predict_after`'s rendering of
/// its images and whole parts before (`before`, `part_com_before`: the
/// Closing network's, as the stage is served).
pub fn evaluate(
    model: &LiftingModel,
    dir: &Path,
    predict_after: PredictAfter<'_>,
) -> Result<LiftingScores, NetError> {
    let split = Split::open(dir, "test")?;
    let (after, _) = split.u8s("input")?;
    let (before, _) = split.u8s("before")?;
    let (labels, _) = split.u8s("label")?;
    let physics = Physics::of_split(&split, dir, "Lifting")?;
    let whole = WholePart::of_split(&split, dir, "part_com")?;
    let whole_before = WholePart::of_split(&split, dir, "part_com_before")?;
    let parts = split.u64s("object_id")?;
    let (density, _) = split.f32s("density")?;
    let plane = SIDE * SIDE;
    let cut: Vec<bool> = after
        .chunks_exact(2 * plane)
        .map(|image| reaches_the_edge(&image[plane..]))
        .collect();
    let tally = |said: Vec<bool>| {
        let mut t = Tally::default();
        for (i, said) in said.into_iter().enumerate() {
            let held = labels[i] == 1;
            t.by_part.entry(parts[i]).or_default().add(held, said);
            t.by_density
                .entry(density[i].round() as u32)
                .or_default()
                .add(held, said);
            t.by_extent[usize::from(cut[i])].add(held, said);
        }
        t
    };
    let on_sim = tally(decide(model, after, &physics, &whole)?);
    let (predicted, predicted_whole) = predict_after(before, &physics, &whole_before)?;
    let on_predicted = tally(decide(model, &predicted, &physics, &predicted_whole)?);
    let all = on_sim.all();
    let [whole, past] = on_sim.by_extent;
    Ok(LiftingScores {
        mcc: all.mcc(),
        on_sim: all,
        mcc_on_predicted: on_predicted.all().mcc(),
        predicted: on_predicted.all(),
        mcc_interval: on_sim.interval(),
        mcc_on_predicted_interval: on_predicted.interval(),
        parts: on_sim.by_part.len(),
        mcc_whole_in_view: whole.mcc(),
        mcc_past_the_edge: past.mcc(),
        past_the_edge: past.total(),
        by_density: on_sim
            .by_density
            .iter()
            .map(|(&d, c)| {
                let scores = DensityScores {
                    mcc: c.mcc(),
                    samples: c.total(),
                };
                (d, scores)
            })
            .collect(),
        samples: split.len,
    })
}

/// One image set's decisions, per part, per material, and whole in view
/// or cut.
#[derive(Default)]
struct Tally {
    by_part: BTreeMap<u64, Confusion>,
    by_density: BTreeMap<u32, Confusion>,
    by_extent: [Confusion; 2],
}

impl Tally {
    fn all(&self) -> Confusion {
        let mut all = Confusion::default();
        self.by_part.values().for_each(|c| all += *c);
        all
    }

    fn interval(&self) -> [f64; 2] {
        interval::over_parts(&self.by_part, |a, b| *a += *b, Confusion::mcc)
    }
}
