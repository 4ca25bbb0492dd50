//! The training objective: per-cell weighted binary cross-entropy between the
//! decoder's output `p_t = σ(z_t)` and a target grid, shared by the trainer
//! (which needs its gradient) and the evaluation (which only needs its value).
//!
//! * **Unsupervised** (the paper's method): the target is the *un-dropped*
//!   occupied channel of the observation and the weight its *un-dropped*
//!   visible channel, so only cells the scanner actually observed count.
//!   Dropping a frame blanks the network's input, never its target.
//! * **Supervised**: the target is the ground-truth occupancy, every cell
//!   weighs 1.
//!
//! Normalisation: a sequence of `T` steps on an `H×W` grid has the loss
//!
//! ```text
//! L = Σ_t Σ_cells w · BCE(p, y) / (T · H · W)
//! ```
//!
//! i.e. the mean over steps of the per-step mean over *all* cells (weighted
//! cells contribute, unweighted ones count as zero), which is what Torch's
//! `BCECriterion` with per-element weights and `sizeAverage` computes. It keeps
//! the loss scale, and so the learning rate, independent of how much of the
//! grid happens to be visible. Its gradient with respect to the decoder's
//! pre-activation `z` is `w · (p − y) / (T · H · W)`.

use common::grid::{Observation, Occupancy};
use common::scan::{ScanDecoder, ScanError};

/// Probabilities are clamped to `[PROBABILITY_EPSILON, 1 − PROBABILITY_EPSILON]`
/// when the loss is computed from probabilities, so that a saturated output
/// costs a large finite amount rather than infinity.
pub const PROBABILITY_EPSILON: f32 = 1e-7;

/// Whether `weight` can weigh the loss (a positive or blind weight): positive
/// and finite. The trainer's flags, its library entry and weight files all
/// check this one rule.
pub fn is_loss_weight(weight: f32) -> bool {
    weight.is_finite() && weight > 0.0
}

common::named_values! {
    /// Which cells of a scan the unsupervised loss's target counts as
    /// occupied: the trainer's `--target-occupied`, a weight file's
    /// `loss.target_occupied` and the launcher's fine-tune all spell it by
    /// [`TargetOccupied::name`]. The input is always decoded by the official
    /// rule; like the positive weight, the rule sets what the output means,
    /// so a fine-tune should keep the one its weights were trained with.
    pub enum TargetOccupied {
        /// The input's own decoding (the paper: the target is the input),
        /// |R − r| < 0.7071 cells, which also marks cell centres just in front
        /// of the hit.
        Official => "official",
        /// Only the cells whose centre lies at or beyond the beam's end,
        /// R ≤ r < R + 0.7071 cells (the beam showed the ones before it free).
        Behind => "behind",
    }
}

impl TargetOccupied {
    /// Whether the targets are decoded from the scans apart from the input
    /// ([`TargetOccupied::decode`]); under the official rule they are the
    /// input's own observations.
    pub fn separate_targets(self) -> bool {
        self == TargetOccupied::Behind
    }

    /// Decodes one scan's `ranges` into a target by this rule: the
    /// official one is the input's decoding ([`ScanDecoder::decode`]), the
    /// behind one [`ScanDecoder::decode_behind`] (its visible channel is the
    /// official one).
    pub fn decode(
        self,
        decoder: &ScanDecoder,
        ranges: &[f32],
        out: &mut Observation,
    ) -> Result<(), ScanError> {
        match self {
            TargetOccupied::Official => decoder.decode(ranges, out),
            TargetOccupied::Behind => decoder.decode_behind(ranges, out),
        }
    }
}

/// What one step's output is compared with: two `H·W` row-major slices.
#[derive(Debug, Clone, Copy)]
pub struct StepTarget<'a> {
    /// `y` per cell, 0 or 1 (any value in 0..1 is accepted).
    pub target: &'a [f32],
    /// `w` per cell; `None` weighs every cell 1 (supervised training).
    pub weight: Option<&'a [f32]>,
    /// Extra factor on the weight of occupied targets: a cell weighs
    /// `w · (1 + (positive_weight − 1) · y)`. 1 is the plain objective; above
    /// 1 it moves the loss's optimum from `p` to the odds `positive_weight ·
    /// p / (1 − p)`, i.e. it makes the network's output at 0.5 mean a lower
    /// probability of occupancy (see [`StepTarget::with_positive_weight`]).
    pub positive_weight: f32,
    /// Factor on the weight of every cell of this step (1 = the plain
    /// objective); see [`StepTarget::with_gain`].
    pub gain: f32,
}

impl<'a> StepTarget<'a> {
    /// The paper's unsupervised target: the occupied channel of the
    /// *un-dropped* observation, weighted by its visible channel.
    pub fn unsupervised(observation: &'a Observation) -> Self {
        let cells = observation.height() * observation.width();
        let (visible, occupied) = observation.as_slice().split_at(cells);
        Self {
            target: occupied,
            weight: Some(visible),
            positive_weight: 1.0,
            gain: 1.0,
        }
    }

    /// Supervised training: the ground-truth occupancy, every cell weighs 1.
    pub fn supervised(truth: &'a Occupancy) -> Self {
        Self {
            target: truth.as_slice(),
            weight: None,
            positive_weight: 1.0,
            gain: 1.0,
        }
    }

    /// The same target with occupied cells weighted `positive_weight` times
    /// more. Why the trainer offers it: the unsupervised loss sees only the
    /// cells the scanner observes, mostly free space, so the network is
    /// calibrated to their statistics and under-confident in the cells it
    /// never sees, where occupancy is denser (the far sides of objects,
    /// objects carried through a dropout); weighting occupied targets moves
    /// its operating point towards reporting them.
    pub fn with_positive_weight(self, positive_weight: f32) -> Self {
        Self {
            positive_weight,
            ..self
        }
    }

    /// The same target with every cell weighted `gain` times more. Why the
    /// trainer offers it: on a step whose input was blanked the network can
    /// only be right by carrying what it saw, so raising those steps' share
    /// of the loss (`--blind-weight`) leans training towards tracking
    /// through dropouts rather than echoing the latest scan.
    pub fn with_gain(self, gain: f32) -> Self {
        Self { gain, ..self }
    }

    /// Number of cells the target covers.
    pub fn cells(&self) -> usize {
        self.target.len()
    }

    #[inline]
    fn weight_at(&self, cell: usize) -> f32 {
        let w = self.weight.map_or(1.0, |w| w[cell]);
        self.gain * w * (1.0 + (self.positive_weight - 1.0) * self.target[cell])
    }

    fn assert_cells(&self, cells: usize) {
        assert_eq!(
            self.target.len(),
            cells,
            "target has the wrong number of cells"
        );
        if let Some(w) = self.weight {
            assert_eq!(w.len(), cells, "weight has the wrong number of cells");
        }
    }
}

/// `BCE(σ(z), y) = −y·ln σ(z) − (1−y)·ln(1−σ(z))`, computed from the logit
/// as `max(z, 0) − z·y + ln(1 + e^{−|z|})`, exact for any finite `z` (no
/// clamping needed, no overflow).
#[inline]
pub fn bce_from_logit(logit: f32, target: f32) -> f32 {
    logit.max(0.0) - logit * target + (-logit.abs()).exp().ln_1p()
}

/// `BCE(p, y)` from a probability, clamped by [`PROBABILITY_EPSILON`]; for
/// consumers that only have `p_t` (the evaluation, the published occupancy).
#[inline]
pub fn bce_from_probability(probability: f32, target: f32) -> f32 {
    let p = probability.clamp(PROBABILITY_EPSILON, 1.0 - PROBABILITY_EPSILON);
    -(target * p.ln() + (1.0 - target) * (1.0 - p).ln())
}

/// One step of the objective, from the decoder's logits: returns
/// `scale · Σ_cells w·BCE(σ(z), y)` and writes `dlogits = scale · w · (σ(z) − y)`,
/// the gradient of that value with respect to each logit. With
/// `scale = 1 / (T·H·W)` ([`sequence_scale`]) the step values add up to the
/// sequence loss. Allocation-free; the sum is accumulated in `f64`.
pub fn step_loss_from_logits(
    logits: &[f32],
    target: &StepTarget,
    scale: f32,
    dlogits: &mut [f32],
) -> f32 {
    target.assert_cells(logits.len());
    assert_eq!(dlogits.len(), logits.len(), "dlogits has the wrong length");
    let mut sum = 0.0f64;
    for (cell, (&z, dz)) in logits.iter().zip(dlogits.iter_mut()).enumerate() {
        let y = target.target[cell];
        let w = target.weight_at(cell);
        sum += f64::from(w * bce_from_logit(z, y));
        let p = 1.0 / (1.0 + (-z).exp());
        *dz = scale * w * (p - y);
    }
    (sum * f64::from(scale)) as f32
}

/// `Σ_cells w·BCE(p, y)` of one step from probabilities (unnormalised, in
/// `f64`), for the evaluation; divide by `T·H·W` for the training loss.
pub fn step_loss_from_probabilities(probabilities: &[f32], target: &StepTarget) -> f64 {
    target.assert_cells(probabilities.len());
    probabilities
        .iter()
        .enumerate()
        .map(|(cell, &p)| {
            f64::from(target.weight_at(cell) * bce_from_probability(p, target.target[cell]))
        })
        .sum()
}

/// The per-cell scale `1 / (T·H·W)` of a `steps`-long sequence on a grid of
/// `cells` cells (see the module docs).
pub fn sequence_scale(steps: usize, cells: usize) -> f32 {
    1.0 / (steps * cells) as f32
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::geometry::GridSpec;
    use common::grid::{OCCUPIED, VISIBLE};

    fn sigmoid(z: f32) -> f32 {
        1.0 / (1.0 + (-z).exp())
    }

    #[test]
    fn logit_and_probability_forms_agree() {
        for &z in &[-12.0f32, -3.0, -0.5, 0.0, 0.7, 4.0, 11.0] {
            for &y in &[0.0f32, 1.0, 0.3] {
                let a = bce_from_logit(z, y);
                let b = bce_from_probability(sigmoid(z), y);
                assert!(
                    (a - b).abs() < 1e-4 * (1.0 + a.abs()),
                    "z {z} y {y}: {a} vs {b}"
                );
            }
        }
    }

    #[test]
    fn logit_form_is_finite_where_probabilities_saturate() {
        // σ(40) rounds to 1 in f32; the logit form still gives the exact 40.
        assert!((bce_from_logit(40.0, 0.0) - 40.0).abs() < 1e-5);
        assert!((bce_from_logit(-40.0, 1.0) - 40.0).abs() < 1e-5);
        assert!(bce_from_probability(1.0, 0.0).is_finite());
    }

    #[test]
    fn gradient_is_weighted_residual() {
        let logits = [0.3f32, -1.2, 2.0];
        let target = [1.0f32, 0.0, 1.0];
        let weight = [1.0f32, 0.5, 0.0];
        let t = StepTarget {
            target: &target,
            weight: Some(&weight),
            positive_weight: 1.0,
            gain: 1.0,
        };
        let mut d = [0.0f32; 3];
        let scale = 0.25;
        let loss = step_loss_from_logits(&logits, &t, scale, &mut d);
        let expected: f32 = (0..3)
            .map(|i| weight[i] * bce_from_logit(logits[i], target[i]))
            .sum::<f32>()
            * scale;
        assert!((loss - expected).abs() < 1e-6);
        for i in 0..3 {
            let g = scale * weight[i] * (sigmoid(logits[i]) - target[i]);
            assert!((d[i] - g).abs() < 1e-7);
        }
        assert_eq!(d[2], 0.0, "a zero-weight cell has no gradient");
    }

    /// Four cells: seen occupied, half-weighted free, unobserved occupied,
    /// seen free; and a logit for each.
    const LOGITS: [f32; 4] = [0.3, -1.2, 2.0, 0.5];
    const TARGET: [f32; 4] = [1.0, 0.0, 1.0, 0.0];
    const WEIGHT: [f32; 4] = [1.0, 0.5, 0.0, 1.0];

    fn four_cells(positive_weight: f32) -> StepTarget<'static> {
        StepTarget {
            target: &TARGET,
            weight: Some(&WEIGHT),
            positive_weight,
            gain: 1.0,
        }
    }

    #[test]
    fn a_positive_weight_scales_only_occupied_cells_and_moves_the_optimum() {
        let logits = LOGITS;
        let plain = four_cells(1.0);
        let weighted = plain.with_positive_weight(3.0);
        let (mut d1, mut d3) = ([0.0f32; 4], [0.0f32; 4]);
        step_loss_from_logits(&logits, &plain, 1.0, &mut d1);
        step_loss_from_logits(&logits, &weighted, 1.0, &mut d3);
        assert!((d3[0] - 3.0 * d1[0]).abs() < 1e-7, "occupied: 3x");
        assert_eq!((d3[1], d3[3]), (d1[1], d1[3]), "free: unchanged");
        assert_eq!(d3[2], 0.0, "unobserved stays unweighted");
        // One cell seen occupied a fraction q of the time: the weighted
        // loss's minimum is at odds 3q/(1−q), here q = 0.25 → p = 0.5.
        let q = 0.25f32;
        let loss = |z: f32| {
            let mut d = [0.0f32];
            let one = StepTarget {
                target: &[1.0],
                weight: None,
                positive_weight: 3.0,
                gain: 1.0,
            };
            let zero = StepTarget {
                target: &[0.0],
                ..one
            };
            q * step_loss_from_logits(&[z], &one, 1.0, &mut d)
                + (1.0 - q) * step_loss_from_logits(&[z], &zero, 1.0, &mut d)
        };
        let best = (-300..=300)
            .map(|i| i as f32 * 0.01)
            .min_by(|&a, &b| loss(a).total_cmp(&loss(b)))
            .unwrap();
        assert!(best.abs() < 0.015, "optimum at logit {best}, expected 0");
    }

    #[test]
    fn a_gain_scales_every_cell_of_the_step_on_top_of_the_positive_weight() {
        let logits = LOGITS;
        let plain = four_cells(3.0);
        let gained = plain.with_gain(2.5);
        let (mut d1, mut d2) = ([0.0f32; 4], [0.0f32; 4]);
        let l1 = step_loss_from_logits(&logits, &plain, 0.5, &mut d1);
        let l2 = step_loss_from_logits(&logits, &gained, 0.5, &mut d2);
        assert!((l2 - 2.5 * l1).abs() < 1e-6, "loss {l2} vs 2.5 × {l1}");
        for i in 0..4 {
            assert!((d2[i] - 2.5 * d1[i]).abs() < 1e-7, "cell {i}");
        }
        assert_eq!(d2[2], 0.0, "unobserved stays unweighted");
        let p = [0.7f32, 0.2, 0.9, 0.4];
        let (v1, v2) = (
            step_loss_from_probabilities(&p, &plain),
            step_loss_from_probabilities(&p, &gained),
        );
        assert!(
            (v2 - 2.5 * v1).abs() < 1e-6 * v1.abs(),
            "{v2} vs 2.5 × {v1}"
        );
    }

    #[test]
    fn unobserved_cells_change_neither_loss_nor_gradient() {
        let grid = GridSpec {
            width: 4,
            height: 3,
            ..GridSpec::default()
        };
        let mut obs = Observation::empty(&grid);
        // Cells 0..6 visible, cell 2 occupied; the rest unobserved.
        for c in 0..6 {
            obs.as_slice_mut()[VISIBLE * 12 + c] = 1.0;
        }
        obs.as_slice_mut()[OCCUPIED * 12 + 2] = 1.0;
        let logits: Vec<f32> = (0..12).map(|i| i as f32 * 0.37 - 2.0).collect();
        let mut d1 = vec![0.0; 12];
        let l1 = step_loss_from_logits(&logits, &StepTarget::unsupervised(&obs), 0.1, &mut d1);
        // Changing the target of an unobserved cell changes nothing.
        let mut changed = obs.clone();
        changed.as_slice_mut()[OCCUPIED * 12 + 9] = 1.0;
        let mut d2 = vec![0.0; 12];
        let l2 = step_loss_from_logits(&logits, &StepTarget::unsupervised(&changed), 0.1, &mut d2);
        assert_eq!(l1, l2);
        assert_eq!(d1, d2);
        assert!(d1[6..].iter().all(|&g| g == 0.0));
        // ... while changing an observed one does.
        changed.as_slice_mut()[OCCUPIED * 12 + 3] = 1.0;
        let l3 = step_loss_from_logits(&logits, &StepTarget::unsupervised(&changed), 0.1, &mut d2);
        assert_ne!(l1, l3);
    }

    #[test]
    fn supervised_weighs_every_cell() {
        let grid = GridSpec {
            width: 2,
            height: 2,
            ..GridSpec::default()
        };
        let mut truth = Occupancy::zeros(&grid);
        truth.as_slice_mut()[1] = 1.0;
        let p = [0.2f32, 0.6, 0.1, 0.9];
        let sum = step_loss_from_probabilities(&p, &StepTarget::supervised(&truth));
        let expected = -(0.8f64.ln() + 0.6f64.ln() + 0.9f64.ln() + 0.1f64.ln());
        assert!((sum - expected).abs() < 1e-5, "{sum} vs {expected}");
        assert_eq!(sequence_scale(4, 2500), 1.0 / 10_000.0);
    }
}
