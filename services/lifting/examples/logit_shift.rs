//! Whether the Lifting model leans one way on a test set: its held /
//! slipped confusion and MCC with its held logit shifted, and, given the
//! set it was trained on, the share of that set's grasps at the test
//! set's physics that held, and the shift that would make that share a
//! half as the test set's is (ln of the odds the prior takes away).
//!
//! A set whose friction and force are drawn per grasp but balanced only
//! over the whole split (`sim dataset --balance overall`) teaches each
//! physics its own share of held grasps as a prior; a test set balanced at
//! one physics then finds the model short of "held" by that prior
//! (RESULTS.md, "Session 27").
//!
//! `cargo run --release -p graspline-lifting --example logit_shift -- TEST [TRAIN] [MODEL]`
//! (TEST and TRAIN from `graspline sim dataset --kind lifting`; MODEL by
//! default the committed weights; TEST's physics is its first sample's).

use std::path::PathBuf;

use graspline_lifting::net::{LiftingModel, default_model_path};
use graspline_nets::confusion::Confusion;
use graspline_nets::data::Split;
use graspline_nets::encoder::Physics;
use graspline_nets::mirror::{Mirror, SERVED_VIEWS};
use graspline_nets::whole::WholePart;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let test_dir = PathBuf::from(
        args.next()
            .ok_or("usage: logit_shift TEST [TRAIN] [MODEL]")?,
    );
    let train_dir = args.next().map(PathBuf::from);
    let model_path = args.next().map_or_else(default_model_path, PathBuf::from);
    let model = LiftingModel::load(&model_path)?.with_views(Mirror::first(SERVED_VIEWS));
    let test = Split::open(&test_dir, "test")?;
    let (after, _) = test.u8s("input")?;
    let (labels, _) = test.u8s("label")?;
    let physics = Physics::of_split(&test, &test_dir, "Lifting")?;
    let parts = WholePart::of_split(&test, &test_dir, "part_com")?;
    let idx: Vec<usize> = (0..labels.len()).collect();
    let p = model.predict_bytes(after, &physics, &parts, &idx)?;
    if let Some(train_dir) = train_dir {
        let train = Split::open(&train_dir, "train")?;
        let (held, _) = train.u8s("label")?;
        let at = Physics::of_split(&train, &train_dir, "Lifting")?;
        // The friction and force of the test set's first grasp; its
        // material is not matched (the prior is over the set's parts).
        let same = |a: &Physics| {
            let b = &physics[0];
            (a.mu_tip, a.mu_table, a.grip_force_n) == (b.mu_tip, b.mu_table, b.grip_force_n)
        };
        let (n, k) = at
            .iter()
            .zip(held)
            .filter(|(a, _)| same(a))
            .fold((0u32, 0u32), |(n, k), (_, &h)| {
                (n + 1, k + u32::from(h == 1))
            });
        let share = f64::from(k) / f64::from(n.max(1));
        println!(
            "{}: {k} of {n} training grasps at the test set's friction and force held ({:.1} %); a half would take a shift of {:+.2}",
            train_dir.display(),
            100.0 * share,
            -(share / (1.0 - share)).ln()
        );
    }
    println!(
        "{:>6} {:>5} {:>5} {:>5} {:>5} {:>7}",
        "shift", "tp", "fp", "fn", "tn", "mcc"
    );
    for shift in [-0.5f32, -0.25, 0.0, 0.25, 0.34, 0.5, 0.75, 1.0] {
        let mut c = Confusion::default();
        for (&q, &label) in p.iter().zip(labels) {
            let q = q.clamp(1e-6, 1.0 - 1e-6);
            c.add(label == 1, (q / (1.0 - q)).ln() + shift >= 0.0);
        }
        println!(
            "{shift:>6.2} {:>5} {:>5} {:>5} {:>5} {:>7.4}",
            c.tp,
            c.fp,
            c.fn_,
            c.tn,
            c.mcc()
        );
    }
    Ok(())
}
