//! Step 2: the tips close under their force limit while the part slides
//! and turns on the table.
//!
//! The scene lives in the gripper frame (closing axis = x, centre at the
//! origin). Each tip is a dynamic body on a prismatic joint to a fixed
//! ground, driven by a force-limited velocity motor: it closes at
//! `close_speed_m_s` while free and presses with at most `force_n` when
//! blocked, like a flow-limited pneumatic jaw. The part is a dynamic body
//! built from its exact convex pieces. rapier has no support-plane friction
//! for a top-down scene, so table friction is applied every step as forces
//! from points sampled over the part's area: each point of mass dm moving
//! at v feels -dm v / dt, capped at the Coulomb force mu dm g (the cap
//! regularises the law near zero speed: a slow point is stopped within one
//! step, a fast one slides).

use graspline_geometry::math::{Isometry, Point, Real, Vector};
use rapier2d::prelude::*;
use serde::Serialize;

use crate::grasp::{Grasp, GripperSpec, SimConfig};
use crate::objects::Part;

/// Contact of one tip with the part in the settled grasp: the contact
/// forces of every step of the hold after closing ([`HOLD_S`]), averaged,
/// then bounded by what the tip's motor and the contact's slant allow and
/// by the balance of the two tips along the axis ([`settle`]).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TipContact {
    /// Normal force of the settled squeeze, N.
    pub normal_force_n: Real,
    /// The mean contact normal's angle off the closing axis, rad (0 on a
    /// face across the axis; a slanted edge wedges the tip and raises its
    /// normal force to the grip force over the cosine).
    pub slant_rad: Real,
    /// Centre of the contact patch, gripper frame, m.
    pub centre: [Real; 2],
    /// Extent of the contact points across the closing axis, m.
    pub spread_m: Real,
}

/// How long the closed grasp is held and its contact forces averaged, s:
/// one step's impulse is a transient (a tip still settling reads several
/// times its grip, its partner a fraction), the mean over 50 ms is the
/// squeeze (25 steps at the default 1/500 s).
pub const HOLD_S: Real = 0.05;

/// The steepest slant a tip's normal force is raised for, rad (75
/// degrees: up to 3.9 times the grip). Pressed along the axis onto an
/// edge more slanted than this, a real tip slides or its pad gives; a
/// rigid simulation would wedge it without bound.
pub const MAX_SLANT_RAD: Real = 75.0 * std::f32::consts::PI / 180.0;

/// What closing found.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ClosingResult {
    /// Gap between the inner tip faces at the end, m.
    pub final_width_m: Real,
    /// The tips closed on nothing (width below 0.5 mm).
    pub pushed_out: bool,
    /// The part's centre-of-mass displacement in the gripper frame, m.
    pub object_shift_m: [Real; 2],
    /// The part's rotation, rad (counter-clockwise).
    pub object_turn_rad: Real,
    /// The part's centre of mass at the end, gripper frame, m.
    pub object_com: [Real; 2],
    /// Negative-side tip, then positive-side tip.
    pub contacts: [TipContact; 2],
    /// Simulated time until the scene settled, s.
    pub settle_time_s: Real,
    /// Whether it settled before `max_time_s`.
    pub settled: bool,
    /// The part's motion part-way through, in the frame of
    /// `object_shift_m` / `object_turn_rad`: where it was when the tips
    /// had travelled each of [`PATH_FRACTIONS`] of their way from where
    /// the part first moved to where they ended (all zero if it never
    /// moved). A teacher for the Closing network: how a part swings is
    /// what its single-pass estimate gets wrong most.
    pub path: [PathPoint; PATH_FRACTIONS.len()],
}

/// The part's pose part-way through closing ([`ClosingResult::path`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct PathPoint {
    /// Centre-of-mass displacement so far, gripper frame, m.
    pub shift_m: [Real; 2],
    /// Rotation so far, rad.
    pub turn_rad: Real,
}

/// Shares of the tips' travel (from where the part first moved to where
/// they stopped) at which [`ClosingResult::path`] samples the part.
pub const PATH_FRACTIONS: [Real; 3] = [0.25, 0.5, 0.75];

/// Solver iterations (rapier's substeps) at the design's 2 N grip.
const SOLVER_ITERATIONS: usize = 4;

/// The most solver iterations a strong grip gets.
const MAX_SOLVER_ITERATIONS: usize = 32;

/// Solver iterations for a grip of `force_n` per tip: four at 2 N, growing
/// with the root of the grip up to [`MAX_SOLVER_ITERATIONS`] (32 from
/// 128 N). At four a 177 g plate squeezed at 200 N slid about a
/// centimetre sideways and read 70 % of its grip; at 32 it holds still
/// at its grip. Below 2 N nothing changes.
fn solver_iterations(force_n: Real) -> usize {
    let n = (SOLVER_ITERATIONS as Real * (force_n / 2.0).max(1.0).sqrt()).round() as usize;
    n.clamp(SOLVER_ITERATIONS, MAX_SOLVER_ITERATIONS)
}

/// Contact stiffness as a natural frequency at the design's 2 N, Hz (see
/// `close`).
const CONTACT_HZ: Real = 300.0;

/// rapier's length unit for these scenes, m: parts are centimetres.
const LENGTH_UNIT_M: Real = 0.01;

/// rapier 0.30 applies a motor's force limit once per solver iteration and
/// once more in its stabilisation pass, so a blocked motor pushes with
/// (n + 1) / n of its limit (measured: 4.0, 3.0, 2.5, 2.25 N for a 2 N
/// limit at n = 1, 2, 4, 8). Scaled back here; tests check the contact
/// forces equal the grip force.
fn motor_force_scale(iterations: usize) -> Real {
    iterations as Real / (iterations as Real + 1.0)
}

impl ClosingResult {
    /// The part's rigid motion during closing in the frame the grasp was
    /// given in (the part's or the image's): what maps a point of the part
    /// before closing to where it ends up.
    pub fn object_motion(&self, grasp: &Grasp) -> Isometry {
        let frame = grasp.pose().frame();
        let com = Vector::new(self.object_com[0], self.object_com[1]);
        let com0 = com - Vector::new(self.object_shift_m[0], self.object_shift_m[1]);
        frame
            * Isometry::translation(com.x, com.y)
            * Isometry::rotation(self.object_turn_rad)
            * Isometry::translation(-com0.x, -com0.y)
            * frame.inverse()
    }
}

/// Width under which the tips count as closed on nothing, m.
pub const CLOSED_ON_NOTHING_M: Real = 0.0005;

/// Area sample points (relative to the centroid) and their mass share.
fn area_samples(part: &Part, n: usize) -> Vec<Point> {
    let (lo, hi) = part.polygon.bounds();
    let spacing = (part.polygon.area() / n as Real).sqrt();
    let c = part.polygon.centroid();
    let mut pts = Vec::new();
    let mut y = lo.y + spacing / 2.0;
    while y < hi.y {
        let mut x = lo.x + spacing / 2.0;
        while x < hi.x {
            let p = Point::new(x, y);
            if part.polygon.contains(&p) {
                pts.push(Point::from(p - c));
            }
            x += spacing;
        }
        y += spacing;
    }
    if pts.is_empty() {
        pts.push(Point::origin());
    }
    pts
}

/// One tip's contact impulses summed over the hold.
#[derive(Debug, Clone, Copy)]
struct HeldContact {
    /// Normal impulse, N s.
    impulse: Real,
    /// Normal impulse times |n . axis|, N s.
    axial: Real,
    /// Normal impulse times the contact point, N s m.
    weighted: Vector,
    /// Extent of the loaded contact points across the axis, m.
    y_lo: Real,
    y_hi: Real,
}

impl Default for HeldContact {
    fn default() -> Self {
        Self {
            impulse: 0.0,
            axial: 0.0,
            weighted: Vector::zeros(),
            y_lo: Real::INFINITY,
            y_hi: Real::NEG_INFINITY,
        }
    }
}

impl HeldContact {
    /// Adds one step's contacts of `tip` with `object`.
    fn add(
        &mut self,
        narrow: &NarrowPhase,
        colliders: &ColliderSet,
        tip: ColliderHandle,
        object: ColliderHandle,
    ) {
        let Some(pair) = narrow.contact_pair(tip, object) else {
            return;
        };
        let pos1 = colliders[pair.collider1].position();
        for manifold in &pair.manifolds {
            let along = manifold.data.normal.x.abs();
            for contact in &manifold.points {
                let j = contact.data.impulse;
                if j <= 0.0 {
                    continue;
                }
                let p = pos1 * contact.local_p1;
                self.impulse += j;
                self.axial += j * along;
                self.weighted += p.coords * j;
                self.y_lo = self.y_lo.min(p.y);
                self.y_hi = self.y_hi.max(p.y);
            }
        }
    }

    /// The mean normal force over `held_s`, N, and the mean normal's
    /// cosine to the axis.
    fn mean(&self, held_s: Real) -> (Real, Real) {
        if self.impulse <= 0.0 || held_s <= 0.0 {
            return (0.0, 1.0);
        }
        (self.impulse / held_s, self.axial / self.impulse)
    }
}

/// The settled squeeze from the hold's sums: each tip's mean normal
/// force, at most what its motor pressing `grip_n` along the axis can
/// give on a contact of that slant (`grip_n / cos`, the slant capped at
/// [`MAX_SLANT_RAD`]); then the two tips' pushes along the axis balanced
/// to within `table_n`, the table friction that can hold the part
/// against the difference (the stronger tip's push brought down).
fn settle(held: &[HeldContact; 2], held_s: Real, grip_n: Real, table_n: Real) -> [TipContact; 2] {
    let means = held.map(|h| h.mean(held_s));
    let cos_floor = MAX_SLANT_RAD.cos();
    let mut normal = means.map(|(n, cos)| n.min(grip_n / cos.max(cos_floor)));
    let push = |k: usize, normal: &[Real; 2]| normal[k] * means[k].1;
    let (weak, strong) = if push(0, &normal) <= push(1, &normal) {
        (0, 1)
    } else {
        (1, 0)
    };
    let most = push(weak, &normal) + table_n;
    if push(strong, &normal) > most {
        normal[strong] = most / means[strong].1.max(cos_floor);
    }
    [0, 1].map(|k| {
        let h = &held[k];
        let loaded = h.impulse > 0.0;
        let centre = if loaded {
            h.weighted / h.impulse
        } else {
            Vector::zeros()
        };
        TipContact {
            normal_force_n: normal[k],
            slant_rad: means[k].1.clamp(0.0, 1.0).acos(),
            centre: [centre.x, centre.y],
            spread_m: if loaded { h.y_hi - h.y_lo } else { 0.0 },
        }
    })
}

/// Simulates closing the gripper at `grasp` on `part`.
pub fn close(
    part: &Part,
    grasp: &Grasp,
    gripper: &GripperSpec,
    config: &SimConfig,
) -> ClosingResult {
    let geo = &gripper.geometry;
    let iterations = solver_iterations(gripper.force_n);
    let to_gripper = grasp.pose().frame().inverse();
    let outline = part.polygon.transformed(&to_gripper);
    let com0 = outline.centroid();
    let local = outline.transformed(&Isometry::translation(-com0.x, -com0.y));

    let mut bodies = RigidBodySet::new();
    let mut colliders = ColliderSet::new();
    let mut joints = ImpulseJointSet::new();

    let tips_group = InteractionGroups::new(Group::GROUP_1, Group::GROUP_2);
    let object_group = InteractionGroups::new(Group::GROUP_2, Group::GROUP_1);
    let mu_tip = part.physics.mu_tip;

    let object = bodies.insert(
        RigidBodyBuilder::dynamic()
            .translation(com0.coords)
            .can_sleep(false)
            .build(),
    );
    let object_collider = colliders.insert_with_parent(
        ColliderBuilder::new(SharedShape::compound(local.convex_pieces()))
            // rapier's 2D density is per area: kg/m^3 times the thickness.
            .density(part.physics.density_kg_m3 * part.physics.thickness_m)
            .friction(mu_tip)
            .friction_combine_rule(CoefficientCombineRule::Max)
            .restitution(0.0)
            .collision_groups(object_group),
        object,
        &mut bodies,
    );

    let ground = bodies.insert(RigidBodyBuilder::fixed().build());
    let (hd, hw) = (geo.tip_depth_m / 2.0, geo.tip_width_m / 2.0);
    let start = grasp.b_m / 2.0 + hd;
    let mut tips = [RigidBodyHandle::invalid(); 2];
    let mut tip_colliders = [ColliderHandle::invalid(); 2];
    for (k, side) in [-1.0 as Real, 1.0].into_iter().enumerate() {
        let tip = bodies.insert(
            RigidBodyBuilder::dynamic()
                .translation(Vector::new(side * start, 0.0))
                .can_sleep(false)
                .build(),
        );
        tip_colliders[k] = colliders.insert_with_parent(
            ColliderBuilder::cuboid(hd, hw)
                .density(gripper.tip_mass_kg / (geo.tip_depth_m * geo.tip_width_m))
                .friction(mu_tip)
                .friction_combine_rule(CoefficientCombineRule::Max)
                .restitution(0.0)
                .collision_groups(tips_group),
            tip,
            &mut bodies,
        );
        // Travel from the open position to the centre (inner faces meet).
        let limits = if side < 0.0 {
            [-start, -hd]
        } else {
            [hd, start]
        };
        let joint = PrismaticJointBuilder::new(Vector::x_axis())
            .local_anchor1(Point::origin())
            .local_anchor2(Point::origin())
            .limits(limits)
            .motor_model(MotorModel::ForceBased)
            .motor_velocity(-side * gripper.close_speed_m_s, 100.0 * gripper.force_n)
            .motor_max_force(gripper.force_n * motor_force_scale(iterations));
        joints.insert(ground, tip, joint, true);
        tips[k] = tip;
    }

    let samples = area_samples(part, config.friction_samples);
    let mass = part.mass_kg();
    let dm = mass / samples.len() as Real;
    let coulomb = part.physics.mu_table * dm * config.gravity_m_s2;

    let params = IntegrationParameters {
        dt: config.dt_s,
        // Parts are centimetres, not metres: scale rapier's tolerances
        // (allowed penetration, prediction distance) down with them.
        length_unit: LENGTH_UNIT_M,
        // Stiff contacts: at rapier's default 30 Hz a 20 g tip pressing
        // 2 N sinks ~3 mm into the part; at 300 Hz well under 0.1 mm.
        // The sink grows with the force over the stiffness, which grows
        // with the frequency squared: so the frequency grows with the
        // root of the grip, and a 200 N tip sinks as little as a 2 N one.
        contact_natural_frequency: CONTACT_HZ * (gripper.force_n / 2.0).max(1.0).sqrt(),
        num_solver_iterations: iterations,
        // Critically damped: rapier's default 5 (over-damped, "softer")
        // left a steel bar between 5 N tips jittering for the whole run.
        contact_damping_ratio: 1.0,
        // rapier pushes overlapping bodies apart at most this fast, by
        // default 10 length units (10 cm) a second: about the tips' own
        // closing speed, so a tip pressing a light part (2 N on 2.4 g of
        // plastic, 20 N on 16 g of steel) sank through it faster than the
        // contact pushed back, and the grasp read as pushed out. Three
        // times the closing speed keeps up with any tip at four
        // iterations (unbounded, a heavy part squeezed at 200 N was
        // thrown sideways); the finer substeps of a strong grip need it
        // as many times more (at three times, 200 N sank through 20 g).
        normalized_max_corrective_velocity: 3.0
            * gripper.close_speed_m_s
            * (iterations as Real / SOLVER_ITERATIONS as Real)
            / LENGTH_UNIT_M,
        ..IntegrationParameters::default()
    };
    let mut pipeline = PhysicsPipeline::new();
    let mut islands = IslandManager::new();
    let mut broad = DefaultBroadPhase::new();
    let mut narrow = NarrowPhase::new();
    let mut multibody = MultibodyJointSet::new();
    let mut ccd = CCDSolver::new();
    let gravity = Vector::zeros();

    let steps = (config.max_time_s / config.dt_s).ceil() as usize;
    let hold_steps = (HOLD_S / config.dt_s).ceil().max(1.0) as usize;
    let mut quiet = 0;
    let mut t = 0.0;
    let mut settled = false;
    // Steps held once closing ended (settled, or out of time).
    let mut held_steps: Option<usize> = None;
    let mut held = [HeldContact::default(); 2];
    // (gap, shift, turn) after each step, for the path.
    let mut trace: Vec<(Real, [Real; 2], Real)> = Vec::with_capacity(steps);
    loop {
        {
            let body = &mut bodies[object];
            let (v, w) = (*body.linvel(), body.angvel());
            let rot = *body.rotation();
            let (mut force, mut torque) = (Vector::zeros(), 0.0);
            for s in &samples {
                let r = rot * s.coords;
                let vp = v + Vector::new(-w * r.y, w * r.x);
                let stop = vp * (dm / config.dt_s);
                let f = if stop.norm() > coulomb {
                    stop * (coulomb / stop.norm())
                } else {
                    stop
                };
                force -= f;
                torque -= r.x * f.y - r.y * f.x;
            }
            body.reset_forces(false);
            body.reset_torques(false);
            body.add_force(force, false);
            body.add_torque(torque, false);
        }
        pipeline.step(
            &gravity,
            &params,
            &mut islands,
            &mut broad,
            &mut narrow,
            &mut bodies,
            &mut colliders,
            &mut joints,
            &mut multibody,
            &mut ccd,
            &(),
            &(),
        );
        let width = bodies[tips[1]].translation().x - bodies[tips[0]].translation().x - 2.0 * hd;
        if let Some(n) = &mut held_steps {
            // Holding the closed grasp: its contacts, step by step.
            for (k, sum) in held.iter_mut().enumerate() {
                sum.add(&narrow, &colliders, tip_colliders[k], object_collider);
            }
            *n += 1;
            if *n >= hold_steps || width < CLOSED_ON_NOTHING_M {
                break;
            }
            continue;
        }
        t += config.dt_s;
        let now = &bodies[object];
        trace.push((
            width,
            [now.translation().x - com0.x, now.translation().y - com0.y],
            now.rotation().angle(),
        ));
        if width < CLOSED_ON_NOTHING_M {
            break;
        }
        let still = |h: RigidBodyHandle| bodies[h].linvel().norm() < 1e-3;
        let object_still = still(object) && bodies[object].angvel().abs() < 1e-2;
        if t > 0.02 && still(tips[0]) && still(tips[1]) && object_still {
            quiet += 1;
            if quiet >= 10 {
                settled = true;
                held_steps = Some(0);
            }
        } else {
            quiet = 0;
        }
        if trace.len() >= steps && held_steps.is_none() {
            // Out of time unsettled: what it holds is what the hold finds.
            held_steps = Some(0);
        }
    }

    let width = bodies[tips[1]].translation().x - bodies[tips[0]].translation().x - 2.0 * hd;
    let body = &bodies[object];
    let com = body.translation();
    let held_s = held_steps.unwrap_or(0) as Real * config.dt_s;
    let table_n = part.physics.mu_table * mass * config.gravity_m_s2;
    let contacts = settle(&held, held_s, gripper.force_n, table_n);
    let pushed_out = width < CLOSED_ON_NOTHING_M;
    ClosingResult {
        final_width_m: width.max(0.0),
        pushed_out,
        object_shift_m: [com.x - com0.x, com.y - com0.y],
        object_turn_rad: body.rotation().angle(),
        object_com: [com.x, com.y],
        contacts,
        settle_time_s: t,
        settled: settled || pushed_out,
        path: path_of(&trace),
    }
}

/// Samples a closing's trace at [`PATH_FRACTIONS`] of the tips' travel
/// while the part moved.
fn path_of(trace: &[(Real, [Real; 2], Real)]) -> [PathPoint; PATH_FRACTIONS.len()] {
    let moved = |&(_, s, a): &(Real, [Real; 2], Real)| s[0].hypot(s[1]) > 1e-5 || a.abs() > 1e-4;
    let (Some(start), Some(end)) = (trace.iter().position(moved), trace.last()) else {
        return Default::default();
    };
    // The gap before the step in which the part first moved.
    let g0 = if start > 0 {
        trace[start - 1].0
    } else {
        trace[0].0
    };
    PATH_FRACTIONS.map(|f| {
        let gap = g0 - f * (g0 - end.0);
        let &(_, shift_m, turn_rad) = trace[start..].iter().find(|p| p.0 <= gap).unwrap_or(end);
        PathPoint { shift_m, turn_rad }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A tip held `s` seconds at `force_n` on a contact whose normal is
    /// `slant_deg` off the axis, at `y`.
    fn held(force_n: Real, slant_deg: Real, s: Real) -> HeldContact {
        let j = force_n * s;
        HeldContact {
            impulse: j,
            axial: j * slant_deg.to_radians().cos(),
            weighted: Vector::new(0.01, 0.002) * j,
            y_lo: -0.003,
            y_hi: 0.007,
        }
    }

    #[test]
    fn a_spike_on_a_flat_face_is_brought_down_to_the_grip() {
        // One tip read 35 N, its partner 1.9 N: no settled squeeze gives
        // that; each tip presses at most its 2 N, and the pair balances.
        let out = settle(
            &[held(35.0, 0.0, 0.05), held(1.9, 0.0, 0.05)],
            0.05,
            2.0,
            0.05,
        );
        assert!((out[0].normal_force_n - 1.95).abs() < 1e-4, "{out:?}");
        assert!((out[1].normal_force_n - 1.9).abs() < 1e-4, "{out:?}");
        assert!((out[0].centre[0] - 0.01).abs() < 1e-6 && (out[0].spread_m - 0.01).abs() < 1e-6);
    }

    #[test]
    fn a_slanted_edge_raises_the_normal_force_by_the_cosine() {
        // At 30 degrees a 2 N push along the axis presses 2 / cos 30 =
        // 2.31 N onto the edge; the flat partner's 2 N balances its push.
        let out = settle(
            &[held(9.0, 30.0, 0.05), held(2.0, 0.0, 0.05)],
            0.05,
            2.0,
            0.01,
        );
        let want = 2.0 / 30f32.to_radians().cos();
        assert!((out[0].normal_force_n - want).abs() < 1e-3, "{out:?}");
        assert!((out[0].slant_rad.to_degrees() - 30.0).abs() < 0.01);
        // Beyond the steepest slant, no more than its cosine allows.
        let steep = settle(
            &[held(50.0, 89.0, 0.05), held(50.0, 89.0, 0.05)],
            0.05,
            2.0,
            0.0,
        );
        let most = 2.0 / MAX_SLANT_RAD.cos();
        assert!(
            steep.iter().all(|c| (c.normal_force_n - most).abs() < 1e-3),
            "{steep:?}"
        );
    }

    #[test]
    fn a_tip_that_never_touched_reads_no_force() {
        let out = settle(
            &[HeldContact::default(), held(2.0, 0.0, 0.05)],
            0.05,
            2.0,
            0.1,
        );
        assert_eq!(out[0].normal_force_n, 0.0);
        assert_eq!(out[0].spread_m, 0.0);
        // Its partner pushes against the table alone: at most its friction.
        assert!((out[1].normal_force_n - 0.1).abs() < 1e-6, "{out:?}");
    }
}
