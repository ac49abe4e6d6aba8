//! The closing simulation is mirror-symmetric: mirroring the part about
//! the closing axis, or about the axis along the tips (and the gripper's
//! offset with it), mirrors the part's motion. The Closing and Lifting
//! networks train on mirrored samples (`graspline_nets::mirror`) on the
//! strength of this.

use graspline_geometry::math::{Point, Real};
use graspline_geometry::{Polygon, ShapeLimits};
use graspline_sim::calibrate::random_point;
use graspline_sim::closing::{ClosingResult, close};
use graspline_sim::objects::default_set;
use graspline_sim::{Grasp, GripperSpec, Part, SimConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// `part` mirrored about the line x = c (`x`) or y = c.
fn mirrored(part: &Part, x: bool, c: Real) -> Part {
    let mut points: Vec<Point> = part
        .polygon
        .points()
        .iter()
        .map(|p| {
            if x {
                Point::new(2.0 * c - p.x, p.y)
            } else {
                Point::new(p.x, 2.0 * c - p.y)
            }
        })
        .collect();
    // A mirror reverses the winding.
    points.reverse();
    Part {
        polygon: Polygon::new(points, &ShapeLimits::default()).expect("a mirrored part is valid"),
        ..part.clone()
    }
}

#[test]
fn mirrored_parts_move_mirrored() {
    let (gripper, sim) = (GripperSpec::default(), SimConfig::default());
    let parts = default_set(12, 5);
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let (mut agree, mut total, mut moved) = (0, 0, 0);
    let mut worst: Vec<Real> = Vec::new();
    for part in &parts {
        for _ in 0..3 {
            let p = random_point(part, &mut rng);
            let t: Real = rng.random_range(-0.01..0.01);
            // theta = 0: the gripper frame is the part's, shifted.
            let grasp = |t: Real| Grasp {
                point: [p.x, p.y],
                theta_rad: 0.0,
                b_m: gripper.geometry.b_max_m,
                t_m: t,
            };
            let base: ClosingResult = close(part, &grasp(t), &gripper, &sim);
            for x in [false, true] {
                let other = mirrored(part, x, if x { p.x } else { p.y });
                let r = close(&other, &grasp(if x { -t } else { t }), &gripper, &sim);
                total += 1;
                let (sx, sy) = if x { (-1.0, 1.0) } else { (1.0, -1.0) };
                let d_shift = ((r.object_shift_m[0] - sx * base.object_shift_m[0]).powi(2)
                    + (r.object_shift_m[1] - sy * base.object_shift_m[1]).powi(2))
                .sqrt();
                let d_turn = (r.object_turn_rad + base.object_turn_rad).abs();
                let d_width = (r.final_width_m - base.final_width_m).abs();
                moved +=
                    (base.object_shift_m[0].abs() + base.object_shift_m[1].abs() > 0.002) as usize;
                worst.push(d_shift.max(d_turn * 0.02).max(d_width));
                agree += (r.pushed_out == base.pushed_out
                    && d_shift < 1e-3
                    && d_turn < 0.02
                    && d_width < 1e-3) as usize;
            }
        }
    }
    worst.sort_by(Real::total_cmp);
    let median = worst[worst.len() / 2];
    eprintln!(
        "{agree}/{total} mirrored grasps agree within 1 mm / 0.02 rad; {moved} moved; \
         median error {median:.2e}, worst {:.2e}",
        worst[worst.len() - 1]
    );
    assert!(
        moved >= total / 3,
        "the grasps move their parts ({moved} of {total})"
    );
    // Not all: pushing is chaotic near a stick / slip or a corner's
    // tipping point, and the solver's contact order is not mirrored
    // (measured 65 of 72 within 1 mm, the worst 1.6 cm).
    assert!(agree * 10 >= total * 8, "{agree} of {total} agree");
    assert!(median < 2e-4, "median mirror error {median} m");
}
