//! The whole part beside the Lifting network's picture. The gripper view
//! is 94 mm across, and a third of the test grasps' parts reach past its
//! edge after closing: the network saw part of what the grip must hold,
//! and scored MCC 0.78 on those grasps against 0.86 on the rest (400 test
//! parts, RESULTS.md "Session 27"). Whether a grip holds turns on the
//! part's weight and how far from the tips it acts (the simulator's limit
//! surface, `graspline_sim::lifting`), and both come from the whole mask
//! the source has: its area and its centre of mass.

use crate::NetError;
use crate::data::Split;
use crate::encoder::{GRAVITY_M_S2, Physics};
use crate::mirror::Mirror;

/// Numbers [`WholePart::inputs`] gives the network.
pub const WHOLE_PART_INPUTS: usize = 5;

/// Area the network reads as 1, m^2: a 100 mm square (the default parts'
/// 400 to 4,200 mm^2 read as 0.04 to 0.42; the committed weights learned
/// this scale).
const AREA_SCALE: f32 = 0.01;
/// Centre-of-mass distance the network reads as 1, m: about the view's
/// half width.
const COM_SCALE: f32 = 0.05;
/// Largest weight-to-grip ratio passed on: a part four times too heavy
/// for its grip is lost however the rest looks.
const LOAD_CAP: f32 = 4.0;
/// Lever the moment load measures the tips' friction torque on, m: a
/// centimetre, about a tip's half length (the simulator's tips turn a part
/// on a patch, so their torque grows with the grip like their force).
const GRIP_LEVER_M: f32 = 0.01;
/// Largest moment load passed on.
const MOMENT_CAP: f32 = 10.0;

/// A part's area and centre of mass in the gripper frame (m, x along the
/// closing axis), after closing for the Lifting network.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WholePart {
    /// Area, m^2.
    pub area_m2: f32,
    /// Centre of mass, gripper frame, m.
    pub com_m: [f32; 2],
}

impl WholePart {
    /// The part after the closing motion `q -> R(turn) q + shift` about the
    /// gripper centre (the Closing network's and the datasets' convention).
    pub fn moved(&self, shift_m: [f32; 2], turn_rad: f32) -> Self {
        let [x, y] = self.com_m;
        let (s, c) = turn_rad.sin_cos();
        Self {
            com_m: [c * x - s * y + shift_m[0], s * x + c * y + shift_m[1]],
            ..*self
        }
    }

    /// The part's weight over what friction at both tips can carry
    /// (`W / (2 mu F)`, the limit surface's tangential term alone).
    pub fn load(&self, physics: &Physics) -> f32 {
        let weight = self.area_m2 * physics.areal_density_kg_m2 * GRAVITY_M_S2;
        let capacity = 2.0 * physics.mu_tip * physics.grip_force_n;
        if capacity > 0.0 {
            (weight / capacity).min(LOAD_CAP)
        } else {
            LOAD_CAP
        }
    }

    /// The weight's moment about the grip centre over the friction at
    /// both tips on [`GRIP_LEVER_M`] (`W r / (2 mu F l)`): how hard the
    /// part pulls to turn out of the tips, without units.
    pub fn moment_load(&self, physics: &Physics) -> f32 {
        let weight = self.area_m2 * physics.areal_density_kg_m2 * GRAVITY_M_S2;
        let r = self.com_m[0].hypot(self.com_m[1]);
        let capacity = 2.0 * physics.mu_tip * physics.grip_force_n * GRIP_LEVER_M;
        if capacity > 0.0 {
            (weight * r / capacity).min(MOMENT_CAP)
        } else {
            MOMENT_CAP
        }
    }

    /// How [`Self::inputs`] reads the part, for a network's
    /// [`crate::weights::Terms`].
    pub fn terms() -> String {
        format!(
            "whole part: area / {AREA_SCALE} m^2, centre of mass x, y / {COM_SCALE} m in the gripper frame \
             mirrored with the picture, load W / (2 mu_tip F) up to {LOAD_CAP}, moment load \
             W r / (2 mu_tip F {GRIP_LEVER_M} m) up to {MOMENT_CAP}"
        )
    }

    /// The network's input in the view `mirror` shows: area, centre of
    /// mass (mirrored like the picture), [`Self::load`] and
    /// [`Self::moment_load`], each of order one.
    pub fn inputs(&self, physics: &Physics, mirror: Mirror) -> [f32; WHOLE_PART_INPUTS] {
        let [x, y] = mirror.point(self.com_m);
        [
            self.area_m2 / AREA_SCALE,
            x / COM_SCALE,
            y / COM_SCALE,
            self.load(physics),
            self.moment_load(physics),
        ]
    }

    /// Each sample's part from a set's `part_area` and `com` tensor
    /// (`part_com` after closing, `part_com_before` before); a set made
    /// before they were written is refused with the command that remakes
    /// it.
    pub fn of_split(
        split: &Split,
        dir: &std::path::Path,
        com: &str,
    ) -> Result<Vec<Self>, NetError> {
        for name in ["part_area", com] {
            if !split.tensors.iter().any(|c| c.name == name) {
                return Err(NetError::Input(format!(
                    "{}: the set has no {name:?} (the whole part's extent), which the Lifting \
                     network reads; remake it with `graspline sim dataset --kind lifting --out {}`",
                    dir.display(),
                    dir.display()
                )));
            }
        }
        let (area, _) = split.f32s("part_area")?;
        let (xy, shape) = split.f32s(com)?;
        if shape != [2] {
            return Err(NetError::Input(format!(
                "{}: {com:?} is {shape:?} per sample, want [2]",
                dir.display()
            )));
        }
        Ok(area
            .iter()
            .zip(xy.chunks_exact(2))
            .map(|(&area_m2, c)| Self {
                area_m2,
                com_m: [c[0], c[1]],
            })
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_quarter_turn_and_a_shift_move_the_centre_of_mass_and_keep_the_area() {
        let part = WholePart {
            area_m2: 0.004,
            com_m: [0.02, 0.0],
        };
        let moved = part.moved([0.001, -0.002], std::f32::consts::FRAC_PI_2);
        assert_eq!(moved.area_m2, 0.004);
        assert!((moved.com_m[0] - 0.001).abs() < 1e-6, "{moved:?}");
        assert!((moved.com_m[1] - 0.018).abs() < 1e-6, "{moved:?}");
    }

    #[test]
    fn the_load_grows_with_weight_and_falls_with_grip_and_the_mirror_moves_the_centre() {
        let steel = Physics::preset(graspline_proto::Material::Steel);
        let part = WholePart {
            area_m2: 0.002,
            com_m: [0.01, 0.03],
        };
        // 2,000 mm^2 of 5 mm steel weighs 0.77 N.
        let expected =
            0.002 * steel.areal_density_kg_m2 * 9.81 / (2.0 * steel.mu_tip * steel.grip_force_n);
        assert!((part.load(&steel) - expected.min(LOAD_CAP)).abs() < 1e-5);
        let firmer = Physics {
            grip_force_n: 2.0 * steel.grip_force_n,
            ..steel
        };
        assert!(part.load(&steel) < LOAD_CAP && part.load(&firmer) < part.load(&steel));
        let seen = part.inputs(&steel, Mirror::default());
        let flipped = part.inputs(&steel, Mirror { x: false, y: true });
        assert!((seen[0] - 0.2).abs() < 1e-6, "{seen:?}");
        assert_eq!((flipped[1], flipped[2]), (seen[1], -seen[2]));
        assert_eq!(flipped[3], seen[3]);
        // 0.77 N at 31.6 mm from the grip centre over 2 x 0.25 x 2 N on 1 cm.
        let r = 0.01f32.hypot(0.03);
        let moment =
            part.area_m2 * steel.areal_density_kg_m2 * 9.81 * r / (2.0 * 0.25 * 2.0 * 0.01);
        assert!((seen[4] - moment.min(MOMENT_CAP)).abs() < 1e-4, "{seen:?}");
        assert!(part.moment_load(&firmer) < part.moment_load(&steel));
    }
}
