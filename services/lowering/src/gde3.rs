//! Generalised differential evolution 3 (Kukkonen & Lampinen 2005) for
//! two objectives on the unit cube; moors has no GDE3. DE/rand/1/bin
//! trials; a trial replaces its parent when it weakly dominates it, is
//! dropped when the parent dominates it, and otherwise both survive; the
//! grown population is cut back by non-dominated rank, then crowding
//! distance.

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

/// moors' `fast_non_dominated_sorting` (Deb's algorithm) on two
/// objectives: the same fronts, each in the same order, stopping at the
/// front that reaches `min_survivors`. Its generic form (rows as ndarray
/// views, a vector of dominated members allocated per member per call)
/// took 34 % of a lowerable search and 60 % of a blocked one (perf on the
/// criterion bench, RESULTS.md); here the dominated sets are bit rows,
/// read in ascending order as moors' vectors are filled. A member with a
/// NaN objective compares as moors compares it.
fn fronts(f: &[Objectives], min_survivors: usize) -> Vec<Vec<usize>> {
    let n = f.len();
    let words = n.div_ceil(64);
    let mut dominated = vec![0u64; n * words];
    let mut count = vec![0u32; n];
    // moors' test: no objective worse and one better (a NaN is neither).
    let not_worse = |a: f64, b: f64| a.partial_cmp(&b) != Some(std::cmp::Ordering::Greater);
    let beats = |a: &Objectives, b: &Objectives| {
        not_worse(a[0], b[0]) && not_worse(a[1], b[1]) && (a[0] < b[0] || a[1] < b[1])
    };
    for p in 0..n {
        for q in p + 1..n {
            if beats(&f[p], &f[q]) {
                dominated[p * words + q / 64] |= 1 << (q % 64);
                count[q] += 1;
            } else if beats(&f[q], &f[p]) {
                dominated[q * words + p / 64] |= 1 << (p % 64);
                count[p] += 1;
            }
        }
    }
    let mut current: Vec<usize> = (0..n).filter(|&i| count[i] == 0).collect();
    let mut total = current.len();
    let mut out = Vec::new();
    loop {
        let mut next = Vec::new();
        if total < min_survivors {
            for &p in &current {
                for (w, &bits) in dominated[p * words..(p + 1) * words].iter().enumerate() {
                    let mut bits = bits;
                    while bits != 0 {
                        let q = w * 64 + bits.trailing_zeros() as usize;
                        bits &= bits - 1;
                        count[q] -= 1;
                        if count[q] == 0 {
                            next.push(q);
                        }
                    }
                }
            }
        }
        out.push(current);
        if next.is_empty() {
            return out;
        }
        total += next.len();
        current = next;
    }
}

/// Keeps `n` of (x, f) by rank, then by crowding distance.
fn truncate(x: Vec<Genes>, f: Vec<Objectives>, n: usize) -> (Vec<Genes>, Vec<Objectives>) {
    if x.len() <= n {
        return (x, f);
    }
    let mut keep = Vec::with_capacity(n);
    for front in fronts(&f, n) {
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
    fn sorts_fronts_as_moors_does() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        for case in 0..300 {
            let n = rng.random_range(0..130);
            // Few distinct values, so ties and duplicates are common; a
            // NaN now and then.
            let level = |rng: &mut ChaCha8Rng| match rng.random_range(0..40) {
                0 => f64::NAN,
                k => f64::from(k % 7),
            };
            let f: Vec<Objectives> = (0..n).map(|_| [level(&mut rng), level(&mut rng)]).collect();
            let min = rng.random_range(0..=n + 2);
            let fit = ndarray::Array2::from_shape_fn((n, 2), |(r, m)| f[r][m]);
            assert_eq!(
                fronts(&f, min),
                moors::non_dominated_sorting::fast_non_dominated_sorting(&fit, min),
                "case {case}: {n} members, {min} survivors"
            );
        }
    }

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
