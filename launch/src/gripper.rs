//! The cell's gripper: a gripper file (`--gripper gripper.toml`) or the
//! launch file's `[gripper]` table, in the units a datasheet gives.
//!
//! ```toml
//! tip_depth_mm = 6      # along the closing axis
//! tip_width_mm = 30     # across it
//! b_max_mm = 60         # largest opening between the tips' inner faces
//! grip_force_n = 50     # per tip
//! closing_speed_mm_s = 100
//! mu_tip = 0.5          # tip-part friction of its jaws
//! clearance_mm = 2      # kept from the part while lowering
//! ```
//!
//! Every key may be left out: the design gripper's value stands (tips
//! 10 x 20 mm, b_max 80 mm, 2 N, 100 mm/s, the material's tip friction,
//! 2 mm clearance).

use std::path::Path;

use anyhow::{Context, bail};
use graspline_proto::{DEFAULT_CLEARANCE_M, DEFAULT_GRIP_FORCE_N, PhysicalParams, TipGeometry};
use serde::{Deserialize, Serialize};

/// The closing speed the simulator closes at, and so the speed every
/// network learned, mm/s.
pub const LEARNED_CLOSING_SPEED_MM_S: f32 = 100.0;

/// A gripper file.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct GripperFile {
    /// Tip extent along the closing axis, mm.
    pub tip_depth_mm: f32,
    /// Tip extent across the closing axis, mm.
    pub tip_width_mm: f32,
    /// Largest opening between the tips' inner faces, mm.
    pub b_max_mm: f32,
    /// Grip force per tip, N (none: the design gripper's 2 N, or what the
    /// command line gives).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub grip_force_n: Option<f32>,
    /// Closing speed of each tip while free, mm/s.
    pub closing_speed_mm_s: f32,
    /// Tip-part friction of the jaws (none: the material's).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mu_tip: Option<f32>,
    /// Clearance the open tips keep from the part, mm.
    pub clearance_mm: f32,
}

impl Default for GripperFile {
    fn default() -> Self {
        let tips = TipGeometry::default();
        Self {
            tip_depth_mm: tips.tip_depth_m * 1e3,
            tip_width_mm: tips.tip_width_m * 1e3,
            b_max_mm: tips.b_max_m * 1e3,
            grip_force_n: None,
            closing_speed_mm_s: LEARNED_CLOSING_SPEED_MM_S,
            mu_tip: None,
            clearance_mm: DEFAULT_CLEARANCE_M * 1e3,
        }
    }
}

impl GripperFile {
    /// Reads and checks a gripper file; every error names the file.
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading the gripper file {}", path.display()))?;
        let file: Self = toml::from_str(&text).map_err(|e| {
            anyhow::anyhow!(
                "{}: {}",
                path.display(),
                e.message().lines().next().unwrap_or("not a gripper file")
            )
        })?;
        file.check()
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        Ok(file)
    }

    /// Why this gripper cannot be planned with, if it cannot.
    pub fn check(&self) -> anyhow::Result<()> {
        if let Some(why) = self.tips().problem() {
            bail!("{why}");
        }
        crate::stages::check_clearance_mm(self.clearance_mm)
            .map_err(|e| anyhow::anyhow!("clearance_mm {e}"))?;
        if let Some(f) = self.grip_force_n
            && !(f.is_finite() && f > 0.0)
        {
            bail!("grip_force_n {f} is not a positive number");
        }
        if let Some(mu) = self.mu_tip
            && !(mu.is_finite() && mu >= 0.0)
        {
            bail!("mu_tip {mu} is not a number >= 0");
        }
        let v = self.closing_speed_mm_s;
        if !(v.is_finite() && v > 0.0) {
            bail!("closing_speed_mm_s {v} is not a positive number");
        }
        Ok(())
    }

    /// The tips as the wire carries them.
    pub fn tips(&self) -> TipGeometry {
        TipGeometry {
            tip_depth_m: self.tip_depth_mm / 1e3,
            tip_width_m: self.tip_width_mm / 1e3,
            b_max_m: self.b_max_mm / 1e3,
        }
    }

    /// The clearance, m.
    pub fn clearance_m(&self) -> f32 {
        self.clearance_mm / 1e3
    }

    /// `physics` with this gripper's force and tip friction where it
    /// gives them.
    pub fn apply(&self, physics: &mut PhysicalParams) {
        physics.grip_force_n = self.grip_force_n.unwrap_or(DEFAULT_GRIP_FORCE_N);
        if let Some(mu) = self.mu_tip {
            physics.mu_tip = mu;
        }
    }

    /// What of this gripper the models do not know, each in a line: a
    /// closing speed other than the simulator's (the tips' impact on the
    /// part scales with it).
    pub fn unlearned(&self) -> Vec<String> {
        let v = self.closing_speed_mm_s;
        if (v - LEARNED_CLOSING_SPEED_MM_S).abs() > 0.05 * LEARNED_CLOSING_SPEED_MM_S {
            vec![format!(
                "closing speed {v} mm/s: the Closing network and the simulator close at \
                 {LEARNED_CLOSING_SPEED_MM_S} mm/s, so how far the tips push the part at \
                 another speed is extrapolated"
            )]
        } else {
            Vec::new()
        }
    }

    /// The file's text, for a child process's `--gripper`.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a gripper file is plain numbers")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_empty_file_is_the_design_gripper_and_a_datasheet_reads_in_mm() {
        let design: GripperFile = toml::from_str("").unwrap();
        assert_eq!(design, GripperFile::default());
        assert_eq!(design.tips(), TipGeometry::default());
        let cell: GripperFile = toml::from_str(
            "tip_depth_mm = 6\ntip_width_mm = 30\nb_max_mm = 60\ngrip_force_n = 50\nmu_tip = 0.5\n",
        )
        .unwrap();
        cell.check().unwrap();
        assert!((cell.tips().tip_width_m - 0.03).abs() < 1e-7);
        let mut physics = PhysicalParams::preset(graspline_proto::Material::Steel);
        cell.apply(&mut physics);
        assert_eq!((physics.grip_force_n, physics.mu_tip), (50.0, 0.5));
        let again: GripperFile = toml::from_str(&cell.to_toml()).unwrap();
        assert_eq!(again, cell);
    }

    #[test]
    fn a_gripper_the_patch_cannot_show_or_a_typo_is_refused_in_a_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("g.toml");
        for (text, says) in [
            ("b_max_mm = 95\n", "spans 115 mm"),
            ("tip_depth_mm = 0\n", "tip depth 0 m"),
            ("grip_force_n = -5\n", "grip_force_n -5"),
            ("grip_force = 5\n", "unknown field"),
            ("clearance_mm = 50\n", "clearance_mm"),
        ] {
            std::fs::write(&path, text).unwrap();
            let err = GripperFile::load(&path).unwrap_err().to_string();
            assert!(
                err.contains(says) && err.contains("g.toml"),
                "{text}: {err}"
            );
            assert_eq!(err.lines().count(), 1, "{err}");
        }
        let slow = GripperFile {
            closing_speed_mm_s: 20.0,
            ..GripperFile::default()
        };
        assert!(slow.unlearned()[0].contains("20 mm/s"));
        assert!(GripperFile::default().unlearned().is_empty());
    }
}
