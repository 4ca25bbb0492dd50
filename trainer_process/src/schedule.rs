//! Learning-rate schedules: the rate as a function of the iteration alone,
//! so that a resumed run continues on exactly the rates an uninterrupted
//! one would have used.
//!
//! A constant rate is the paper's and the official code's. A decay was
//! added because lowering Adam's rate late in a run held the tracking
//! metrics steadier from checkpoint to checkpoint than the constant rate
//! (docs/TRAINING-LOG.md#what-was-tried-in-short).

use std::f64::consts::PI;

use thiserror::Error;

/// The shape of the decay from the base rate to the final one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Decay {
    /// A straight line.
    Linear,
    /// Half a cosine: slow at both ends (Loshchilov & Hutter's SGDR without
    /// restarts).
    Cosine,
}

/// `base` up to iteration `from`, then decaying in the shape of `decay` to
/// `last` at iteration `to`, and `last` after it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LrSchedule {
    base: f32,
    last: f32,
    from: u64,
    to: u64,
    decay: Decay,
}

/// Why a schedule cannot be built.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ScheduleError {
    /// A rate is not positive and finite.
    #[error("Unable to schedule the learning rate {0} since a rate must be positive and finite")]
    Rate(f32),
    /// The decay would end before it starts.
    #[error(
        "Unable to decay the learning rate from iteration {from} to {to} since the decay must end after it starts"
    )]
    Span { from: u64, to: u64 },
}

impl LrSchedule {
    pub fn new(
        decay: Decay,
        base: f32,
        last: f32,
        from: u64,
        to: u64,
    ) -> Result<Self, ScheduleError> {
        for rate in [base, last] {
            if !(rate.is_finite() && rate > 0.0) {
                return Err(ScheduleError::Rate(rate));
            }
        }
        if to <= from {
            return Err(ScheduleError::Span { from, to });
        }
        Ok(Self {
            base,
            last,
            from,
            to,
            decay,
        })
    }

    /// The rate the decay ends at.
    pub fn last(&self) -> f32 {
        self.last
    }

    /// The iteration the decay starts at.
    pub fn from(&self) -> u64 {
        self.from
    }

    /// The rate of the update made after `iteration` updates.
    pub fn at(&self, iteration: u64) -> f32 {
        if iteration <= self.from {
            return self.base;
        }
        let progress = ((iteration - self.from) as f64 / (self.to - self.from) as f64).min(1.0);
        let weight_of_base = match self.decay {
            Decay::Linear => 1.0 - progress,
            Decay::Cosine => 0.5 * (1.0 + (PI * progress).cos()),
        };
        let (base, last) = (f64::from(self.base), f64::from(self.last));
        (last + (base - last) * weight_of_base) as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_rate_holds_then_decays_then_stays_at_the_end() {
        for decay in [Decay::Linear, Decay::Cosine] {
            let s = LrSchedule::new(decay, 1e-3, 1e-5, 100, 300).unwrap();
            assert_eq!(s.at(0), 1e-3);
            assert_eq!(s.at(100), 1e-3);
            assert!(s.at(101) < 1e-3);
            // Halfway, both shapes are at the midpoint.
            assert!(
                (s.at(200) - 0.000505).abs() < 1e-9,
                "{decay:?}: {}",
                s.at(200)
            );
            assert!((s.at(300) - 1e-5).abs() < 1e-10);
            assert_eq!(s.at(10_000), s.at(300));
            let rates: Vec<f32> = (100..=300).map(|i| s.at(i)).collect();
            assert!(
                rates.windows(2).all(|w| w[1] <= w[0]),
                "{decay:?} never rises"
            );
        }
    }

    #[test]
    fn linear_and_cosine_differ_in_shape() {
        let linear = LrSchedule::new(Decay::Linear, 1.0, 0.5, 0, 100).unwrap();
        let cosine = LrSchedule::new(Decay::Cosine, 1.0, 0.5, 0, 100).unwrap();
        assert!((linear.at(25) - 0.875).abs() < 1e-6);
        // 0.5 + 0.5·(1 + cos(π/4))/2
        assert!(
            (cosine.at(25) - 0.926_777).abs() < 1e-5,
            "{}",
            cosine.at(25)
        );
    }

    #[test]
    fn bad_schedules_are_refused() {
        let new = |base, last, from, to| LrSchedule::new(Decay::Cosine, base, last, from, to);
        assert_eq!(new(0.0, 1e-5, 0, 10), Err(ScheduleError::Rate(0.0)));
        assert_eq!(new(1e-3, -1.0, 0, 10), Err(ScheduleError::Rate(-1.0)));
        assert!(matches!(
            new(1e-3, f32::NAN, 0, 10),
            Err(ScheduleError::Rate(_))
        ));
        assert_eq!(
            new(1e-3, 1e-5, 10, 10),
            Err(ScheduleError::Span { from: 10, to: 10 })
        );
    }
}
