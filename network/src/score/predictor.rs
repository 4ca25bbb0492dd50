//! What the evaluation scores: anything that turns a stream of (possibly
//! dropped) observations into occupancy probabilities, and can say what it
//! would output after further empty frames.
//!
//! [`ModelPredictor`] runs the network; the baselines are in
//! [`super::baselines`].

use crate::forward::{Belief, Network, NetworkError, ShapeError, Workspace};
use crate::kernels::KernelPath;
use crate::model::Params;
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
    /// The running belief of a forecast.
    ahead: Belief,
}

impl ModelPredictor {
    /// The network of `params` on the fastest kernels this CPU runs.
    pub fn new(params: &Params) -> Result<Self, NetworkError> {
        let network = Network::new(params, KernelPath::detect())?;
        Ok(Self {
            workspace: Workspace::new(&network),
            belief: Belief::new(&network),
            ahead: Belief::new(&network),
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
}
