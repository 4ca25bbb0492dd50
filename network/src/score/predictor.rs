//! What the evaluation scores: anything that turns a stream of (possibly
//! dropped) observations into occupancy probabilities, and can say what it
//! would output after further empty frames.
//!
//! [`ModelPredictor`] runs the network; the baselines are in
//! [`super::baselines`].

use crate::forward::{Belief, Network, NetworkError, ShapeError, Workspace};
use crate::kernels::KernelPath;
use crate::model::Params;
use crate::warp::{SensorMotion, WarpPlan};
use common::grid::{Observation, Occupancy};

/// A filter under evaluation.
pub trait Predictor {
    /// Forgets everything: the start of a new sequence.
    fn reset(&mut self);

    /// Consumes the input of one step (an all-unobserved grid for a dropped
    /// frame) and writes its output `p_t`.
    fn step(&mut self, input: &Observation, out: &mut Occupancy) -> Result<(), ShapeError>;

    /// Writes into `out[n − 1]` the output after `n` further all-unobserved
    /// frames, `n = 1..=out.len()`, without changing the state: what
    /// [`Predictor::step`] with empty inputs would give, for every horizon at
    /// once.
    fn forecast(&mut self, out: &mut [Occupancy]) -> Result<(), ShapeError>;

    /// The scanner moved before the next step: `motion` maps the next
    /// frame's cells into the previous frame's. A predictor whose state is
    /// a picture of the surroundings moves it along (the filter's ego-motion
    /// compensation); the default keeps it where it is, which is what a
    /// predictor that ignores odometry does.
    fn moved(&mut self, motion: &SensorMotion) {
        let _ = motion;
    }
}

/// A predictor with its ego-motion compensation off: every call but
/// [`Predictor::moved`] goes to the inner one — the same weights run as if
/// the scanner stood still, beside the compensated run.
pub struct Uncompensated<'a>(pub &'a mut dyn Predictor);

impl Predictor for Uncompensated<'_> {
    fn reset(&mut self) {
        self.0.reset();
    }

    fn step(&mut self, input: &Observation, out: &mut Occupancy) -> Result<(), ShapeError> {
        self.0.step(input, out)
    }

    fn forecast(&mut self, out: &mut [Occupancy]) -> Result<(), ShapeError> {
        self.0.forecast(out)
    }
}

/// The network as a [`Predictor`]. Forecasts advance a copy of the belief
/// by empty frames ([`Network::advance_empty`]: the belief channels
/// convolved, the empty frame's constant share added) and decode every
/// intermediate belief, so horizons `1..=H` cost `H` belief-only tracker and
/// decoder passes in total (not `H·(H+1)/2`), and each is bit-identical to
/// [`Network::predict`] with that many steps.
#[derive(Debug, Clone)]
pub struct ModelPredictor {
    network: Network,
    workspace: Workspace,
    belief: Belief,
    /// The running belief of a forecast, and the spare of the warp.
    ahead: Belief,
    /// The ego-motion warp of the belief, as the filter's.
    plan: WarpPlan,
}

impl ModelPredictor {
    /// The network of `params` on the fastest kernels this CPU runs.
    pub fn new(params: &Params) -> Result<Self, NetworkError> {
        let network = Network::new(params, KernelPath::detect())?;
        let (height, width) = params.grid_size();
        Ok(Self {
            workspace: Workspace::new(&network),
            belief: Belief::new(&network),
            ahead: Belief::new(&network),
            plan: WarpPlan::new(height, width),
            network,
        })
    }

    pub fn network(&self) -> &Network {
        &self.network
    }
}

impl Predictor for ModelPredictor {
    fn reset(&mut self) {
        self.belief
            .reset_to_initial(&self.network)
            .expect("the belief was made for this network");
    }

    fn step(&mut self, input: &Observation, out: &mut Occupancy) -> Result<(), ShapeError> {
        self.network
            .step(&mut self.workspace, &mut self.belief, input, out)
    }

    fn forecast(&mut self, out: &mut [Occupancy]) -> Result<(), ShapeError> {
        self.ahead.copy_from(&self.belief)?;
        for occupancy in out {
            self.network
                .advance_empty(&mut self.workspace, &mut self.ahead, 1)?;
            self.network.decode(&self.ahead, occupancy)?;
        }
        Ok(())
    }

    /// Resamples the belief into the new frame (filter_process's
    /// `EgoMotion`: the same plan and kernels).
    fn moved(&mut self, motion: &SensorMotion) {
        self.plan.set(motion);
        if self.plan.is_identity() {
            return;
        }
        let spare = &mut self.ahead;
        self.plan.warp(
            self.network.kernels(),
            self.belief.hwc(),
            self.network.initial_belief(),
            spare.hwc_mut(),
        );
        std::mem::swap(&mut self.belief, spare);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::geometry::GridSpec;

    #[test]
    fn forecasts_equal_network_predictions_and_leave_the_state_alone() {
        let grid = GridSpec {
            width: 12,
            height: 9,
            robot_row: 7,
            robot_col: 6,
            ..GridSpec::default()
        };
        let params = Params::init(&grid, 3);
        let mut model = ModelPredictor::new(&params).unwrap();
        model.reset();
        let mut obs = Observation::empty(&grid);
        obs.visible_mut().fill(1.0);
        obs.occupied_mut()[[2, 3]] = 1.0;
        let mut out = Occupancy::zeros(&grid);
        model.step(&obs, &mut out).unwrap();

        let mut forecasts = vec![Occupancy::zeros(&grid); 5];
        model.forecast(&mut forecasts).unwrap();
        let network = Network::new(&params, KernelPath::detect()).unwrap();
        let mut ws = Workspace::new(&network);
        let mut belief = Belief::new(&network);
        let mut reference = Occupancy::zeros(&grid);
        network
            .step(&mut ws, &mut belief, &obs, &mut reference)
            .unwrap();
        assert_eq!(reference, out);
        for (n, f) in forecasts.iter().enumerate() {
            network
                .predict(&mut ws, &belief, n + 1, &mut reference)
                .unwrap();
            assert_eq!(&reference, f, "horizon {}", n + 1);
        }
        // The forecast did not advance the filter: its next step equals the
        // reference's (and the first forecast, to the prediction's rounding:
        // `network::forward`'s "Prediction ahead").
        let empty = Observation::empty(&grid);
        model.step(&empty, &mut out).unwrap();
        network
            .step(&mut ws, &mut belief, &empty, &mut reference)
            .unwrap();
        assert_eq!(reference, out);
        let diff = (&forecasts[0].data - &out.data)
            .iter()
            .fold(0.0f32, |m, d| m.max(d.abs()));
        assert!(diff <= 1e-5, "first forecast vs an empty step: {diff}");
    }

    #[test]
    fn a_move_resamples_the_belief_and_none_leaves_it() {
        let grid = GridSpec {
            width: 24,
            height: 24,
            robot_row: 12,
            robot_col: 12,
            ..GridSpec::default()
        };
        let params = Params::init(&grid, 5);
        let mut obs = Observation::empty(&grid);
        obs.visible_mut().fill(1.0);
        obs.occupied_mut()[[12, 11]] = 1.0;
        let run = |motion: Option<SensorMotion>| {
            let mut model = ModelPredictor::new(&params).unwrap();
            model.reset();
            let mut out = Occupancy::zeros(&grid);
            model.step(&obs, &mut out).unwrap();
            if let Some(m) = motion {
                model.moved(&m);
            }
            model.step(&Observation::empty(&grid), &mut out).unwrap();
            out
        };
        let shift = |rows: f64| {
            SensorMotion::from_cell_transform(glam::DAffine2::from_translation(glam::DVec2::new(
                rows, 0.0,
            )))
            .unwrap()
        };
        assert_eq!(run(None), run(Some(SensorMotion::IDENTITY)));
        let (still, moved) = (run(None), run(Some(shift(2.0))));
        assert_ne!(still, moved);
        // A whole-cell shift moves the belief's picture by two rows (away
        // from the borders, where the convolutions' padding differs).
        for c in 8..16 {
            assert!(
                (still.data[[12, c]] - moved.data[[10, c]]).abs() < 1e-6,
                "column {c}"
            );
        }
    }
}
