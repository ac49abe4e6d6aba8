//! How much a test score owes to which parts the test set drew: a test
//! split has dozens of grasps of each of its 44 parts, and grasps of one
//! part succeed or fail together, so the spread that matters is over the
//! parts. The Lifting MCC of the session-26 network ranged 0.887-0.914
//! over four test sets of other parts (RESULTS.md, "Session 27").

use std::collections::BTreeMap;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Redraws of the parts behind an interval.
pub const RESAMPLES: usize = 2000;

/// The central 95 % of `score` over [`RESAMPLES`] sets of as many parts
/// as `by_part` holds, drawn from it with replacement (a part bootstrap),
/// each set's tallies summed with `add`; seeded, so a rerun says the same.
/// Both ends are the score itself when there is one part or none.
pub fn over_parts<T: Default>(
    by_part: &BTreeMap<u64, T>,
    add: impl Fn(&mut T, &T),
    score: impl Fn(&T) -> f64,
) -> [f64; 2] {
    let parts: Vec<&T> = by_part.values().collect();
    if parts.len() < 2 {
        let mut all = T::default();
        parts.iter().for_each(|p| add(&mut all, p));
        let s = score(&all);
        return [s, s];
    }
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut scores: Vec<f64> = (0..RESAMPLES)
        .map(|_| {
            let mut drawn = T::default();
            for _ in 0..parts.len() {
                add(&mut drawn, parts[rng.random_range(0..parts.len())]);
            }
            score(&drawn)
        })
        .collect();
    scores.sort_by(f64::total_cmp);
    let at = |q: f64| scores[((scores.len() - 1) as f64 * q).round() as usize];
    [at(0.025), at(0.975)]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::confusion::Confusion;

    fn add(a: &mut Confusion, b: &Confusion) {
        *a += *b;
    }

    #[test]
    fn parts_that_score_alike_give_a_narrow_interval_and_unlike_ones_a_wide_one() {
        let part = |tp, fp, fn_, tn| Confusion { tp, fp, fn_, tn };
        let alike: BTreeMap<u64, Confusion> = (0..40).map(|k| (k, part(20, 1, 1, 20))).collect();
        let [lo, hi] = over_parts(&alike, add, Confusion::mcc);
        let mcc = part(20, 1, 1, 20).mcc();
        assert!(
            (lo - mcc).abs() < 1e-9 && (hi - mcc).abs() < 1e-9,
            "{lo} {hi}"
        );
        // Half the parts decided perfectly, half at chance: the same
        // decisions pooled, but the parts drawn decide the score.
        let unlike: BTreeMap<u64, Confusion> = (0..40)
            .map(|k| {
                (
                    k,
                    if k % 2 == 0 {
                        part(20, 0, 0, 20)
                    } else {
                        part(10, 10, 10, 10)
                    },
                )
            })
            .collect();
        let [lo, hi] = over_parts(&unlike, add, Confusion::mcc);
        let mut pooled = Confusion::default();
        unlike.values().for_each(|c| add(&mut pooled, c));
        assert!(
            lo < pooled.mcc() && pooled.mcc() < hi,
            "{lo} {} {hi}",
            pooled.mcc()
        );
        assert!(hi - lo > 0.2, "{lo} {hi}");
        assert_eq!(over_parts(&unlike, add, Confusion::mcc), [lo, hi], "seeded");
        let one: BTreeMap<u64, Confusion> = [(7, part(3, 1, 0, 4))].into();
        let s = part(3, 1, 0, 4).mcc();
        assert_eq!(over_parts(&one, add, Confusion::mcc), [s, s]);
    }
}
