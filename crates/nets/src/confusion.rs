//! Yes / no decisions against the truth: the confusion matrix both
//! networks report (closed / pushed out, held / slipped) and its
//! Matthews correlation.

use serde::Serialize;

/// Counts of a yes / no decision against the truth.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Confusion {
    /// Yes, said yes.
    pub tp: u32,
    /// No, said yes.
    pub fp: u32,
    /// Yes, said no.
    #[serde(rename = "fn")]
    pub fn_: u32,
    /// No, said no.
    pub tn: u32,
}

impl Confusion {
    /// Counts one decision.
    pub fn add(&mut self, truth: bool, said: bool) {
        match (truth, said) {
            (true, true) => self.tp += 1,
            (false, true) => self.fp += 1,
            (true, false) => self.fn_ += 1,
            (false, false) => self.tn += 1,
        }
    }

    /// Matthews correlation coefficient (0 when a margin is empty).
    pub fn mcc(&self) -> f64 {
        let [tp, fp, fn_, tn] = [self.tp, self.fp, self.fn_, self.tn].map(f64::from);
        let d = ((tp + fp) * (tp + fn_) * (tn + fp) * (tn + fn_)).sqrt();
        if d == 0.0 {
            0.0
        } else {
            (tp * tn - fp * fn_) / d
        }
    }

    /// Decisions counted.
    pub fn total(&self) -> u32 {
        self.tp + self.fp + self.fn_ + self.tn
    }
}

impl std::ops::AddAssign for Confusion {
    fn add_assign(&mut self, other: Self) {
        self.tp += other.tp;
        self.fp += other.fp;
        self.fn_ += other.fn_;
        self.tn += other.tn;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mcc_is_one_for_every_decision_right_minus_one_for_every_one_wrong_and_zero_without_a_margin()
    {
        let mut c = Confusion::default();
        for (truth, said) in [(true, true), (false, false), (true, true)] {
            c.add(truth, said);
        }
        assert_eq!((c.mcc(), c.total()), (1.0, 3));
        let flipped = Confusion {
            tp: 0,
            fp: c.tn,
            fn_: c.tp,
            tn: 0,
        };
        assert_eq!(flipped.mcc(), -1.0);
        let all_yes = Confusion {
            tp: 5,
            fp: 5,
            ..Confusion::default()
        };
        assert_eq!(all_yes.mcc(), 0.0);
        // 2354 99 146 2401: the committed network's of session 16.
        let c = Confusion {
            tp: 2354,
            fp: 99,
            fn_: 146,
            tn: 2401,
        };
        assert!((c.mcc() - 0.90216).abs() < 1e-4, "{}", c.mcc());
    }
}
