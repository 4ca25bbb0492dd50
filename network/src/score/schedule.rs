//! Which input frames the evaluated filter is shown: the official training
//! schedule (docs/ARCHITECTURE.md#input-dropout), `shown` frames shown then `blanked`
//! frames blanked, repeating from step 0 — the trainer's
//! `DropoutSchedule::Periodic` with phase 0.

use thiserror::Error;

/// A periodic dropout schedule.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameSchedule {
    shown: usize,
    blanked: usize,
}

/// A schedule that shows nothing cannot be evaluated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
#[error(
    "Unable to use a dropout schedule that shows 0 frames per cycle since the filter would never see a scan"
)]
pub struct NothingShown;

impl FrameSchedule {
    /// The official code's schedule: 10 frames shown, 10 blanked.
    pub const OFFICIAL: Self = Self {
        shown: 10,
        blanked: 10,
    };

    /// `shown` frames shown (≥ 1), then `blanked` blanked (0 = no dropout).
    pub fn new(shown: usize, blanked: usize) -> Result<Self, NothingShown> {
        if shown == 0 {
            return Err(NothingShown);
        }
        Ok(Self { shown, blanked })
    }

    pub fn shown(&self) -> usize {
        self.shown
    }

    pub fn blanked(&self) -> usize {
        self.blanked
    }

    /// `None` if frame `t` is shown, else `Some(k)`: the frame is the k-th
    /// (1-based) blanked frame in a row, i.e. `k` steps since the filter last
    /// saw a scan.
    pub fn blind_step(&self, t: usize) -> Option<usize> {
        let position = t % (self.shown + self.blanked);
        (position >= self.shown).then(|| position - self.shown + 1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn official_schedule_shows_ten_then_blanks_ten() {
        let s = FrameSchedule::OFFICIAL;
        let ks: Vec<Option<usize>> = (0..42).map(|t| s.blind_step(t)).collect();
        assert!(ks[..10].iter().all(Option::is_none));
        assert_eq!(ks[10..20], (1..=10).map(Some).collect::<Vec<_>>()[..]);
        assert!(ks[20..30].iter().all(Option::is_none));
        assert_eq!(ks[30], Some(1));
        assert_eq!(ks[39], Some(10));
        assert_eq!(ks[40], None);
    }

    #[test]
    fn no_blanks_shows_everything() {
        let s = FrameSchedule::new(3, 0).unwrap();
        assert!((0..20).all(|t| s.blind_step(t).is_none()));
        assert_eq!(FrameSchedule::new(0, 5), Err(NothingShown));
    }
}
