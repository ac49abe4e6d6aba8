//! Generalised differential evolution 3 (Kukkonen & Lampinen 2005) for
//! two objectives on the unit cube; moors has no GDE3. DE/rand/1/bin
//! trials; a trial replaces its parent when it weakly dominates it, is
//! dropped when the parent dominates it, and otherwise both survive; the
//! grown population is cut back by non-dominated rank, then crowding
//! distance (moors' sorting).

use moors::non_dominated_sorting::fast_non_dominated_sorting;
use ndarray::Array2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Control parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gde3Config {
    /// Individuals kept (at least 4).
    pub population: usize,
    /// Generations after the initial one.
    pub generations: usize,
    /// Crossover rate CR (PlatEMO default 1).
    pub crossover: f64,
    /// Differential weight F (PlatEMO default 0.5).
    pub weight: f64,
}

impl Default for Gde3Config {
    fn default() -> Self {
        Self {
            population: 40,
            generations: 40,
            crossover: 1.0,
            weight: 0.5,
        }
    }
}

type Genes = [f64; 3];
/// The initial population: `n` genes from a source of uniform draws.
pub type Initial = dyn Fn(usize, &mut dyn FnMut() -> f64) -> Vec<Genes>;
type Objectives = [f64; 2];

fn weakly_dominates(a: &Objectives, b: &Objectives) -> bool {
    a[0] <= b[0] && a[1] <= b[1]
}

fn dominates(a: &Objectives, b: &Objectives) -> bool {
    weakly_dominates(a, b) && a != b
}

/// Crowding distance of each member of `front` (indices into `f`).
fn crowding(front: &[usize], f: &[Objectives]) -> Vec<f64> {
    let mut d = vec![0.0; front.len()];
    for m in [0, 1] {
        let mut order: Vec<usize> = (0..front.len()).collect();
        order.sort_by(|&a, &b| f[front[a]][m].total_cmp(&f[front[b]][m]));
        let (lo, hi) = (f[front[order[0]]][m], f[front[*order.last().unwrap()]][m]);
        d[order[0]] = f64::INFINITY;
        d[*order.last().unwrap()] = f64::INFINITY;
        if hi > lo {
            for w in order.windows(3) {
                d[w[1]] += (f[front[w[2]]][m] - f[front[w[0]]][m]) / (hi - lo);
            }
        }
    }
    d
}

/// Keeps `n` of (x, f) by rank, then by crowding distance.
fn truncate(x: Vec<Genes>, f: Vec<Objectives>, n: usize) -> (Vec<Genes>, Vec<Objectives>) {
    if x.len() <= n {
        return (x, f);
    }
    let fit = Array2::from_shape_fn((f.len(), 2), |(r, m)| f[r][m]);
    let mut keep = Vec::with_capacity(n);
    for front in fast_non_dominated_sorting(&fit, n) {
        if keep.len() + front.len() <= n {
            keep.extend_from_slice(&front);
            continue;
        }
        // The last front that fits only in part: the least crowded first.
        let d = crowding(&front, &f);
        let mut order: Vec<usize> = (0..front.len()).collect();
        order.sort_by(|&a, &b| d[b].total_cmp(&d[a]).then(a.cmp(&b)));
        keep.extend(order.iter().take(n - keep.len()).map(|&k| front[k]));
        break;
    }
    (
        keep.iter().map(|&k| x[k]).collect(),
        keep.iter().map(|&k| f[k]).collect(),
    )
}

/// Runs GDE3 and returns the final population's genes.
pub fn run(
    evaluate: &dyn Fn(Genes) -> Objectives,
    initial: &Initial,
    config: &Gde3Config,
    seed: u64,
) -> Vec<Genes> {
    let np = config.population.max(4);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut x: Vec<Genes> = initial(np, &mut || rng.random());
    let mut f: Vec<Objectives> = x.iter().map(|&g| evaluate(g)).collect();
    for _ in 0..config.generations {
        let (mut nx, mut nf) = (Vec::with_capacity(2 * np), Vec::with_capacity(2 * np));
        for i in 0..np {
            let mut pick = || loop {
                let r = rng.random_range(0..np);
                if r != i {
                    break r;
                }
            };
            let (r1, mut r2, mut r3) = (pick(), pick(), pick());
            while r2 == r1 {
                r2 = pick();
            }
            while r3 == r1 || r3 == r2 {
                r3 = pick();
            }
            let forced = rng.random_range(0..3);
            let mut u = x[i];
            for (k, gene) in u.iter_mut().enumerate() {
                if k == forced || rng.random_bool(config.crossover) {
                    let v = x[r1][k] + config.weight * (x[r2][k] - x[r3][k]);
                    // Out of the box: a random point between parent and edge.
                    *gene = if v < 0.0 {
                        x[i][k] * rng.random::<f64>()
                    } else if v > 1.0 {
                        x[i][k] + (1.0 - x[i][k]) * rng.random::<f64>()
                    } else {
                        v
                    };
                }
            }
            let fu = evaluate(u);
            if weakly_dominates(&fu, &f[i]) {
                nx.push(u);
                nf.push(fu);
            } else if dominates(&f[i], &fu) {
                nx.push(x[i]);
                nf.push(f[i]);
            } else {
                nx.extend([x[i], u]);
                nf.extend([f[i], fu]);
            }
        }
        (x, f) = truncate(nx, nf, np);
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gde3_spreads_along_a_known_front() {
        // f1 = x0, f2 = 1 - sqrt(x0) + x1^2 + x2^2: the front is x1 = x2 = 0.
        let eval = |x: Genes| [x[0], 1.0 - x[0].sqrt() + x[1] * x[1] + x[2] * x[2]];
        let config = Gde3Config {
            generations: 100,
            ..Gde3Config::default()
        };
        let uniform = |n: usize, u: &mut dyn FnMut() -> f64| -> Vec<Genes> {
            (0..n).map(|_| [u(), u(), u()]).collect()
        };
        let pop = run(&eval, &uniform, &config, 5);
        assert_eq!(pop.len(), 40);
        let worst = pop
            .iter()
            .map(|x| x[1] * x[1] + x[2] * x[2])
            .fold(0.0, f64::max);
        assert!(worst < 1e-2, "distance from the front {worst}");
        let spread = pop.iter().map(|x| x[0]).fold(0.0, f64::max)
            - pop.iter().map(|x| x[0]).fold(1.0, f64::min);
        assert!(spread > 0.8, "spread {spread}");
        assert_eq!(pop, run(&eval, &uniform, &config, 5), "seeded");
    }
}
