//! The Lowering stage's logic, one candidate at a time: the learned model
//! (ELM + an optimiser) or the exact twin, swappable behind one type. A
//! pass carries the pose and the gripper image after lowering on to
//! Closing; a drop says why with the numbers behind it; a malformed
//! candidate is dropped as invalid, never a panic.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use graspline_camera::GripperView;
use graspline_geometry::math::{Point, Real, unit};
use graspline_geometry::{GripperGeometry, GripperPose2};
use graspline_proto::{
    BinaryMask, Candidate, DropEvent, Evidence, GripperPose, ReasonCode, Stage, Verdict,
};

use crate::bits::{TipTable, check_patch};
use crate::clearance::kept_on_patch;
use crate::elm::Elm;
use crate::exact::{SearchGrid, decide, opening_at};
use crate::search::{Optimiser, Problem, SearchConfig, search};

/// Which implementation decides.
#[derive(Debug)]
pub enum Implementation {
    /// The Lowering Model: the ELM's tip images searched by an optimiser.
    Learned {
        /// The model.
        elm: Arc<Elm>,
        /// Its tips on the search lattice, built once at start.
        table: Arc<TipTable>,
        /// The optimiser.
        optimiser: Optimiser,
        /// The tables of the ELMs of each gripper's tips grown by each
        /// clearance asked for (their guards, [`Elm::for_guard`]), by the
        /// tips and the clearance in micrometres: built on first use,
        /// about 3 s the first time on a machine and a fraction of that
        /// from the cache after.
        guards: Arc<Mutex<HashMap<GuardKey, Arc<TipTable>>>>,
    },
    /// The exact twin (no model).
    Exact,
}

/// A guard table's key: the tips' sides and b_max, and the clearance, in
/// micrometres.
type GuardKey = [u32; 4];

/// The stage. The gripper's tips come with each candidate
/// ([`Candidate::tips`]): one stage serves any gripper.
#[derive(Debug)]
pub struct LoweringStage {
    /// Who decides.
    pub implementation: Implementation,
    /// Optimiser budget.
    pub search: SearchConfig,
    /// The twin's angle grid.
    pub grid: SearchGrid,
    /// The gripper-camera view made for Closing.
    pub view: GripperView,
    /// Base seed; each candidate's search is seeded by it and the patch
    /// searched, so a replayed candidate gets the same answer.
    pub seed: u64,
}

impl LoweringStage {
    /// The learned stage with `optimiser`.
    /// The tables of the default clearance are made here, at start, so
    /// that the first candidate does not wait for them.
    pub fn learned(elm: Elm, optimiser: Optimiser) -> Self {
        let table = TipTable::for_elm_cached(&elm, crate::bits::default_cache_dir().as_deref());
        let edge = elm.patch.m_per_px * EDGE_PX;
        let stage = Self::learned_shared(Arc::new(elm), Arc::new(table), optimiser);
        stage.tips_for(
            &GripperGeometry::default(),
            graspline_proto::DEFAULT_CLEARANCE_M + edge,
        );
        stage
    }

    /// The learned stage on a model and table already loaded (several
    /// stages in one process share them).
    pub fn learned_shared(elm: Arc<Elm>, table: Arc<TipTable>, optimiser: Optimiser) -> Self {
        Self::with(Implementation::Learned {
            elm,
            table,
            optimiser,
            guards: Arc::default(),
        })
    }

    /// The learned model's tip table for `geometry`'s tips keeping
    /// `clearance_m`: the model's own for the design gripper at none,
    /// else the guard ELM's of those tips (see
    /// [`Implementation::Learned`]); `None` for the twin.
    pub fn tips_for(&self, geometry: &GripperGeometry, clearance_m: Real) -> Option<Arc<TipTable>> {
        let Implementation::Learned {
            elm, table, guards, ..
        } = &self.implementation
        else {
            return None;
        };
        let um = |m: Real| (m * 1e6).round() as u32;
        let key = [
            um(geometry.tip_depth_m),
            um(geometry.tip_width_m),
            um(geometry.b_max_m),
            um(clearance_m),
        ];
        if key[3] == 0 && *geometry == GripperGeometry::default() {
            return Some(table.clone());
        }
        // A poisoned lock only means another thread panicked while
        // building: the tables in it are whole.
        let mut guards = guards.lock().unwrap_or_else(|e| e.into_inner());
        let built = guards.entry(key).or_insert_with(|| {
            let cache = crate::bits::default_cache_dir();
            Arc::new(TipTable::for_clearance(
                elm,
                geometry,
                clearance_m,
                cache.as_deref(),
            ))
        });
        Some(built.clone())
    }

    /// The exact twin.
    pub fn exact() -> Self {
        Self::with(Implementation::Exact)
    }

    fn with(implementation: Implementation) -> Self {
        Self {
            implementation,
            search: SearchConfig::default(),
            grid: SearchGrid::default(),
            view: GripperView::default(),
            seed: 1,
        }
    }

    /// A short name: "nsga2", "gde3", "nsga3" or "exact".
    pub fn name(&self) -> &'static str {
        match &self.implementation {
            Implementation::Learned { optimiser, .. } => optimiser.name(),
            Implementation::Exact => "exact",
        }
    }

    /// Decides one candidate.
    pub fn process(&self, c: &Candidate) -> Verdict {
        let Some(patch) = &c.patch else {
            return invalid(c, "no ceiling patch".into());
        };
        let side = match &self.implementation {
            Implementation::Learned { table, .. } => table.side(),
            Implementation::Exact => 51,
        };
        // A larger patch is welcome: the learned search sees its centre
        // (the side it was trained on), and the exact twin all of it, so
        // that tips shifted and open wide are judged on what they reach.
        let centre = if patch.width() >= side && patch.height() >= side {
            match patch.crop_centred(
                i64::from(patch.width() / 2),
                i64::from(patch.height() / 2),
                side,
            ) {
                Ok(p) => p,
                Err(e) => return invalid(c, format!("patch: {e}")),
            }
        } else {
            patch.clone()
        };
        if let Err(e) = check_patch(&centre, side, c.m_per_px) {
            return invalid(c, e.to_string());
        }
        if let Some(why) = graspline_proto::clearance_problem(c.clearance_m) {
            return invalid(c, why);
        }
        if let Some(why) = c.tips.problem() {
            return invalid(c, why);
        }
        // The clearance asked is from the part's real edge; a mask places
        // that edge anywhere up to a pixel beyond the last part pixel's
        // centre, so the tips keep it plus that pixel from the centres.
        let clearance = mask_clearance(c);
        let geometry = GripperGeometry::from(c.tips);
        let wider = patch.width() > centre.width() && patch.height() > centre.height();
        let view = if wider { patch } else { &centre };
        let (pose, evidence) = match &self.implementation {
            Implementation::Learned { elm, optimiser, .. } => {
                if (c.m_per_px - elm.patch.m_per_px).abs() > 0.01 * elm.patch.m_per_px {
                    return invalid(
                        c,
                        format!(
                            "patch at {:.2} mm/px; the Lowering model was trained at {:.2} mm/px (resample the image, or use the exact twin)",
                            c.m_per_px * 1e3,
                            elm.patch.m_per_px * 1e3
                        ),
                    );
                }
                // The search runs on the guards' images: a guard at
                // b - 2C stands where the real tips at b stand.
                let table = self
                    .tips_for(&geometry, clearance)
                    .expect("a learned stage has tips");
                let guard = geometry.guarded(clearance);
                let problem =
                    match Problem::new(&table, &centre, c.m_per_px, &guard, self.search.t_max_m) {
                        Ok(p) => p,
                        Err(e) => return invalid(c, e.to_string()),
                    };
                // Keyed by what is searched, not by ids: the same patch
                // gets the same answer in any object, run or replay.
                let seed = self.seed ^ crate::candidates::picture_seed(&centre);
                let found = match search(&problem, *optimiser, &self.search, seed) {
                    Ok(f) => f,
                    Err(e) => return invalid(c, e.to_string()),
                };
                let mut pose = found
                    .pose
                    .map(|p| (p.b_m + 2.0 * clearance, p.theta_rad, p.t_m));
                let mut numbers = vec![
                    ("min_collision_px", found.min_collision_px as Real),
                    (
                        "min_collision_b_m",
                        found.min_collision_b_m + 2.0 * clearance,
                    ),
                    ("evaluations", found.evaluations as Real),
                ];
                // The ELM's tip images are a pixel off at an edge at
                // worst: the pose it found is checked on the patch's
                // geometry and opened at its angle until its guards clear
                // every part pixel; where it cannot open, the exact twin
                // decides (the evidence says which).
                let exact = || decide(view, c.m_per_px, &geometry, &self.grid, clearance).pose;
                pose = match pose {
                    Some((b, theta, t)) => {
                        match opening_at(&centre, c.m_per_px, &geometry, clearance, (theta, t), b) {
                            Some(b2) => {
                                numbers.push(("opened_by_m", b2 - b));
                                Some((b2, theta, t))
                            }
                            None => {
                                numbers.push(("exact_fallback", 1.0));
                                exact()
                            }
                        }
                    }
                    // The search saw only its window; where the patch
                    // shows more, a pose with a tip beyond that window
                    // may still be free, and the twin looks for it.
                    None if wider => {
                        let found = exact();
                        numbers.push(("wide_view_exact", 1.0));
                        found
                    }
                    None => None,
                };
                (pose, numbers)
            }
            Implementation::Exact => {
                let d = decide(view, c.m_per_px, &geometry, &self.grid, clearance);
                (
                    d.pose,
                    vec![("min_collision_px", d.min_collision_px as Real)],
                )
            }
        };
        let mut evidence = evidence;
        evidence.push(("clearance_m", c.clearance_m));
        evidence.push(("mask_clearance_m", clearance));
        match pose {
            Some((b, theta, t)) => {
                // What the pose kept from the part's edge at worst (a pixel
                // nearer than from the mask's part pixels), beside what was
                // asked: a person checks one against the other.
                let kept = kept_on_patch(view, c.m_per_px, &geometry, (b, theta, t));
                evidence.push(("clearance_kept_m", kept - c.m_per_px * EDGE_PX));
                self.pass(c, patch, (b, theta, t), &evidence)
            }
            None => self.drop_out(c, view, &evidence),
        }
    }

    fn pass(
        &self,
        c: &Candidate,
        patch: &BinaryMask,
        (b, theta, t): (Real, Real, Real),
        numbers: &[(&str, Real)],
    ) -> Verdict {
        let mut next = c.clone();
        next.pose = Some(GripperPose {
            b_m: b,
            theta_rad: theta,
            t_m: t,
        });
        next.evidence.extend(evidence(
            &[("b_m", b), ("theta_rad", theta), ("t_m", t)]
                .into_iter()
                .chain(numbers.iter().copied())
                .collect::<Vec<_>>(),
        ));
        // The gripper view Closing reads, over whatever the patch shows
        // (pixel (u, v) covers [u, u + 1) x [v, v + 1) patch pixels).
        let mpp = c.m_per_px;
        let centre = Point::new(
            (patch.width() / 2) as Real * mpp + mpp / 2.0,
            (patch.height() / 2) as Real * mpp + mpp / 2.0,
        ) + unit(theta) * t;
        let pose = GripperPose2 {
            centre,
            theta_rad: theta,
            b_m: b,
        };
        next.image = Some(self.view.render(patch, mpp, &pose, &c.tips.into(), b));
        Verdict::Pass(Box::new(next))
    }

    fn drop_out(&self, c: &Candidate, patch: &BinaryMask, numbers: &[(&str, Real)]) -> Verdict {
        // The opening it would need: the twin with a gripper that opens
        // as wide as the patch, on the patch framed by empty table (at
        // least that much: the part may go on beyond the patch).
        let geometry = GripperGeometry::from(c.tips);
        let wide = GripperGeometry {
            b_max_m: patch.width() as Real * c.m_per_px * 2.0,
            ..geometry
        };
        let margin = patch.width();
        let framed = BinaryMask::from_fn(
            patch.width() + 2 * margin,
            patch.height() + 2 * margin,
            |u, v| {
                u >= margin
                    && v >= margin
                    && u - margin < patch.width()
                    && v - margin < patch.height()
                    && patch.get(u - margin, v - margin)
            },
        );
        let needed = framed
            .ok()
            .and_then(|framed| {
                decide(&framed, c.m_per_px, &wide, &self.grid, mask_clearance(c)).pose
            })
            .map(|(b, _, _)| b);
        let keeping = if c.clearance_m > 0.0 {
            format!(" keeping {:.1} mm clear", c.clearance_m * 1e3)
        } else {
            String::new()
        };
        let least = numbers
            .iter()
            .find(|(n, _)| *n == "min_collision_px")
            .map_or(0.0, |&(_, v)| v);
        let mut all: Vec<(&str, Real)> = numbers.to_vec();
        all.push(("b_max_m", geometry.b_max_m));
        if let Some(b) = needed {
            all.push(("needed_b_m", b));
        }
        let detail = match needed {
            Some(b) => format!(
                "no collision-free pose{keeping} within b_max = {:.3} m: at best the open tips cover {least:.0} object px (a tip beyond the patch counting as covering); this point needs an opening of {b:.3} m or more",
                geometry.b_max_m
            ),
            None => format!(
                "no collision-free pose{keeping} within b_max = {:.3} m: at best the open tips cover {least:.0} object px, and no opening clears the part within the patch",
                geometry.b_max_m
            ),
        };
        Verdict::Drop(DropEvent {
            id: c.id,
            of: c.of,
            stage: Stage::Lowering,
            reason: ReasonCode::NoCollisionFreePose,
            detail,
            evidence: evidence(&all),
        })
    }
}

fn evidence(items: &[(&str, Real)]) -> Vec<Evidence> {
    items
        .iter()
        .map(|&(name, value)| Evidence {
            stage: Stage::Lowering,
            name: name.to_owned(),
            value,
        })
        .collect()
}

/// Pixels from a mask's last part pixel centre to where the part's real
/// edge may lie: up to the next pixel's centre.
pub const EDGE_PX: Real = 1.5;

/// The clearance the tips keep from the part pixels' centres of `c`'s
/// mask, so as to keep `c.clearance_m` from the real edge.
pub fn mask_clearance(c: &Candidate) -> Real {
    c.clearance_m + c.m_per_px * EDGE_PX
}

fn invalid(c: &Candidate, why: String) -> Verdict {
    Verdict::invalid(c, Stage::Lowering, why)
}
