//! The counting behind every figure of the evaluation: a confusion matrix of
//! "occupied at p ≥ 0.5" against the truth, the summed cross-entropy of the
//! same cells, and the fully-hidden-object tally.
//!
//! Everything is an integer count or an `f64` sum, so the scores of many
//! sequences merge exactly by addition (in a fixed order, for the sums).
//!
//! **Zero-division convention** (scikit-learn's `zero_division=0`): a ratio
//! whose denominator is zero is 0. So precision is 0 when nothing was
//! predicted occupied, recall is 0 when nothing was truly occupied, and F1,
//! computed as `2·tp / (2·tp + fp + fn)` (the harmonic mean of precision and
//! recall wherever both are defined), is 0 when `tp + fp + fn = 0`. The raw
//! counts travel with every ratio, so a reader can tell "0 of 0" from "0 of many".

use crate::loss::bce_from_probability;

/// A cell is predicted occupied when its probability is at least this.
pub const THRESHOLD: f32 = 0.5;

/// `numerator / denominator`, 0 when the denominator is 0.
fn ratio(numerator: u64, denominator: u64) -> f64 {
    if denominator == 0 {
        0.0
    } else {
        numerator as f64 / denominator as f64
    }
}

/// Counts of the decision "occupied" (`p ≥` [`THRESHOLD`]) against the truth.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Confusion {
    /// Predicted occupied, truly occupied.
    pub tp: u64,
    /// Predicted occupied, truly free.
    pub fp: u64,
    /// Predicted free, truly occupied.
    pub fn_: u64,
    /// Predicted free, truly free.
    pub tn: u64,
}

impl Confusion {
    /// Counts one cell.
    #[inline]
    pub fn add(&mut self, predicted: bool, occupied: bool) {
        match (predicted, occupied) {
            (true, true) => self.tp += 1,
            (true, false) => self.fp += 1,
            (false, true) => self.fn_ += 1,
            (false, false) => self.tn += 1,
        }
    }

    pub fn merge(&mut self, other: &Confusion) {
        self.tp += other.tp;
        self.fp += other.fp;
        self.fn_ += other.fn_;
        self.tn += other.tn;
    }

    /// Cells counted.
    pub fn cells(&self) -> u64 {
        self.tp + self.fp + self.fn_ + self.tn
    }

    /// `tp / (tp + fp)`; 0 when nothing was predicted occupied.
    pub fn precision(&self) -> f64 {
        ratio(self.tp, self.tp + self.fp)
    }

    /// `tp / (tp + fn)`; 0 when nothing was truly occupied.
    pub fn recall(&self) -> f64 {
        ratio(self.tp, self.tp + self.fn_)
    }

    /// `2·tp / (2·tp + fp + fn)`; 0 when `tp + fp + fn = 0`.
    pub fn f1(&self) -> f64 {
        ratio(2 * self.tp, 2 * self.tp + self.fp + self.fn_)
    }
}

/// The score of one set of cells: the confusion at [`THRESHOLD`] and the
/// summed per-cell binary cross-entropy against the truth.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Split {
    pub confusion: Confusion,
    /// `Σ BCE(p, y)` over the counted cells, with `p` clamped as in
    /// [`bce_from_probability`] (so a wrong 0/1 baseline costs ≈ 16.1, not ∞).
    pub bce_sum: f64,
}

impl Split {
    /// Counts one cell with probability `p` whose truth is `occupied`.
    #[inline]
    pub fn add(&mut self, p: f32, occupied: bool) {
        self.confusion.add(p >= THRESHOLD, occupied);
        self.bce_sum += f64::from(bce_from_probability(p, f32::from(u8::from(occupied))));
    }

    /// Counts every cell of a frame: `probabilities[i]` against `truth[i] != 0`.
    pub fn add_frame(&mut self, probabilities: &[f32], truth: &[u8]) {
        debug_assert_eq!(probabilities.len(), truth.len());
        for (&p, &y) in probabilities.iter().zip(truth) {
            self.add(p, y != 0);
        }
    }

    pub fn merge(&mut self, other: &Split) {
        self.confusion.merge(&other.confusion);
        self.bce_sum += other.bce_sum;
    }

    pub fn cells(&self) -> u64 {
        self.confusion.cells()
    }

    /// Mean per-cell BCE; 0 when no cell was counted.
    pub fn bce(&self) -> f64 {
        let cells = self.cells();
        if cells == 0 {
            0.0
        } else {
            self.bce_sum / cells as f64
        }
    }

    pub fn precision(&self) -> f64 {
        self.confusion.precision()
    }

    pub fn recall(&self) -> f64 {
        self.confusion.recall()
    }

    pub fn f1(&self) -> f64 {
        self.confusion.f1()
    }
}

/// Objects that the scanner did not see at all at a step, and how many of
/// them the predictor still reported.
///
/// An object is **fully hidden** at a step when it has at least one truth
/// cell on the grid and none of its truth cells is visible; it is
/// **recalled** when at least half of its truth cells (`2·hits ≥ cells`)
/// are predicted occupied (`p ≥` [`THRESHOLD`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct HiddenObjects {
    /// Fully hidden object-steps counted.
    pub hidden: u64,
    /// Of those, the recalled ones.
    pub recalled: u64,
}

impl HiddenObjects {
    /// Counts one object at one step: `cells` are its truth cells (row-major
    /// indices), `visible` the scanner's visible channel, `probabilities`
    /// the prediction. Objects with no cell on the grid, or with a visible
    /// cell, are not counted.
    pub fn add_object(&mut self, cells: &[u32], visible: &[f32], probabilities: &[f32]) {
        if cells.is_empty() || cells.iter().any(|&c| visible[c as usize] >= 0.5) {
            return;
        }
        self.hidden += 1;
        let hits = cells
            .iter()
            .filter(|&&c| probabilities[c as usize] >= THRESHOLD)
            .count();
        if 2 * hits >= cells.len() {
            self.recalled += 1;
        }
    }

    pub fn merge(&mut self, other: &HiddenObjects) {
        self.hidden += other.hidden;
        self.recalled += other.recalled;
    }

    /// `recalled / hidden`; 0 when no object was fully hidden.
    pub fn recall(&self) -> f64 {
        ratio(self.recalled, self.hidden)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn confusion(tp: u64, fp: u64, fn_: u64, tn: u64) -> Confusion {
        Confusion { tp, fp, fn_, tn }
    }

    #[test]
    fn precision_recall_f1_of_known_counts() {
        let c = confusion(3, 1, 2, 10);
        assert_eq!(c.precision(), 0.75);
        assert_eq!(c.recall(), 0.6);
        // Harmonic mean: 2·0.75·0.6 / 1.35 = 2/3 = 2·3 / (6 + 1 + 2).
        assert!((c.f1() - 2.0 / 3.0).abs() < 1e-12);
        let (p, r) = (c.precision(), c.recall());
        assert!((c.f1() - 2.0 * p * r / (p + r)).abs() < 1e-12);
        assert_eq!(c.cells(), 16);
    }

    #[test]
    fn zero_denominators_give_zero() {
        // Nothing predicted, something occupied: precision 0 of 0.
        let c = confusion(0, 0, 4, 5);
        assert_eq!((c.precision(), c.recall(), c.f1()), (0.0, 0.0, 0.0));
        // Something predicted, nothing occupied: recall 0 of 0.
        let c = confusion(0, 3, 0, 5);
        assert_eq!((c.precision(), c.recall(), c.f1()), (0.0, 0.0, 0.0));
        // Nothing predicted, nothing occupied: every ratio is 0, not NaN.
        let c = confusion(0, 0, 0, 7);
        assert_eq!((c.precision(), c.recall(), c.f1()), (0.0, 0.0, 0.0));
        assert_eq!(Confusion::default().f1(), 0.0);
        // All right: 1.
        let c = confusion(2, 0, 0, 1);
        assert_eq!((c.precision(), c.recall(), c.f1()), (1.0, 1.0, 1.0));
    }

    #[test]
    fn threshold_is_inclusive_and_bce_is_the_mean() {
        let mut s = Split::default();
        s.add_frame(&[0.5, 0.49, 0.9], &[1, 1, 0]);
        assert_eq!(s.confusion, confusion(1, 1, 1, 0));
        let expected = -(0.5f64.ln() + 0.49f32.ln() as f64 + 0.1f32.ln() as f64) / 3.0;
        assert!((s.bce() - expected).abs() < 1e-6, "{} {expected}", s.bce());
        assert_eq!(Split::default().bce(), 0.0);
    }

    #[test]
    fn merging_adds_counts_and_sums() {
        let mut a = Split::default();
        a.add_frame(&[1.0, 0.0], &[1, 1]);
        let mut b = Split::default();
        b.add_frame(&[1.0], &[0]);
        let mut both = a;
        both.merge(&b);
        assert_eq!(both.confusion, confusion(1, 1, 1, 0));
        assert_eq!(both.bce_sum, a.bce_sum + b.bce_sum);
    }

    #[test]
    fn hidden_objects_need_no_visible_cell_and_half_their_cells() {
        let visible = [1.0, 0.0, 0.0, 0.0, 0.0];
        let p = [0.0, 0.9, 0.1, 0.6, 0.2];
        let mut h = HiddenObjects::default();
        // Partly visible (cell 0): not counted at all.
        h.add_object(&[0, 1], &visible, &p);
        // Off the grid: not counted.
        h.add_object(&[], &visible, &p);
        assert_eq!(h, HiddenObjects::default());
        // Hidden, 1 of 2 cells predicted: exactly half counts as recalled.
        h.add_object(&[1, 2], &visible, &p);
        // Hidden, 1 of 3 cells predicted: missed.
        h.add_object(&[2, 3, 4], &visible, &p);
        assert_eq!(
            h,
            HiddenObjects {
                hidden: 2,
                recalled: 1
            }
        );
        assert_eq!(h.recall(), 0.5);
        assert_eq!(HiddenObjects::default().recall(), 0.0);
    }
}
