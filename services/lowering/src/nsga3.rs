//! NSGA-III's reference-point survival (Deb & Jain 2014) as a moors
//! survival operator; everything else (sampling, SBX, mutation, random
//! mating selection, the generational loop) is moors'.
//!
//! Why not moors' own `Nsga3ReferencePointsSurvival` (0.2.11): it subtracts
//! the ideal point twice when it normalises, and a splitting front whose
//! points share an objective value (frequent here: f1 is a pixel count and
//! many poses collide by the same amount) gives it 0 / 0, so it panics
//! comparing NaN distances. This one normalises each objective by the
//! ideal and nadir of the candidates (the paper's hyperplane intercepts
//! coincide with the nadir for two objectives on a convex front) and
//! treats an objective without spread as already normalised.

use moors::genetic::D12;
use moors::non_dominated_sorting::fast_non_dominated_sorting;
use moors::survival::SurvivalOperator;
use moors::{Population, RandomGenerator};
use ndarray::{Array1, Array2, Axis, Ix2};

/// Survival by niching around fixed reference directions.
#[derive(Debug, Clone)]
pub struct ReferenceSurvival {
    /// One row per reference direction, on the unit simplex.
    pub reference: Array2<f64>,
}

impl ReferenceSurvival {
    /// `n` evenly spaced directions for two objectives.
    pub fn two_objectives(n: usize) -> Self {
        let n = n.max(2);
        let reference = Array2::from_shape_fn((n, 2), |(k, m)| {
            let a = k as f64 / (n - 1) as f64;
            if m == 0 { a } else { 1.0 - a }
        });
        Self { reference }
    }

    /// Each row of `f` (normalised) to its nearest reference line: (index,
    /// perpendicular distance).
    fn associate(&self, f: &Array2<f64>) -> Vec<(usize, f64)> {
        f.rows()
            .into_iter()
            .map(|s| {
                let s2 = s.dot(&s);
                self.reference
                    .rows()
                    .into_iter()
                    .enumerate()
                    .map(|(j, w)| {
                        let sw = s.dot(&w);
                        (j, (s2 - sw * sw / w.dot(&w)).max(0.0))
                    })
                    .min_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)))
                    .expect("at least two reference directions")
            })
            .collect()
    }
}

fn normalised(f: &Array2<f64>) -> Array2<f64> {
    let ideal = f.fold_axis(Axis(0), f64::INFINITY, |a, &b| a.min(b));
    let nadir = f.fold_axis(Axis(0), f64::NEG_INFINITY, |a, &b| a.max(b));
    let range: Array1<f64> = (&nadir - &ideal).mapv(|r| if r > 1e-12 { r } else { 1.0 });
    (f - &ideal) / &range
}

impl SurvivalOperator for ReferenceSurvival {
    type FDim = Ix2;

    fn operate<ConstrDim>(
        &mut self,
        population: Population<Ix2, ConstrDim>,
        num_survive: usize,
        rng: &mut impl RandomGenerator,
    ) -> Population<Ix2, ConstrDim>
    where
        ConstrDim: D12,
    {
        let fronts = fast_non_dominated_sorting(&population.fitness, num_survive);
        let mut chosen: Vec<usize> = Vec::with_capacity(num_survive);
        let mut ranks: Vec<usize> = Vec::with_capacity(num_survive);
        for (rank, front) in fronts.iter().enumerate() {
            if chosen.len() + front.len() <= num_survive {
                chosen.extend_from_slice(front);
                ranks.extend(std::iter::repeat_n(rank, front.len()));
                continue;
            }
            // The splitting front: niche by reference direction, normalising
            // over everything kept so far plus this front.
            let pool: Vec<usize> = chosen.iter().chain(front).copied().collect();
            let f = normalised(&population.fitness.select(Axis(0), &pool));
            let links = self.associate(&f);
            let mut niche = vec![0usize; self.reference.nrows()];
            for &(j, _) in &links[..chosen.len()] {
                niche[j] += 1;
            }
            let mut open: Vec<(usize, usize, f64)> = front
                .iter()
                .zip(&links[chosen.len()..])
                .map(|(&i, &(j, d))| (i, j, d))
                .collect();
            while chosen.len() < num_survive && !open.is_empty() {
                // The least crowded direction that still has a candidate.
                let least = open.iter().map(|&(_, j, _)| niche[j]).min().expect("open");
                let dirs: Vec<usize> = {
                    let mut d: Vec<usize> = open
                        .iter()
                        .filter(|&&(_, j, _)| niche[j] == least)
                        .map(|&(_, j, _)| j)
                        .collect();
                    d.sort_unstable();
                    d.dedup();
                    d
                };
                let j = dirs[rng.gen_range_usize(0, dirs.len())];
                let members: Vec<usize> = (0..open.len()).filter(|&k| open[k].1 == j).collect();
                let k = if niche[j] == 0 {
                    *members
                        .iter()
                        .min_by(|&&a, &&b| open[a].2.total_cmp(&open[b].2).then(a.cmp(&b)))
                        .expect("a direction with candidates")
                } else {
                    members[rng.gen_range_usize(0, members.len())]
                };
                chosen.push(open[k].0);
                ranks.push(rank);
                niche[j] += 1;
                open.swap_remove(k);
            }
            break;
        }
        let mut survivors = population.selected(&chosen);
        survivors.set_rank(Array1::from(ranks));
        survivors
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use moors::MOORandomGenerator;
    use ndarray::array;

    #[test]
    fn a_front_of_equal_collision_counts_survives_without_nan_and_spreads() {
        // Five individuals on one front with the same f1 (moors' operator
        // panics here) and a dominated one.
        let genes = Array2::from_shape_fn((6, 3), |(r, c)| (r * 3 + c) as f64 / 20.0);
        let fitness = array![
            [0.0, 0.05],
            [0.0, 0.05],
            [0.0, 0.05],
            [3.0, 0.01],
            [9.0, 0.0],
            [9.0, 0.07]
        ];
        let population = Population::new_unconstrained(genes, fitness);
        let mut survival = ReferenceSurvival::two_objectives(5);
        let mut rng = MOORandomGenerator::new_from_seed(Some(1));
        let kept = survival.operate(population, 4, &mut rng);
        assert_eq!(kept.len(), 4);
        let f1: Vec<f64> = kept.fitness.column(0).to_vec();
        // The two ends of the front survive; the dominated one does not.
        assert!(
            f1.contains(&9.0) && f1.contains(&3.0) && f1.contains(&0.0),
            "{f1:?}"
        );
        assert!(!kept.fitness.rows().into_iter().any(|r| r[1] == 0.07));
    }
}
