//! Which part of the predicted motion costs the object IoU: the Closing
//! model's prediction for each test sample with one motion number at a
//! time taken from it (the rest the simulator's), and a predicted part
//! snapped to the middle of the tips (where a gripped part ends: the tips
//! close at the same speed), then how the predicted motion's lost pixels
//! spread over the samples.
//!
//! `cargo run --release -p graspline-closing --example motion_errors -- DATA [MODEL]`
//! (DATA from `graspline sim dataset --kind closing`; MODEL by default the
//! committed weights).

use std::path::PathBuf;

use graspline_camera::GripperView;
use graspline_closing::after::{ClosingOutcome, contact_extent, iou, render, tip_gap};
use graspline_closing::net::{ClosingModel, SIDE, VIEW_M_PER_PX, default_model_path, physics};
use graspline_geometry::GripperGeometry;
use graspline_nets::data::Split;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let dir = PathBuf::from(args.next().ok_or("usage: motion_errors DATA [MODEL]")?);
    let model_path = args.next().map_or_else(default_model_path, PathBuf::from);
    let model = ClosingModel::load(&model_path)?;
    let split = Split::open(&dir, "test")?;
    let (inputs, _) = split.u8s("input")?;
    let (targets, _) = split.u8s("target")?;
    let (labels, _) = split.u8s("label")?;
    let (truth, _) = split.f32s("outcome")?;
    let physics = physics(&split, &dir)?;
    let (view, g) = (GripperView::default(), GripperGeometry::default());
    let plane = SIDE * SIDE;
    let names = [
        "the simulator's motion",
        "predicted shift x only",
        "predicted shift y only",
        "predicted turn only",
        "predicted motion",
        "predicted, snapped between the tips",
    ];
    // Object-plane (intersection, union) per variant.
    let mut tally = [[0u64; 2]; 6];
    // Per sample, the predicted motion's pixels lost (union less
    // intersection) and whether the simulator pushed the part out.
    let mut lost: Vec<(u32, bool)> = Vec::with_capacity(split.len);
    let idx: Vec<usize> = (0..split.len).collect();
    for chunk in idx.chunks(64) {
        for (&i, o) in chunk
            .iter()
            .zip(model.predict_bytes(inputs, &physics, chunk)?)
        {
            let before = &inputs[i * 2 * plane..(i + 1) * 2 * plane];
            let target = &targets[i * 2 * plane + plane..(i + 1) * 2 * plane];
            let t = &truth[i * 4..i * 4 + 4];
            let sim = ClosingOutcome::simulated(labels[i], t);
            let drawn = render(&before[plane..], &o, &view, &g, VIEW_M_PER_PX);
            let mut snapped = o;
            if o.closed
                && let Some(gap) = tip_gap(&before[..plane], &view, VIEW_M_PER_PX)
                && let Some([lo, hi]) =
                    contact_extent(&drawn[plane..], gap, &view, &g, VIEW_M_PER_PX)
            {
                snapped.shift_m[0] -= (lo + hi) / 2.0;
            }
            let variants = [
                sim,
                ClosingOutcome {
                    shift_m: [o.shift_m[0], t[2]],
                    ..sim
                },
                ClosingOutcome {
                    shift_m: [t[1], o.shift_m[1]],
                    ..sim
                },
                ClosingOutcome {
                    turn_rad: o.turn_rad,
                    ..sim
                },
                o,
                snapped,
            ];
            for (k, (v, tally)) in variants.iter().zip(&mut tally).enumerate() {
                let after = render(&before[plane..], v, &view, &g, VIEW_M_PER_PX);
                let (i, u) = iou(&after[plane..], target);
                tally[0] += u64::from(i);
                tally[1] += u64::from(u);
                if k == 4 {
                    lost.push((u - i, !sim.closed));
                }
            }
        }
    }
    println!(
        "{} test samples, model {} (refiner: {})",
        split.len,
        model_path.display(),
        model.refined()
    );
    println!("{:<38} {:>10}", "object plane drawn with", "IoU");
    for (name, [i, u]) in names.iter().zip(tally) {
        println!("{name:<38} {:>10.4}", i as f64 / u.max(1) as f64);
    }
    // Whether the lost pixels are a few wrong outcomes or every sample a
    // little off.
    lost.sort_unstable_by_key(|l| std::cmp::Reverse(l.0));
    let total: u64 = lost.iter().map(|l| u64::from(l.0)).sum::<u64>().max(1);
    let share =
        |n: usize| lost.iter().take(n).map(|l| u64::from(l.0)).sum::<u64>() as f64 / total as f64;
    let pushed: u64 = lost.iter().filter(|l| l.1).map(|l| u64::from(l.0)).sum();
    println!(
        "predicted motion's lost pixels: {:.3} in the worst 10 % of samples, {:.3} in the worst 25 %, \
         {:.3} in the samples the simulator pushed out ({} of {})",
        share(lost.len() / 10),
        share(lost.len() / 4),
        pushed as f64 / total as f64,
        lost.iter().filter(|l| l.1).count(),
        lost.len()
    );
    Ok(())
}
