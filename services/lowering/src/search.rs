//! The Lowering Model's bi-objective search over (b, theta, t): f1 = object
//! pixels under the ELM-predicted tips, f2 = b. The decision: among the
//! final population's poses with f1 = 0, the one with the smallest b; none
//! means the candidate cannot be lowered.
//!
//! Genes live in the unit cube: b = x0 b_max, theta = x1 pi and
//! t = (2 x2 - 1) min(t_max, b / 2), so the candidate always lies between
//! the open tips (a gripper shifted wholly to one side of the point would
//! not grasp there). Each tip is evaluated at the nearest point of the tip
//! table's lattice (0.5 mm of inner-face distance, 1 degree), and that
//! lattice pose is what is reported: the decision is exactly the one the
//! ELM's images at that pose give.

use std::cell::Cell;

use graspline_geometry::GripperGeometry;
use graspline_geometry::math::Real;
use graspline_proto::BinaryMask;
use moors::selection::SelectionOperator;
use moors::selection::moo::{Nsga2RankAndScoringSelection, Nsga3RandomSelection};
use moors::survival::SurvivalOperator;
use moors::survival::moo::Nsga2RankCrowdingSurvival;
use moors::{
    AlgorithmBuilder, ConstraintsFn, GaussianMutation, RandomGenerator, SamplingOperator,
    SimulatedBinaryCrossover, duplicates::NoDuplicatesCleaner,
};
use ndarray::{Array1, Array2, ArrayView1, Ix2};

use crate::bits::{ObjectBits, PatchError, TipTable, check_patch};
use crate::gde3;
use crate::nsga3::ReferenceSurvival;

/// The optimisers compared in the paper.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Optimiser {
    /// NSGA-II (moors).
    Nsga2,
    /// NSGA-III with Das-Dennis reference directions (moors).
    Nsga3,
    /// Generalised differential evolution 3 (ours: moors has none).
    Gde3,
}

impl Optimiser {
    /// All three, in the paper's table order.
    pub const ALL: [Optimiser; 3] = [Optimiser::Gde3, Optimiser::Nsga2, Optimiser::Nsga3];

    /// Lower-case name, as on the command line and in JSON.
    pub fn name(self) -> &'static str {
        match self {
            Optimiser::Nsga2 => "nsga2",
            Optimiser::Nsga3 => "nsga3",
            Optimiser::Gde3 => "gde3",
        }
    }

    /// Parses [`Self::name`].
    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|o| o.name() == s)
    }
}

/// Population and budget of a search.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SearchConfig {
    /// Individuals kept per generation (default 60).
    pub population: usize,
    /// Generations after the initial one (default 40).
    pub generations: usize,
    /// Largest gripper translation |t| along the closing axis, m (0.02).
    pub t_max_m: Real,
}

impl Default for SearchConfig {
    fn default() -> Self {
        Self {
            population: 60,
            generations: 40,
            t_max_m: 0.02,
        }
    }
}

/// A gripper pose at the lattice point it was evaluated at.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LatticePose {
    /// Opening, m.
    pub b_m: Real,
    /// Angle of the closing axis, rad in [0, pi).
    pub theta_rad: Real,
    /// Translation along the closing axis, m.
    pub t_m: Real,
    /// Lattice indices of the two tips (distance, direction), for
    /// [`TipTable::tip`].
    pub tips: [(Option<usize>, usize); 2],
}

/// What one search found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SearchOutcome {
    /// The smallest-b collision-free pose of the final population.
    pub pose: Option<LatticePose>,
    /// Fewest colliding pixels seen over every evaluation (0 when a free
    /// pose was found): the evidence for a drop.
    pub min_collision_px: u32,
    /// The opening of that least-colliding pose, m.
    pub min_collision_b_m: Real,
    /// Objective evaluations made.
    pub evaluations: usize,
}

/// One patch's objectives, ready to search.
#[derive(Debug)]
pub struct Problem<'a> {
    table: &'a TipTable,
    object: ObjectBits,
    b_max_m: Real,
    t_max_m: Real,
    /// Per lattice direction, the farthest inner-face distance at which a
    /// tip stays in the patch ([`GripperGeometry::reach_in_window`]).
    reach: Vec<Real>,
    /// A tip's pixels and depth: a tip partly out of the patch counts the
    /// share of its pixels beyond the reach, as nothing is known there
    /// (the ELM's images end at the patch's edge). A share, not all, so
    /// the search is led back into view.
    tip_px: Real,
    tip_depth_m: Real,
    /// The searched tips and the patch's half side, m.
    geometry: GripperGeometry,
    window_m: Real,
    evaluations: Cell<usize>,
    least: Cell<(u32, Real)>,
}

impl<'a> Problem<'a> {
    /// The search problem for `patch` (the candidate at its centre).
    pub fn new(
        table: &'a TipTable,
        patch: &BinaryMask,
        m_per_px: Real,
        geometry: &GripperGeometry,
        t_max_m: Real,
    ) -> Result<Self, PatchError> {
        check_patch(patch, table.side(), m_per_px)?;
        let window = crate::exact::half_window_m(patch, m_per_px);
        let directions = (std::f32::consts::TAU / table.phi_step_rad).round() as usize;
        Ok(Self {
            table,
            object: ObjectBits::new(patch),
            b_max_m: geometry.b_max_m,
            t_max_m,
            reach: (0..directions)
                .map(|j| geometry.reach_in_window(j as Real * table.phi_step_rad, window))
                .collect(),
            tip_px: geometry.tip_depth_m * geometry.tip_width_m / (m_per_px * m_per_px),
            tip_depth_m: geometry.tip_depth_m,
            geometry: *geometry,
            window_m: window,
            evaluations: Cell::new(0),
            least: Cell::new((u32::MAX, 0.0)),
        })
    }

    /// The widest half-opening at `theta` and shift share `tau` (t = tau
    /// min(t_max, half)) whose tips stay in the patch, within b_max.
    fn widest_half(&self, theta: Real, tau: Real) -> Real {
        let reach = self.geometry.reach_in_window(theta, self.window_m);
        let tau = tau.abs();
        // half + tau min(t_max, half) <= reach.
        let half = if reach - tau * self.t_max_m >= self.t_max_m {
            reach - tau * self.t_max_m
        } else {
            reach / (1.0 + tau)
        };
        half.clamp(0.0, self.b_max_m / 2.0)
    }

    /// The lattice pose of genes `x` (unit cube): x0 the opening as a
    /// share of the widest that keeps the tips in the patch at that angle
    /// and shift, so every gene is a pose the patch can judge.
    pub fn pose(&self, x: [f64; 3]) -> LatticePose {
        let theta = x[1] as Real * std::f32::consts::PI;
        let tau = 2.0 * x[2] as Real - 1.0;
        let half = x[0] as Real * self.widest_half(theta, tau);
        let t = tau * self.t_max_m.min(half);
        let (right, j) = self.table.snap(half + t, theta);
        let (left, k) = self.table.snap(half - t, theta + std::f32::consts::PI);
        // Both tips snap to the lattice; the pose reported is theirs.
        let step = self.table.r_step_m;
        let (r, l) = (
            right.map_or(half + t, |i| i as Real * step),
            left.map_or(half - t, |i| i as Real * step),
        );
        LatticePose {
            b_m: r + l,
            theta_rad: (j as Real * self.table.phi_step_rad) % std::f32::consts::PI,
            t_m: (r - l) / 2.0,
            tips: [(right, j), (left, k)],
        }
    }

    /// How far the tip at lattice point (i, j) reaches beyond the patch,
    /// m (0 in view; beyond the table, a whole tip).
    fn beyond_view(&self, i: Option<usize>, j: usize) -> Real {
        match i {
            Some(i) => {
                (i as Real * self.table.r_step_m - self.reach[j % self.reach.len()]).max(0.0)
            }
            None => self.tip_depth_m,
        }
    }

    fn in_view(&self, i: Option<usize>, j: usize) -> bool {
        self.beyond_view(i, j) == 0.0
    }

    /// Object pixels under the predicted tips at `pose`, a tip reaching
    /// beyond the patch counting at least one pixel and up to all its
    /// pixels, by how far.
    pub fn collisions(&self, pose: &LatticePose) -> u32 {
        pose.tips
            .iter()
            .map(|&(i, j)| match self.beyond_view(i, j) {
                0.0 => self.object.overlap(&self.table.tip(i, j)),
                out => {
                    let share = (out / self.tip_depth_m).min(1.0);
                    (share * self.tip_px).ceil().max(1.0) as u32
                        + self.object.overlap(&self.table.tip(i, j))
                }
            })
            .sum()
    }

    /// The predicted tips at `pose` as a patch-sized mask (the evidence a
    /// person checks: these tips, this patch, no overlap).
    pub fn tips_mask(&self, pose: &LatticePose) -> BinaryMask {
        let [(i, j), (k, l)] = pose.tips;
        self.table
            .mask(&[self.table.tip(i, j), self.table.tip(k, l)])
    }

    /// (f1, f2) of genes `x`, counted.
    pub fn objectives(&self, x: [f64; 3]) -> (u32, Real) {
        let pose = self.pose(x);
        let f1 = self.collisions(&pose);
        self.evaluations.set(self.evaluations.get() + 1);
        if f1 < self.least.get().0 {
            self.least.set((f1, pose.b_m));
        }
        (f1, pose.b_m)
    }

    fn fitness(&self, genes: &Array2<f64>) -> Array2<f64> {
        let mut out = Array2::zeros((genes.nrows(), 2));
        for (r, row) in genes.rows().into_iter().enumerate() {
            let (f1, b) = self.objectives(genes3(row));
            out[(r, 0)] = f64::from(f1);
            out[(r, 1)] = f64::from(b);
        }
        out
    }

    /// The paper's decision over a final population's genes.
    fn decide<'g>(&self, genes: impl Iterator<Item = [f64; 3]> + 'g) -> SearchOutcome {
        let mut best: Option<LatticePose> = None;
        for x in genes {
            let pose = self.pose(x);
            if self.collisions(&pose) == 0 && best.is_none_or(|b| pose.b_m < b.b_m) {
                best = Some(pose);
            }
        }
        let best = best.map(|p| self.closed_down(p));
        let (least, least_b) = self.least.get();
        SearchOutcome {
            pose: best,
            min_collision_px: if best.is_some() { 0 } else { least },
            min_collision_b_m: least_b,
            evaluations: self.evaluations.get(),
        }
    }
}

impl Problem<'_> {
    /// Closes a collision-free pose's tips towards the candidate, one
    /// lattice step at a time and each tip on its own, while they stay
    /// free and |t| within t_max. The objective b is separable per tip at a
    /// fixed angle, and an evolutionary search stops short of it: GDE3's
    /// differences are all zero in b on the open-face start, NSGA-II's
    /// mutation only approaches it (the first pipeline run showed GDE3
    /// poses at b_max on 1 cm wide parts).
    fn closed_down(&self, pose: LatticePose) -> LatticePose {
        let n = self.table.radii();
        let step = self.table.r_step_m;
        let [(right, j), (left, k)] = pose.tips;
        let mut at = [right.unwrap_or(n), left.unwrap_or(n)];
        let angle = [j, k];
        let free = |i: usize, a: usize| {
            let i = Some(i).filter(|&i| i < n);
            self.in_view(i, a) && self.object.overlap(&self.table.tip(i, a)) == 0
        };
        loop {
            let mut moved = false;
            for side in 0..2 {
                let (mine, other) = (at[side], at[1 - side]);
                if mine == 0 {
                    continue;
                }
                let t = (mine as Real - 1.0 - other as Real).abs() * step / 2.0;
                if t <= self.t_max_m + 1e-6 && free(mine - 1, angle[side]) {
                    at[side] = mine - 1;
                    moved = true;
                }
            }
            if !moved {
                break;
            }
        }
        if at == [right.unwrap_or(n), left.unwrap_or(n)] {
            return pose;
        }
        let (r, l) = (at[0] as Real * step, at[1] as Real * step);
        LatticePose {
            b_m: r + l,
            theta_rad: pose.theta_rad,
            t_m: (r - l) / 2.0,
            tips: [
                (Some(at[0]).filter(|&i| i < n), j),
                (Some(at[1]).filter(|&i| i < n), k),
            ],
        }
    }
}

fn genes3(row: ArrayView1<'_, f64>) -> [f64; 3] {
    [row[0], row[1], row[2]]
}

/// The initial population: on the fully open face (x0 = 1, b = b_max)
/// with the angles stratified (one per 180/n degrees) and t uniform. A
/// collision-free pose, when one exists, is most often found widest open,
/// and some exist only in a window of a few degrees: stratifying samples
/// such a window at once, and evolution then closes b down. (Measured on
/// the 343 test patches, clean MCC of NSGA-II: uniform start 0.75 and half
/// open 0.96 at 40 x 40; three quarters open 0.98 and all open 1.00 at
/// 60 x 40; RESULTS.md.)
#[derive(Debug, Clone, Copy)]
pub struct OpenStart;

impl OpenStart {
    /// `n` starting genes from `uniform` draws in [0, 1).
    pub fn genes(n: usize, uniform: &mut dyn FnMut() -> f64) -> Vec<[f64; 3]> {
        (0..n)
            .map(|k| [1.0, (k as f64 + uniform()) / n as f64, uniform()])
            .collect()
    }
}

impl SamplingOperator for OpenStart {
    fn sample_individual(&self, num_vars: usize, rng: &mut impl RandomGenerator) -> Array1<f64> {
        Array1::from_shape_fn(num_vars, |_| rng.gen_range_f64(0.0, 1.0))
    }

    fn operate(
        &self,
        population_size: usize,
        _num_vars: usize,
        rng: &mut impl RandomGenerator,
    ) -> Array2<f64> {
        let genes = Self::genes(population_size, &mut || rng.gen_range_f64(0.0, 1.0));
        Array2::from_shape_fn((population_size, 3), |(r, k)| genes[r][k])
    }
}

/// Genes stay in the unit cube; no other constraint.
struct UnitCube;

impl ConstraintsFn for UnitCube {
    type Dim = ndarray::Ix2;
    fn call(&self, genes: &Array2<f64>) -> Array2<f64> {
        Array2::zeros((genes.nrows(), 0))
    }
    fn lower_bound(&self) -> Option<f64> {
        Some(0.0)
    }
    fn upper_bound(&self) -> Option<f64> {
        Some(1.0)
    }
}

/// Why a search could not run (a moors failure: a bug, not bad input).
#[derive(Debug, thiserror::Error)]
#[error("{optimiser} failed: {reason}")]
pub struct SearchError {
    optimiser: &'static str,
    reason: String,
}

/// One moors GA run with the given mating selection and survival;
/// variation as PlatEMO's defaults (the paper's toolbox): SBX (eta 20)
/// with probability 1 and one gene in three mutated. Returns the final
/// population's genes.
fn evolve<Sel, Sur>(
    problem: &Problem<'_>,
    selector: Sel,
    survivor: Sur,
    config: &SearchConfig,
    seed: u64,
) -> Result<Array2<f64>, String>
where
    Sel: SelectionOperator<FDim = Ix2>,
    Sur: SurvivalOperator<FDim = Ix2>,
{
    let mut ga = AlgorithmBuilder::default()
        .sampler(OpenStart)
        .selector(selector)
        .survivor(survivor)
        .crossover(SimulatedBinaryCrossover::new(20.0))
        .mutation(GaussianMutation::new(1.0 / 3.0, 0.1))
        .duplicates_cleaner(NoDuplicatesCleaner)
        .fitness_fn(|g: &Array2<f64>| problem.fitness(g))
        .constraints_fn(UnitCube)
        .num_vars(3)
        .population_size(config.population)
        .num_offsprings(config.population)
        .num_iterations(config.generations.max(1))
        .crossover_rate(1.0)
        .mutation_rate(1.0)
        .keep_infeasible(true)
        .seed(seed)
        .build()
        .map_err(|e| e.to_string())?;
    ga.run().map_err(|e| e.to_string())?;
    ga.population
        .map(|p| p.genes)
        .ok_or_else(|| "no population".to_owned())
}

/// Runs `optimiser` on `problem`; the same seed gives the same outcome.
pub fn search(
    problem: &Problem<'_>,
    optimiser: Optimiser,
    config: &SearchConfig,
    seed: u64,
) -> Result<SearchOutcome, SearchError> {
    let fail = |e: &dyn std::fmt::Display| SearchError {
        optimiser: optimiser.name(),
        reason: e.to_string(),
    };
    let population = match optimiser {
        Optimiser::Nsga2 => evolve(
            problem,
            Nsga2RankAndScoringSelection::new(),
            Nsga2RankCrowdingSurvival::new(),
            config,
            seed,
        )
        .map_err(|e| fail(&e))?,
        // Our reference-point survival (see `nsga3`) in moors' loop.
        Optimiser::Nsga3 => evolve(
            problem,
            Nsga3RandomSelection::new(),
            ReferenceSurvival::two_objectives(config.population),
            config,
            seed,
        )
        .map_err(|e| fail(&e))?,
        Optimiser::Gde3 => {
            let genes = gde3::run(
                &|x| {
                    let (f1, b) = problem.objectives(x);
                    [f64::from(f1), f64::from(b)]
                },
                &OpenStart::genes,
                &gde3::Gde3Config {
                    population: config.population,
                    generations: config.generations,
                    ..gde3::Gde3Config::default()
                },
                seed,
            );
            Array2::from_shape_fn((genes.len(), 3), |(r, k)| genes[r][k])
        }
    };
    Ok(problem.decide(population.rows().into_iter().map(genes3)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::elm::{Elm, ElmConfig};
    use crate::tip_image::PatchSpec;

    fn table() -> TipTable {
        let elm = Elm::train(
            &ElmConfig {
                hidden: 200,
                b_step_m: 0.002,
                theta_step_deg: 3.0,
                ..ElmConfig::default()
            },
            &GripperGeometry::default(),
            PatchSpec::default(),
            &|_| {},
        );
        TipTable::build(&elm, 0.002, 2.0)
    }

    fn bar(width_px: u32) -> BinaryMask {
        // A bar across the whole patch, `width_px` wide along x.
        BinaryMask::from_fn(51, 51, |u, _| u.abs_diff(25) * 2 < width_px).unwrap()
    }

    #[test]
    fn every_optimiser_lowers_onto_a_narrow_bar_across_it_and_not_onto_a_wide_one() {
        let table = table();
        let geometry = GripperGeometry::default();
        let config = SearchConfig::default();
        for optimiser in Optimiser::ALL {
            let narrow = Problem::new(&table, &bar(11), 0.002, &geometry, 0.02).unwrap();
            let found = search(&narrow, optimiser, &config, 7).unwrap();
            let pose = found
                .pose
                .unwrap_or_else(|| panic!("{optimiser:?} {found:?}"));
            // 11 px = 2.2 cm: the tips must straddle it, across the bar,
            // and close down to it (within the lattice and a pixel a side).
            assert!(
                pose.b_m > 0.02 && pose.b_m <= 0.03,
                "{optimiser:?} {pose:?}"
            );
            let across = pose.theta_rad.cos().abs();
            assert!(across > 0.7, "{optimiser:?} {pose:?}");
            assert_eq!(found.min_collision_px, 0);

            let wide = Problem::new(&table, &bar(51), 0.002, &geometry, 0.02).unwrap();
            let none = search(&wide, optimiser, &config, 7).unwrap();
            assert_eq!(none.pose, None, "{optimiser:?}");
            assert!(none.min_collision_px > 0, "{optimiser:?}");
            assert!(none.evaluations >= config.population * config.generations);
        }
    }

    #[test]
    fn a_search_is_reproducible_from_its_seed() {
        let table = table();
        let geometry = GripperGeometry::default();
        let patch = bar(15);
        let run = |seed| {
            let p = Problem::new(&table, &patch, 0.002, &geometry, 0.02).unwrap();
            search(&p, Optimiser::Nsga2, &SearchConfig::default(), seed).unwrap()
        };
        assert_eq!(run(3), run(3));
        assert_eq!(
            search(
                &Problem::new(&table, &patch, 0.002, &geometry, 0.02).unwrap(),
                Optimiser::Gde3,
                &SearchConfig::default(),
                3
            )
            .unwrap(),
            search(
                &Problem::new(&table, &patch, 0.002, &geometry, 0.02).unwrap(),
                Optimiser::Gde3,
                &SearchConfig::default(),
                3
            )
            .unwrap()
        );
    }
}
