//! Physical sanity of the simulator: grasps whose outcome a person can
//! work out by hand, each asserting that outcome and the numbers behind it.

use std::f32::consts::PI;

use graspline_geometry::math::{Point, Real};
use graspline_geometry::{Polygon, ShapeLimits};
use graspline_proto::{Material, PhysicalParams};
use graspline_sim::closing::PATH_FRACTIONS;
use graspline_sim::lifting::mean_radius;
use graspline_sim::{Grasp, GraspReport, GripperSpec, Outcome, Part, SimConfig, simulate};

/// The friction these cases are stated for (the design brief's): tip 0.6,
/// so the friction angle is atan(0.6) = 31 degrees; table 0.4.
fn design_physics(material: Material) -> PhysicalParams {
    PhysicalParams {
        mu_tip: 0.6,
        mu_table: 0.4,
        ..PhysicalParams::preset(material)
    }
}

fn part(points: Vec<Point>, material: Material) -> Part {
    Part {
        family: None,
        polygon: Polygon::new(points, &ShapeLimits::default()).expect("valid test part"),
        physics: design_physics(material),
    }
}

/// A w x h rectangle centred on the origin, w along x.
fn rect(w: Real, h: Real, material: Material) -> Part {
    let (x, y) = (w / 2.0, h / 2.0);
    part(
        vec![
            Point::new(-x, -y),
            Point::new(x, -y),
            Point::new(x, y),
            Point::new(-x, y),
        ],
        material,
    )
}

fn disc(r: Real) -> Part {
    let pts = (0..48)
        .map(|i| {
            let t = 2.0 * PI * i as Real / 48.0;
            Point::new(r * t.cos(), r * t.sin())
        })
        .collect();
    part(pts, Material::Plastic)
}

/// An isosceles wedge, apex at the origin, bisector along +y, `len` long.
fn wedge(apex_deg: Real, len: Real) -> Part {
    let half = (apex_deg / 2.0).to_radians().tan() * len;
    part(
        vec![
            Point::new(0.0, 0.0),
            Point::new(half, len),
            Point::new(-half, len),
        ],
        Material::Plastic,
    )
}

fn grasp(x: Real, y: Real, theta_rad: Real, b_m: Real) -> Grasp {
    Grasp {
        point: [x, y],
        theta_rad,
        b_m,
        t_m: 0.0,
    }
}

/// The design gripper with no clearance: these cases give their openings
/// exactly, some a tip's touch from the part (the clearance has its own
/// tests, in the geometry and the stages).
fn gripper() -> GripperSpec {
    GripperSpec {
        clearance_m: 0.0,
        ..GripperSpec::default()
    }
}

fn run(part: &Part, g: &Grasp) -> GraspReport {
    simulate(part, g, &gripper(), &SimConfig::default())
}

fn with_force(part: &Part, g: &Grasp, force_n: Real) -> GraspReport {
    let gripper = GripperSpec {
        force_n,
        ..gripper()
    };
    simulate(part, g, &gripper, &SimConfig::default())
}

#[test]
fn a_3x6_rectangle_grasped_at_its_centre_across_3_cm_with_b_5_cm_succeeds() {
    let r = run(
        &rect(0.03, 0.06, Material::Aluminium),
        &grasp(0.0, 0.0, 0.0, 0.05),
    );
    assert_eq!(r.outcome, Outcome::Success, "{r:#?}");
    let closing = r.closing.unwrap();
    assert!((closing.final_width_m - 0.03).abs() < 5e-4, "{closing:#?}");
    for c in &closing.contacts {
        assert!(
            (c.normal_force_n - 2.0).abs() < 0.1,
            "each tip presses its 2 N: {c:?}"
        );
    }
}

#[test]
fn the_same_rectangle_with_b_2_cm_fails_at_lowering() {
    let r = run(
        &rect(0.03, 0.06, Material::Aluminium),
        &grasp(0.0, 0.0, 0.0, 0.02),
    );
    assert_eq!(r.outcome, Outcome::Collision);
    // Each tip sinks 5 mm into the part over its 2 cm width.
    assert!(
        (r.lowering.overlap_m2 - 2.0 * 0.005 * 0.02).abs() < 1e-7,
        "{:?}",
        r.lowering
    );
}

#[test]
fn grasped_1_cm_off_its_centre_line_it_is_pushed_to_centre_and_held() {
    let r = run(
        &rect(0.03, 0.06, Material::Aluminium),
        &grasp(0.01, 0.0, 0.0, 0.05),
    );
    assert_eq!(r.outcome, Outcome::Success, "{r:#?}");
    let closing = r.closing.unwrap();
    // The part ends centred between the tips: moved 1 cm along the axis.
    assert!(
        (closing.object_shift_m[0] - 0.01).abs() < 1e-3,
        "{closing:#?}"
    );
    assert!(closing.object_shift_m[1].abs() < 1e-3, "{closing:#?}");
    assert!(closing.object_turn_rad.abs() < 0.02, "{closing:#?}");
}

#[test]
fn the_path_of_a_part_pushed_to_centre_follows_the_tips_travel() {
    let r = run(
        &rect(0.03, 0.06, Material::Aluminium),
        &grasp(0.01, 0.0, 0.0, 0.05),
    );
    let closing = r.closing.unwrap();
    // One tip pushes the part 1 cm while the gap shrinks from 5 to 3 cm:
    // a quarter of that travel is a quarter of the push.
    for (f, p) in PATH_FRACTIONS.iter().zip(&closing.path) {
        assert!(
            (p.shift_m[0] - f * closing.object_shift_m[0]).abs() < 1e-3,
            "at {f} of the travel: {p:?} of {closing:#?}"
        );
        assert!(
            p.shift_m[1].abs() < 1e-3 && p.turn_rad.abs() < 0.02,
            "{p:?}"
        );
    }
}

#[test]
fn a_symmetric_grasp_of_a_symmetric_part_does_not_move_or_turn_it() {
    let r = run(
        &rect(0.03, 0.06, Material::Steel),
        &grasp(0.0, 0.0, 0.0, 0.05),
    );
    let closing = r.closing.unwrap();
    assert!(closing.object_turn_rad.abs() < 1e-3, "{closing:#?}");
    assert!(
        closing.object_shift_m[0].abs() < 2e-4 && closing.object_shift_m[1].abs() < 2e-4,
        "{closing:#?}"
    );
}

/// Grip force per tip at which the 2 x 10 cm steel bar held across its
/// narrow side `d` from its centre just holds, by hand: the limit surface
/// (W / 2 mu N)^2 + (W d / 2 mu N e)^2 = 1 gives
/// N* = W / (2 mu) * sqrt(1 + (d / e)^2), e the mean radius of the
/// 20 x 5 mm contact patch (tip width x plate thickness).
fn bar_threshold_n(d: Real) -> Real {
    let p = design_physics(Material::Steel);
    let weight = 0.02 * 0.10 * p.thickness_m * p.density_kg_m3 * 9.81;
    let e = mean_radius(0.02, p.thickness_m);
    weight / (2.0 * p.mu_tip) * (1.0 + (d / e).powi(2)).sqrt()
}

#[test]
fn a_steel_bar_grasped_4_cm_from_its_centre_slips_at_2_n_where_the_centre_grasp_holds() {
    // Weight 0.77 N, e = 5.3 mm: the threshold is 4.9 N per tip, so 2 N
    // holds the bar at its centre but not 4 cm out.
    let threshold = bar_threshold_n(0.04);
    assert!(
        (4.0..5.5).contains(&threshold),
        "hand calculation: {threshold} N"
    );
    let bar = rect(0.02, 0.10, Material::Steel);
    let off = run(&bar, &grasp(0.0, 0.04, 0.0, 0.04));
    assert_eq!(off.outcome, Outcome::Slipped, "{off:#?}");
    let centre = run(&bar, &grasp(0.0, 0.0, 0.0, 0.04));
    assert_eq!(centre.outcome, Outcome::Success, "{centre:#?}");
    // The simulated threshold matches the hand calculation within 10 %.
    let below = with_force(&bar, &grasp(0.0, 0.04, 0.0, 0.04), 0.9 * threshold);
    let above = with_force(&bar, &grasp(0.0, 0.04, 0.0, 0.04), 1.1 * threshold);
    assert_eq!(below.outcome, Outcome::Slipped, "{below:#?}");
    assert_eq!(above.outcome, Outcome::Success, "{above:#?}");
}

#[test]
fn a_gripper_centred_1_5_cm_outside_a_small_disc_closing_along_the_tangent_closes_on_nothing() {
    let r = run(&disc(0.012), &grasp(0.0, 0.012 + 0.015, 0.0, 0.05));
    assert_eq!(r.outcome, Outcome::PushedOut, "{r:#?}");
}

#[test]
fn a_disc_squeezed_off_centre_beyond_the_friction_angle_squirts_out() {
    // The tip corner meets the rim 42 degrees off the closing axis, more
    // than atan(0.6) = 31 degrees: the disc is squeezed out sideways.
    let r = run(&disc(0.015), &grasp(0.0, 0.02, 0.0, 0.05));
    assert_eq!(r.outcome, Outcome::PushedOut, "{r:#?}");
}

#[test]
fn a_110_degree_wedge_squeezed_across_its_bisector_is_pushed_out() {
    // Half-angle 55 degrees > atan(0.6) = 31 degrees: friction cannot hold.
    let r = run(&wedge(110.0, 0.03), &grasp(0.0, 0.015, 0.0, 0.08));
    assert_eq!(r.outcome, Outcome::PushedOut, "{r:#?}");
}

#[test]
fn a_30_degree_wedge_squeezed_across_its_bisector_jams_and_holds() {
    // Half-angle 15 degrees < 31 degrees: the wedge jams between the tips.
    let w = wedge(30.0, 0.08);
    let com_y = 0.08 * 2.0 / 3.0;
    let r = run(&w, &grasp(0.0, com_y, 0.0, 0.045));
    assert_eq!(r.outcome, Outcome::Success, "{r:#?}");
    let closing = r.closing.unwrap();
    assert!(closing.final_width_m > 0.02, "{closing:#?}");
}

#[test]
fn the_30_degree_wedge_squirts_out_once_the_friction_angle_is_below_its_half_angle() {
    // With the calibrated tip friction 0.25 the friction angle is 14
    // degrees, less than the 15 degree half-angle: the jam is gone.
    let mut w = wedge(30.0, 0.08);
    w.physics = PhysicalParams::preset(Material::Plastic);
    assert!(w.physics.mu_tip.atan().to_degrees() < 15.0);
    let r = run(&w, &grasp(0.0, 0.08 * 2.0 / 3.0, 0.0, 0.045));
    assert_eq!(r.outcome, Outcome::PushedOut, "{r:#?}");
}

#[test]
fn a_rectangle_squeezed_at_2_n_per_tip_reads_2_n_at_each_tip_at_any_time_step() {
    // The settled squeeze, not one step's impulse: the same at every step
    // size the integration might be run at.
    for dt in [1.0 / 250.0, 1.0 / 500.0, 1.0 / 1000.0, 1.0 / 2000.0] {
        let config = SimConfig {
            dt_s: dt,
            ..SimConfig::default()
        };
        let r = simulate(
            &rect(0.03, 0.06, Material::Aluminium),
            &grasp(0.004, 0.003, 0.0, 0.05),
            &gripper(),
            &config,
        );
        let closing = r.closing.expect("it closes");
        for c in &closing.contacts {
            assert!(
                (c.normal_force_n - 2.0).abs() <= 0.1,
                "dt {dt}: each tip presses 2 N +- 5 %: {c:?}"
            );
            assert!(c.slant_rad < 0.05, "a face across the axis: {c:?}");
        }
    }
}

#[test]
fn a_part_heavier_than_twice_mu_times_the_grip_slips_and_a_lighter_one_holds() {
    // Grasped at its centre of mass there is no moment: it holds while its
    // weight W <= 2 mu F (mu 0.6, 2 N per tip: 2.4 N).
    let plate = |thickness_m: Real| {
        let mut p = rect(0.03, 0.08, Material::Steel);
        p.physics.thickness_m = thickness_m;
        p
    };
    let weight = |p: &Part| p.mass_kg() * 9.81;
    let (light, heavy) = (plate(0.008), plate(0.016));
    assert!(weight(&light) < 0.9 * 2.4 && weight(&heavy) > 1.1 * 2.4);
    let g = grasp(0.0, 0.0, 0.0, 0.05);
    assert_eq!(run(&light, &g).outcome, Outcome::Success);
    let r = run(&heavy, &g);
    assert_eq!(r.outcome, Outcome::Slipped, "{r:#?}");
    let l = r.lifting.unwrap();
    assert!(
        (l.tangential_capacity_n - 2.4).abs() < 0.12,
        "mu times the settled 2 x 2 N: {l:?}"
    );
}

#[test]
fn a_wedge_raises_the_normal_force_as_its_angle_says() {
    // The tips' corners meet the sides of a 40 degree wedge (half-angle
    // 20 degrees < atan 0.6 = 31: it jams): each contact's normal lies 20
    // degrees off the axis, so a tip pushing 2 N along it presses up to
    // 2 / cos 20 = 2.13 N onto the side; friction along the side may
    // carry part of the push, down to 2 / (cos 20 + 0.6 sin 20) = 1.75 N.
    let w = wedge(40.0, 0.08);
    let r = run(&w, &grasp(0.0, 0.05, 0.0, 0.06));
    let closing = r.closing.expect("it jams");
    assert!(!closing.pushed_out, "{closing:#?}");
    let phi = 20f32.to_radians();
    for c in &closing.contacts {
        assert!(
            (c.slant_rad - phi).abs() < 2f32.to_radians(),
            "the side's slant: {c:?}"
        );
        assert!(
            c.normal_force_n <= 2.0 / c.slant_rad.cos() + 1e-3
                && c.normal_force_n >= 0.95 * 2.0 / (phi.cos() + 0.6 * phi.sin()),
            "{c:?}"
        );
    }
}

#[test]
fn a_200_n_tip_squeezes_a_20_g_part_and_a_2_n_tip_a_2_g_one_without_sinking_through() {
    // The ends of the grip range cells use, on light parts: the contact
    // must push back as hard as the motor presses (it sank through them
    // when rapier capped how fast overlaps are pushed apart).
    // A heavy plate too, which at a strong grip slid sideways and read
    // 70 % of it before the solver's iterations grew with the grip.
    for (part, force_n) in [
        (rect(0.02, 0.025, Material::Steel), 200.0),
        (rect(0.02, 0.02, Material::Steel), 20.0),
        (rect(0.02, 0.02, Material::Plastic), 2.0),
        (rect(0.05, 0.09, Material::Steel), 50.0),
        (rect(0.05, 0.09, Material::Steel), 200.0),
    ] {
        let (lo, hi) = part.polygon.bounds();
        let b = hi.x - lo.x + 0.01;
        let r = with_force(&part, &grasp(0.003, 0.002, 0.0, b), force_n);
        let c = r.closing.as_ref().expect("it closes");
        let mass = part.mass_kg();
        assert!(!c.pushed_out, "{mass} kg at {force_n} N: {c:#?}");
        assert!(
            (c.final_width_m - (hi.x - lo.x)).abs() < 5e-4,
            "{mass} kg at {force_n} N: the tips stop at the part: {c:#?}"
        );
        for tip in &c.contacts {
            assert!(
                (tip.normal_force_n - force_n).abs() <= 0.05 * force_n,
                "{mass} kg at {force_n} N: {tip:?}"
            );
        }
        // Squeezed at its width's middle, it moves only along the axis.
        assert!(
            c.object_shift_m[1].abs() < 1e-3 && c.object_turn_rad.abs() < 0.01,
            "{mass} kg at {force_n} N: {c:#?}"
        );
    }
}

/// Grip force per tip at which a bar held across its narrow side `d` from
/// its centre just holds (see [`bar_threshold_n`]), for any bar.
fn threshold_n(part: &Part, d: Real) -> Real {
    let p = part.physics;
    let weight = part.mass_kg() * 9.81;
    let (lo, hi) = part.polygon.bounds();
    let e = mean_radius((hi.x - lo.x).min(0.02), p.thickness_m);
    weight / (2.0 * p.mu_tip) * (1.0 + (d / e).powi(2)).sqrt()
}

#[test]
fn a_thick_steel_bar_slips_and_holds_where_the_hand_calculation_says_at_50_n() {
    // 2 x 10 x 2 cm of steel (3.1 N) on smooth jaws (mu 0.15), grasped
    // 4 cm from its centre: the limit surface gives about 54 N per tip.
    let mut bar = rect(0.02, 0.10, Material::Steel);
    bar.physics.thickness_m = 0.02;
    bar.physics.mu_tip = 0.15;
    let threshold = threshold_n(&bar, 0.04);
    assert!(
        (45.0..65.0).contains(&threshold),
        "hand calculation: {threshold} N"
    );
    let g = grasp(0.0, 0.04, 0.0, 0.04);
    let below = with_force(&bar, &g, 0.9 * threshold);
    let above = with_force(&bar, &g, 1.1 * threshold);
    assert_eq!(below.outcome, Outcome::Slipped, "{below:#?}");
    assert_eq!(above.outcome, Outcome::Success, "{above:#?}");
}

#[test]
fn a_wedge_that_table_friction_holds_at_2_n_is_squeezed_out_at_200_n() {
    // A 40 degree steel wedge (10 mm, 183 g) on smooth jaws (mu 0.25, a
    // friction angle of 14 degrees under its 20 degree half-angle): the
    // tips squeeze it out along its bisector with about
    // 2 F (tan 20 - 0.25) / (1 + 0.25 tan 20) = 0.21 F. At 2 N that is
    // 0.42 N, under the 1.1 N of table friction (mu 0.6), and the wedge
    // stays; at 200 N it is 42 N, and the wedge is thrown out. So grasps
    // held at 2 N that a strong grip ejects are physics, not the solver.
    let mut w = wedge(40.0, 0.08);
    w.physics = PhysicalParams {
        mu_tip: 0.25,
        mu_table: 0.6,
        thickness_m: 0.01,
        ..PhysicalParams::preset(Material::Steel)
    };
    let weight = w.mass_kg() * 9.81;
    let squeeze = |f: Real| {
        let t = 20f32.to_radians().tan();
        2.0 * f * (t - 0.25) / (1.0 + 0.25 * t)
    };
    assert!(squeeze(2.0) < 0.5 * 0.6 * weight && squeeze(200.0) > 10.0 * 0.6 * weight);
    let g = grasp(0.0, 0.08 * 2.0 / 3.0, 0.0, 0.05);
    let weak = with_force(&w, &g, 2.0);
    let strong = with_force(&w, &g, 200.0);
    let weak_closing = weak.closing.as_ref().expect("it closes");
    assert!(!weak_closing.pushed_out, "{weak:#?}");
    assert_eq!(strong.outcome, Outcome::PushedOut, "{strong:#?}");
}
