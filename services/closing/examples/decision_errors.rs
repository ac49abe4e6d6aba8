//! Where the Closing model's closed / pushed-out decision is wrong: the
//! test samples binned by what the simulator did (how far the part moved
//! and turned, the final width), by how much of the part the view shows
//! and by the model's own confidence, with the error rate in each bin.
//! Also how often a decision read off the predicted motion (is any of the
//! moved part left between the tips?) is wrong, against the served logit;
//! on a set with `closed_share` (`graspline sim dataset
//! --closed-share-runs`), the errors where the simulator run with the
//! gripper moved is sure of the label and where it is not; and the parts
//! with the most wrong decisions.
//!
//! `cargo run --release -p graspline-closing --example decision_errors -- DATA [MODEL]`
//! (DATA from `graspline sim dataset --kind closing`; MODEL by default the
//! committed weights, WIDTH its first-layer channels, 16 by default).

use std::path::PathBuf;

use graspline_camera::GripperView;
use graspline_closing::after::{ClosingOutcome, contact_width, render, tip_gap};
use graspline_closing::net::{
    ClosingModel, SIDE, VIEW_M_PER_PX, closed_shares, default_model_path, physics,
};
use graspline_geometry::GripperGeometry;
use graspline_nets::data::Split;
use graspline_sim::closing::CLOSED_ON_NOTHING_M;

/// One test sample: what the simulator did, what the model said.
struct Row {
    closed: bool,
    /// The served decision, and its probability.
    predicted_closed: bool,
    p_closed: f32,
    /// Decided from the predicted motion instead of the logit.
    closed_by_motion: bool,
    width_mm: f32,
    shift_mm: f32,
    turn_rad: f32,
    /// Object pixels at half coverage or more in the image before closing.
    visible_px: f32,
    /// Whether every moved run ended as the label, where the set says.
    sure: Option<bool>,
    part: u64,
}

impl Row {
    fn wrong(&self) -> bool {
        self.predicted_closed != self.closed
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let usage = "usage: decision_errors DATA [MODEL]";
    let mut args = std::env::args().skip(1);
    let dir = PathBuf::from(args.next().ok_or(usage)?);
    let model_path = args.next().map_or_else(default_model_path, PathBuf::from);
    let model = ClosingModel::load(&model_path)?;
    let split = Split::open(&dir, "test")?;
    let (inputs, _) = split.u8s("input")?;
    let (labels, _) = split.u8s("label")?;
    let (truth, _) = split.f32s("outcome")?;
    let physics = physics(&split, &dir)?;
    let parts = split.u64s("object_id")?;
    let share = closed_shares(&split)?;
    let (view, g) = (GripperView::default(), GripperGeometry::default());
    let plane = SIDE * SIDE;
    let idx: Vec<usize> = (0..split.len).collect();
    let mut rows = Vec::with_capacity(split.len);
    for chunk in idx.chunks(64) {
        for (&i, o) in chunk
            .iter()
            .zip(model.predict_bytes(inputs, &physics, chunk)?)
        {
            let before = &inputs[i * 2 * plane..(i + 1) * 2 * plane];
            let sim = ClosingOutcome::simulated(labels[i], &truth[i * 4..i * 4 + 4]);
            let drawn = render(&before[plane..], &o, &view, &g, VIEW_M_PER_PX);
            let closed_by_motion = tip_gap(&before[..plane], &view, VIEW_M_PER_PX)
                .and_then(|gap| contact_width(&drawn[plane..], gap, &view, &g, VIEW_M_PER_PX))
                .is_some_and(|w| w >= CLOSED_ON_NOTHING_M);
            rows.push(Row {
                closed: sim.closed,
                predicted_closed: o.closed,
                p_closed: o.p_closed,
                closed_by_motion,
                width_mm: sim.width_m * 1000.0,
                shift_mm: sim.shift_m[0].hypot(sim.shift_m[1]) * 1000.0,
                turn_rad: sim.turn_rad.abs(),
                visible_px: before[plane..].iter().filter(|&&b| b >= 128).count() as f32,
                sure: share.as_ref().map(|s| s[i] == f32::from(labels[i])),
                part: parts[i],
            });
        }
    }
    let wrong = rows.iter().filter(|r| r.wrong()).count();
    let by_motion = rows
        .iter()
        .filter(|r| r.closed_by_motion != r.closed)
        .count();
    println!(
        "{} test samples ({} closed), model {}: {wrong} decisions wrong by the logit, \
         {by_motion} read off the predicted motion",
        rows.len(),
        rows.iter().filter(|r| r.closed).count(),
        model_path.display()
    );
    type Key = fn(&Row) -> Option<f32>;
    let tables: [(&str, Key, &[f32]); 7] = [
        (
            "|turn| the simulator gave, rad",
            |r| Some(r.turn_rad),
            &[0.0, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 4.0],
        ),
        (
            "shift the simulator gave, mm",
            |r| Some(r.shift_mm),
            &[0.0, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 200.0],
        ),
        (
            "final width of the closed ones, mm",
            |r| r.closed.then_some(r.width_mm),
            &[0.0, 10.0, 15.0, 20.0, 30.0, 50.0, 100.0],
        ),
        (
            "visible object pixels",
            |r| Some(r.visible_px),
            &[0.0, 200.0, 400.0, 800.0, 1600.0, 4097.0],
        ),
        (
            "the model's p(closed)",
            |r| Some(r.p_closed),
            &[0.0, 0.05, 0.2, 0.5, 0.8, 0.95, 1.01],
        ),
        (
            "the shift of the pushed-out ones, mm",
            |r| (!r.closed).then_some(r.shift_mm),
            &[0.0, 8.0, 16.0, 32.0, 200.0],
        ),
        (
            "moved runs ([0,1) unsure, [1,2) sure)",
            |r| r.sure.map(|s| f32::from(u8::from(s))),
            &[0.0, 1.0, 2.0],
        ),
    ];
    for (name, key, edges) in tables {
        println!(
            "\n{name:<38} {:>7} {:>7} {:>8}",
            "samples", "wrong", "share"
        );
        for bin in edges.windows(2) {
            let inside: Vec<&Row> = rows
                .iter()
                .filter(|r| key(r).is_some_and(|v| v >= bin[0] && v < bin[1]))
                .collect();
            let e = inside.iter().filter(|r| r.wrong()).count();
            println!(
                "{:<38} {:>7} {:>7} {:>7.1} %",
                format!("[{}, {})", bin[0], bin[1]),
                inside.len(),
                e,
                100.0 * e as f64 / inside.len().max(1) as f64
            );
        }
    }
    let mut by_part = std::collections::BTreeMap::<u64, (usize, usize)>::new();
    for r in &rows {
        let e = by_part.entry(r.part).or_default();
        e.0 += usize::from(r.wrong());
        e.1 += 1;
    }
    let mut worst: Vec<(u64, (usize, usize))> = by_part.into_iter().collect();
    worst.sort_by_key(|&(part, (wrong, _))| (std::cmp::Reverse(wrong), part));
    println!(
        "\n{:<38} {:>7} {:>7} {:>8}",
        "the parts most often wrong", "samples", "wrong", "share"
    );
    for (part, (wrong, n)) in worst.into_iter().take(5) {
        println!(
            "{:<38} {n:>7} {wrong:>7} {:>7.1} %",
            format!("object {part}"),
            100.0 * wrong as f64 / n.max(1) as f64
        );
    }
    Ok(())
}
