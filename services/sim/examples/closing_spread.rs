//! How much of the image after closing can be predicted at all: each
//! grasp of the closing test parts is simulated twice, the second time with
//! the gripper moved by less than the gripper camera resolves (default
//! 0.1 mm, a quarter of its 0.37 mm pixel, in a random direction), and the
//! two images after closing are compared as `graspline eval closing` does
//! (IoU over both channels, pixels at half coverage or more, pooled).
//! A network reading the image before closing sees the same picture twice
//! and can give one answer; where the simulator's answers differ, it
//! cannot score more than about (1 + IoU of the pair) / 2.
//!
//! With `material` the second run also makes the part of the next material
//! (steel -> aluminium -> plastic -> steel): what a network that is not
//! told the density would face (0 mm jitter isolates it).
//!
//! With `shape` the gripper stays and the part's outline moves instead:
//! each corner JITTER_MM in a random direction of its own (a moved
//! outline that breaks the shape limits is skipped). A camera pixel tells
//! an edge's place only to within a fraction of itself, so this is the
//! outline a network cannot tell from the one it is shown.
//!
//! `cargo run --release -p graspline-sim --example closing_spread -- [N] [JITTER_MM] [material|shape]`

use graspline_camera::GripperView;
use graspline_geometry::math::{Point, Real, unit};
use graspline_geometry::{Polygon, ShapeLimits};
use graspline_proto::{Material, PhysicalParams};
use graspline_sim::calibrate::random_point;
use graspline_sim::closing::close;
use graspline_sim::objects::{Part, default_set};
use graspline_sim::{Grasp, GripperSpec, SimConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn main() {
    let arg = |k: usize, default: &str, what: &str| -> f64 {
        let s = std::env::args()
            .nth(k)
            .unwrap_or_else(|| default.to_owned());
        s.parse().unwrap_or_else(|_| {
            eprintln!("{what} must be a number, got {s:?}");
            std::process::exit(2)
        })
    };
    let n = arg(1, "2000", "N (grasps)") as usize;
    let jitter = arg(2, "0.1", "JITTER_MM") as Real / 1000.0;
    let (swap_material, shape) = match std::env::args().nth(3).as_deref() {
        None => (false, false),
        Some("material") => (true, false),
        Some("shape") => (false, true),
        Some(other) => {
            eprintln!("the third argument can only be `material` or `shape`, got {other:?}");
            std::process::exit(2)
        }
    };
    // The 44 test parts of `graspline sim dataset` (seed 1).
    let parts = default_set(44, 3);
    let (gripper, config) = (GripperSpec::default(), SimConfig::default());
    let view = GripperView::default();
    let plane = (view.out_px * view.out_px) as usize;
    let (mut inter, mut union) = (0u64, 0u64);
    let (mut same_label, mut grasps, mut moved_1mm) = (0usize, 0usize, 0usize);
    let mut i = 0u64;
    while grasps < n {
        i += 1;
        let part = &parts[i as usize % parts.len()];
        let mut rng = ChaCha8Rng::seed_from_u64(0x5eed ^ i.wrapping_mul(0x9e37_79b9_7f4a_7c15));
        let p = random_point(part, &mut rng);
        let theta = rng.random_range(0.0..std::f32::consts::PI);
        let t = rng.random_range(-0.01..0.01);
        let angle = rng.random_range(0.0..std::f32::consts::TAU);
        let q = if shape { p } else { p + unit(angle) * jitter };
        let mut other = part.clone();
        if shape {
            let points = part
                .polygon
                .points()
                .iter()
                .map(|v| v + unit(rng.random_range(0.0..std::f32::consts::TAU)) * jitter)
                .collect();
            match Polygon::new(points, &ShapeLimits::default()) {
                Ok(moved) => other.polygon = moved,
                Err(_) => continue,
            }
        }
        // Each run opens the tips for the outline it grasps: a moved
        // corner can need a wider opening.
        let free = |part: &Part, p: Point| {
            gripper.geometry.smallest_free_opening_from(
                &part.polygon.convex_pieces(),
                p + unit(theta) * t,
                theta,
                2.0 * t.abs(),
            )
        };
        let (Some(b), Some(bq)) = (free(part, p), free(&other, q)) else {
            continue;
        };
        grasps += 1;
        if swap_material {
            other.physics = PhysicalParams::preset(match part.physics.material {
                Material::Steel => Material::Aluminium,
                Material::Aluminium => Material::Plastic,
                _ => Material::Steel,
            });
        }
        let draw = |part: &Part, point: Point, b: Real| {
            let grasp = Grasp {
                point: [point.x, point.y],
                theta_rad: theta,
                b_m: b,
                t_m: t,
            };
            let r = close(part, &grasp, &gripper, &config);
            let moved = part.polygon.transformed(&r.object_motion(&grasp));
            let gap = if r.pushed_out { 0.0 } else { r.final_width_m };
            let image = view.render_outline(&moved, 0.002, &grasp.pose(), &gripper.geometry, gap);
            (r, image)
        };
        let ((ra, a), (rb, b)) = (draw(part, p, b), draw(&other, q, bq));
        same_label += usize::from(ra.pushed_out == rb.pushed_out);
        let d = (Point::new(ra.object_com[0], ra.object_com[1])
            - Point::new(rb.object_com[0], rb.object_com[1]))
        .norm();
        moved_1mm +=
            usize::from(d > 0.001 || (ra.object_turn_rad - rb.object_turn_rad).abs() > 0.02);
        for k in 0..2 * plane {
            let (x, y) = (a.as_bytes()[k] >= 128, b.as_bytes()[k] >= 128);
            inter += u64::from(x && y);
            union += u64::from(x || y);
        }
    }
    let iou = inter as f64 / union.max(1) as f64;
    let second = if shape {
        format!("its corners each moved {:.2} mm", jitter * 1000.0)
    } else {
        format!("{:.2} mm away", jitter * 1000.0)
    };
    println!(
        "{n} grasps of the 44 test parts, the second {second}{}",
        if swap_material {
            " and of the next material"
        } else {
            ""
        }
    );
    println!("IoU of the two images after closing (both channels): {iou:.4}");
    println!(
        "bound on any network's IoU, (1 + IoU) / 2: {:.4}",
        (1.0 + iou) / 2.0
    );
    println!(
        "same closed / pushed out: {:.1} %; part ends > 1 mm or 0.02 rad apart: {:.1} %",
        100.0 * same_label as f64 / n as f64,
        100.0 * moved_1mm as f64 / n as f64
    );
}
