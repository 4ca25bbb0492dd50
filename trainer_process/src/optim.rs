//! First-order optimisers over every tensor of [`Params`] (initial belief
//! included), with optional global gradient-norm clipping.
//!
//! * SGD, optionally with (heavy-ball) momentum — the paper: lr 0.9.
//! * Adagrad — the official code (Torch `optim.adagrad`): lr 0.01.
//! * Adam — β 0.9/0.999, ε 1e-8.
//!
//! Optional decoupled weight decay (Loshchilov & Hutter's AdamW form, for
//! every optimiser): before each update the convolution weights — not the
//! biases, not the initial belief — shrink by `θ ← θ·(1 − lr·λ)`. It was
//! added to test the paper's remark that a *regularised* network finds the
//! simplest explanation (whole objects rather than their visible faces); at
//! λ = 0.1 it did not (docs/TRAINING-LOG.md#sessions-24-the-first-runs).
//!
//! The updates are PyTorch's (`torch.optim.SGD`, `Adagrad`, `Adam` without
//! weight decay), so hyperparameters carry over. The state — the step count
//! and one [`Params`]-shaped tensor set per slot ([`Optimizer::slot_names`]) —
//! is exposed so that checkpoints can save it and [`Optimizer::restore`]
//! can bring it back.

use network::model::Params;
use thiserror::Error;

/// An optimiser and its hyperparameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum OptimizerConfig {
    /// `v ← μ·v + g; θ ← θ − lr·v` (plain SGD when `momentum = 0`).
    Sgd { learning_rate: f32, momentum: f32 },
    /// `s ← s + g²; θ ← θ − lr·g / (√s + ε)`.
    Adagrad { learning_rate: f32, epsilon: f32 },
    /// `m ← β₁m + (1−β₁)g; v ← β₂v + (1−β₂)g²;
    ///  θ ← θ − lr·(m/(1−β₁ᵗ)) / (√(v/(1−β₂ᵗ)) + ε)`.
    Adam {
        learning_rate: f32,
        beta1: f32,
        beta2: f32,
        epsilon: f32,
    },
}

impl OptimizerConfig {
    /// The paper's: SGD, learning rate 0.9, no momentum.
    pub const PAPER_SGD: Self = Self::Sgd {
        learning_rate: 0.9,
        momentum: 0.0,
    };
    /// The official code's: Adagrad, learning rate 0.01 (Torch's ε 1e-10).
    pub const OFFICIAL_ADAGRAD: Self = Self::Adagrad {
        learning_rate: 0.01,
        epsilon: 1e-10,
    };

    /// Adam with the usual β 0.9/0.999, ε 1e-8.
    pub fn adam(learning_rate: f32) -> Self {
        Self::Adam {
            learning_rate,
            beta1: 0.9,
            beta2: 0.999,
            epsilon: 1e-8,
        }
    }

    /// The same optimiser with learning rate `lr`.
    pub fn with_learning_rate(self, lr: f32) -> Self {
        match self {
            Self::Sgd { momentum, .. } => Self::Sgd {
                learning_rate: lr,
                momentum,
            },
            Self::Adagrad { epsilon, .. } => Self::Adagrad {
                learning_rate: lr,
                epsilon,
            },
            Self::Adam {
                beta1,
                beta2,
                epsilon,
                ..
            } => Self::Adam {
                learning_rate: lr,
                beta1,
                beta2,
                epsilon,
            },
        }
    }

    /// The learning rate.
    pub fn learning_rate(&self) -> f32 {
        match *self {
            Self::Sgd { learning_rate, .. }
            | Self::Adagrad { learning_rate, .. }
            | Self::Adam { learning_rate, .. } => learning_rate,
        }
    }

    /// Names of the state slots this optimiser keeps, one [`Params`] each.
    pub fn slot_names(&self) -> &'static [&'static str] {
        match *self {
            Self::Sgd { momentum: 0.0, .. } => &[],
            Self::Sgd { .. } => &["momentum"],
            Self::Adagrad { .. } => &["sum_of_squares"],
            Self::Adam { .. } => &["first_moment", "second_moment"],
        }
    }

    fn validate(&self) -> Result<(), OptimizerError> {
        let positive = |name: &'static str, v: f32| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(OptimizerError::BadHyperparameter { name, value: v })
            }
        };
        let unit = |name: &'static str, v: f32| {
            if (0.0..1.0).contains(&v) {
                Ok(())
            } else {
                Err(OptimizerError::BadHyperparameter { name, value: v })
            }
        };
        match *self {
            Self::Sgd {
                learning_rate,
                momentum,
            } => {
                positive("learning_rate", learning_rate)?;
                unit("momentum", momentum)
            }
            Self::Adagrad {
                learning_rate,
                epsilon,
            } => {
                positive("learning_rate", learning_rate)?;
                positive("epsilon", epsilon)
            }
            Self::Adam {
                learning_rate,
                beta1,
                beta2,
                epsilon,
            } => {
                positive("learning_rate", learning_rate)?;
                unit("beta1", beta1)?;
                unit("beta2", beta2)?;
                positive("epsilon", epsilon)
            }
        }
    }
}

/// Why an optimiser cannot be built or restored.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum OptimizerError {
    /// A learning rate or ε that is not a positive finite number, a momentum
    /// or β outside `[0, 1)`, or a clipping bound that is not positive.
    #[error("Unable to use {name} = {value} since it is out of range")]
    BadHyperparameter { name: &'static str, value: f32 },
    /// Restored state with the wrong number of slots for this optimiser.
    #[error(
        "Unable to restore the optimiser state since it has {found} slots, expected {expected}"
    )]
    SlotCount { found: usize, expected: usize },
    /// A restored slot whose shapes differ from the parameters'.
    #[error(
        "Unable to restore optimiser slot {slot} since its tensor shapes differ from the parameters'"
    )]
    SlotShape { slot: &'static str },
}

/// An optimiser with its state.
#[derive(Debug, Clone)]
pub struct Optimizer {
    config: OptimizerConfig,
    clip_norm: Option<f32>,
    /// Decoupled weight decay λ (0 = none).
    weight_decay: f32,
    steps: u64,
    slots: Vec<Params>,
}

/// `√(Σ g²)` over every tensor, accumulated in `f64`.
pub fn global_norm(gradient: &Params) -> f64 {
    gradient
        .tensors()
        .iter()
        .flat_map(|t| t.iter())
        .map(|&g| f64::from(g) * f64::from(g))
        .sum::<f64>()
        .sqrt()
}

/// Scales `gradient` so that its global L2 norm is at most `max_norm` (a
/// no-op below it); returns the norm before scaling.
pub fn clip_global_norm(gradient: &mut Params, max_norm: f32) -> f64 {
    let norm = global_norm(gradient);
    if norm > f64::from(max_norm) {
        let scale = (f64::from(max_norm) / norm) as f32;
        for t in gradient.tensors_mut() {
            t.iter_mut().for_each(|g| *g *= scale);
        }
    }
    norm
}

fn same_shapes(a: &Params, b: &Params) -> bool {
    a.tensors()
        .iter()
        .zip(b.tensors().iter())
        .all(|(x, y)| x.len() == y.len())
        && a.grid_size() == b.grid_size()
}

impl Optimizer {
    /// A fresh optimiser (zero state, step 0) for parameters shaped like
    /// `params`. `clip_norm`: the global gradient-norm bound, if any.
    pub fn new(
        config: OptimizerConfig,
        clip_norm: Option<f32>,
        params: &Params,
    ) -> Result<Self, OptimizerError> {
        let mut zero = params.clone();
        for t in zero.tensors_mut() {
            t.fill(0.0);
        }
        let slots = vec![zero; config.slot_names().len()];
        Self::restore(config, clip_norm, 0, slots, params)
    }

    /// An optimiser with saved state: `steps` updates done, `slots` in
    /// [`OptimizerConfig::slot_names`] order, shaped like `params`.
    pub fn restore(
        config: OptimizerConfig,
        clip_norm: Option<f32>,
        steps: u64,
        slots: Vec<Params>,
        params: &Params,
    ) -> Result<Self, OptimizerError> {
        config.validate()?;
        if let Some(c) = clip_norm
            && !(c.is_finite() && c > 0.0)
        {
            return Err(OptimizerError::BadHyperparameter {
                name: "clip_norm",
                value: c,
            });
        }
        let names = config.slot_names();
        if slots.len() != names.len() {
            return Err(OptimizerError::SlotCount {
                found: slots.len(),
                expected: names.len(),
            });
        }
        if let Some((i, _)) = slots
            .iter()
            .enumerate()
            .find(|(_, s)| !same_shapes(s, params))
        {
            return Err(OptimizerError::SlotShape { slot: names[i] });
        }
        Ok(Self {
            config,
            clip_norm,
            weight_decay: 0.0,
            steps,
            slots,
        })
    }

    /// The same optimiser with decoupled weight decay `lambda` (≥ 0, finite)
    /// on the convolution weights.
    pub fn with_weight_decay(mut self, lambda: f32) -> Result<Self, OptimizerError> {
        if !(lambda.is_finite() && lambda >= 0.0) {
            return Err(OptimizerError::BadHyperparameter {
                name: "weight_decay",
                value: lambda,
            });
        }
        self.weight_decay = lambda;
        Ok(self)
    }

    /// Decoupled weight decay λ (0 = none).
    pub fn weight_decay(&self) -> f32 {
        self.weight_decay
    }

    pub fn config(&self) -> &OptimizerConfig {
        &self.config
    }

    /// Sets the learning rate of the updates that follow (a schedule's
    /// step); the state and the other hyperparameters stay.
    pub fn set_learning_rate(&mut self, lr: f32) {
        self.config = self.config.with_learning_rate(lr);
    }

    pub fn clip_norm(&self) -> Option<f32> {
        self.clip_norm
    }

    /// Number of updates done.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Names of [`Optimizer::slots`].
    pub fn slot_names(&self) -> &'static [&'static str] {
        self.config.slot_names()
    }

    /// The state tensors, in [`Optimizer::slot_names`] order.
    pub fn slots(&self) -> &[Params] {
        &self.slots
    }

    /// One update of `params` from `gradient` (clipped in place first if a
    /// bound is set). Returns the gradient's global L2 norm before clipping.
    /// Allocation-free.
    pub fn step(&mut self, params: &mut Params, gradient: &mut Params) -> f64 {
        let norm = match self.clip_norm {
            Some(c) => clip_global_norm(gradient, c),
            None => global_norm(gradient),
        };
        self.steps += 1;
        if self.weight_decay > 0.0 {
            let keep = 1.0 - self.config.learning_rate() * self.weight_decay;
            let [encoder, _, tracker, _, decoder, _, _] = params.tensors_mut();
            for w in [encoder, tracker, decoder] {
                w.iter_mut().for_each(|p| *p *= keep);
            }
        }
        let grads = gradient.tensors();
        match self.config {
            OptimizerConfig::Sgd {
                learning_rate: lr,
                momentum,
            } => {
                if let Some(v) = self.slots.first_mut() {
                    for ((p, v), g) in params
                        .tensors_mut()
                        .into_iter()
                        .zip(v.tensors_mut())
                        .zip(grads)
                    {
                        for ((p, v), &g) in p.iter_mut().zip(v.iter_mut()).zip(g) {
                            *v = momentum * *v + g;
                            *p -= lr * *v;
                        }
                    }
                } else {
                    for (p, g) in params.tensors_mut().into_iter().zip(grads) {
                        for (p, &g) in p.iter_mut().zip(g) {
                            *p -= lr * g;
                        }
                    }
                }
            }
            OptimizerConfig::Adagrad {
                learning_rate: lr,
                epsilon,
            } => {
                let s = &mut self.slots[0];
                for ((p, s), g) in params
                    .tensors_mut()
                    .into_iter()
                    .zip(s.tensors_mut())
                    .zip(grads)
                {
                    for ((p, s), &g) in p.iter_mut().zip(s.iter_mut()).zip(g) {
                        *s += g * g;
                        *p -= lr * g / (s.sqrt() + epsilon);
                    }
                }
            }
            OptimizerConfig::Adam {
                learning_rate: lr,
                beta1,
                beta2,
                epsilon,
            } => {
                let t = self.steps as i32;
                let c1 = 1.0 - f64::from(beta1).powi(t);
                let c2 = 1.0 - f64::from(beta2).powi(t);
                let step_size = (f64::from(lr) / c1) as f32;
                let inv_sqrt_c2 = (1.0 / c2.sqrt()) as f32;
                let [m, v] = &mut self.slots[..] else {
                    unreachable!("Adam keeps two slots (checked in restore)")
                };
                for (((p, m), v), g) in params
                    .tensors_mut()
                    .into_iter()
                    .zip(m.tensors_mut())
                    .zip(v.tensors_mut())
                    .zip(grads)
                {
                    for (((p, m), v), &g) in p.iter_mut().zip(m.iter_mut()).zip(v.iter_mut()).zip(g)
                    {
                        *m = beta1 * *m + (1.0 - beta1) * g;
                        *v = beta2 * *v + (1.0 - beta2) * g * g;
                        *p -= step_size * *m / (v.sqrt() * inv_sqrt_c2 + epsilon);
                    }
                }
            }
        }
        norm
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::geometry::GridSpec;

    fn grid() -> GridSpec {
        GridSpec {
            width: 2,
            height: 1,
            robot_row: 0,
            robot_col: 0,
            ..GridSpec::default()
        }
    }

    /// Params whose every entry is `v`, except the decoder bias `d`.
    fn filled(v: f32, d: f32) -> Params {
        let mut p = Params::zeros(&grid());
        for t in p.tensors_mut() {
            t.fill(v);
        }
        p.decoder_bias[0] = d;
        p
    }

    fn close(a: f32, b: f32) -> bool {
        (a - b).abs() <= 1e-6 * (1.0 + b.abs())
    }

    #[test]
    fn sgd_is_theta_minus_lr_g() {
        let mut p = filled(1.0, 2.0);
        let mut g = filled(0.5, -1.0);
        let mut o = Optimizer::new(OptimizerConfig::PAPER_SGD, None, &p).unwrap();
        o.step(&mut p, &mut g);
        assert!(close(p.encoder_weight[[0, 0, 0, 0]], 1.0 - 0.9 * 0.5));
        assert!(close(p.decoder_bias[0], 2.0 + 0.9));
        assert!(o.slots().is_empty());
    }

    #[test]
    fn sgd_momentum_accumulates_velocity() {
        let cfg = OptimizerConfig::Sgd {
            learning_rate: 0.1,
            momentum: 0.5,
        };
        let mut p = filled(1.0, 0.0);
        let mut o = Optimizer::new(cfg, None, &p).unwrap();
        o.step(&mut p, &mut filled(2.0, 0.0)); // v = 2,   θ = 1 − 0.2 = 0.8
        o.step(&mut p, &mut filled(2.0, 0.0)); // v = 3,   θ = 0.8 − 0.3 = 0.5
        assert!(close(p.tracker_bias[3], 0.5));
        assert!(close(o.slots()[0].tracker_bias[3], 3.0));
        assert_eq!(o.steps(), 2);
    }

    #[test]
    fn adagrad_divides_by_root_of_summed_squares() {
        let mut p = filled(1.0, 0.0);
        let mut o = Optimizer::new(OptimizerConfig::OFFICIAL_ADAGRAD, None, &p).unwrap();
        o.step(&mut p, &mut filled(3.0, 0.0)); // s = 9:  θ = 1 − 0.01·3/3 = 0.99
        o.step(&mut p, &mut filled(4.0, 0.0)); // s = 25: θ = 0.99 − 0.01·4/5 = 0.982
        assert!(close(p.initial_belief[[0, 0, 1]], 0.982));
        assert!(close(o.slots()[0].initial_belief[[0, 0, 1]], 25.0));
        // A zero gradient leaves the parameter exactly where it is (ε keeps 0/0 away).
        assert_eq!(p.decoder_bias[0], 0.0);
    }

    #[test]
    fn weight_decay_shrinks_only_the_convolution_weights() {
        for cfg in [
            OptimizerConfig::PAPER_SGD,
            OptimizerConfig::OFFICIAL_ADAGRAD,
            OptimizerConfig::adam(0.1),
        ] {
            let mut p = filled(2.0, 2.0);
            let mut o = Optimizer::new(cfg, None, &p)
                .unwrap()
                .with_weight_decay(0.5)
                .unwrap();
            // A zero gradient moves nothing but the decay: θ·(1 − lr·λ).
            o.step(&mut p, &mut filled(0.0, 0.0));
            let keep = 1.0 - cfg.learning_rate() * 0.5;
            for w in [&p.encoder_weight, &p.tracker_weight, &p.decoder_weight] {
                assert!(w.iter().all(|&v| close(v, 2.0 * keep)), "{cfg:?}");
            }
            assert!(p.encoder_bias.iter().all(|&v| v == 2.0));
            assert!(p.tracker_bias.iter().all(|&v| v == 2.0));
            assert_eq!(p.decoder_bias[0], 2.0);
            assert!(p.initial_belief.iter().all(|&v| v == 2.0));
        }
        let o = Optimizer::new(OptimizerConfig::adam(0.1), None, &filled(0.0, 0.0)).unwrap();
        assert_eq!(o.weight_decay(), 0.0);
        for bad in [-0.1, f32::NAN, f32::INFINITY] {
            let e = o.clone().with_weight_decay(bad).unwrap_err();
            assert!(matches!(
                e,
                OptimizerError::BadHyperparameter {
                    name: "weight_decay",
                    ..
                }
            ));
        }
    }

    #[test]
    fn adam_matches_the_hand_computed_update() {
        let mut p = filled(1.0, 0.0);
        let mut o = Optimizer::new(OptimizerConfig::adam(0.1), None, &p).unwrap();
        // Step 1: m = 0.1·g, v = 0.001·g², m̂ = g, v̂ = g² ⇒ θ −= lr·g/(|g| + ε) ≈ lr.
        o.step(&mut p, &mut filled(2.0, 0.0));
        assert!(close(p.encoder_bias[0], 1.0 - 0.1 * 2.0 / (2.0 + 1e-8)));
        // Step 2 with g = −1, by hand in f64.
        o.step(&mut p, &mut filled(-1.0, 0.0));
        let (b1, b2) = (0.9f64, 0.999f64);
        let m = b1 * (0.1 * 2.0) - 0.1;
        let v = b2 * (0.001 * 4.0) + 0.001 * 1.0;
        let mhat = m / (1.0 - b1 * b1);
        let vhat = v / (1.0 - b2 * b2);
        let expected = 1.0 - 0.1 * 2.0 / (2.0 + 1e-8) - 0.1 * mhat / (vhat.sqrt() + 1e-8);
        assert!(
            close(p.encoder_bias[0], expected as f32),
            "{} vs {expected}",
            p.encoder_bias[0]
        );
        assert_eq!(o.slot_names(), &["first_moment", "second_moment"]);
    }

    #[test]
    fn clipping_scales_to_the_bound_and_reports_the_raw_norm() {
        let p0 = filled(0.0, 0.0);
        let n = p0.tensors().iter().map(|t| t.len()).sum::<usize>() as f64;
        let mut g = filled(1.0, 1.0);
        let norm = clip_global_norm(&mut g, 2.0);
        assert!((norm - n.sqrt()).abs() < 1e-9);
        assert!((global_norm(&g) - 2.0).abs() < 1e-5);
        // Below the bound nothing changes.
        let mut small = filled(1e-3, 1e-3);
        let before = small.clone();
        clip_global_norm(&mut small, 2.0);
        assert_eq!(small, before);
        // Through the optimiser: SGD moves by lr · clipped gradient.
        let mut p = p0.clone();
        let mut o = Optimizer::new(
            OptimizerConfig::Sgd {
                learning_rate: 1.0,
                momentum: 0.0,
            },
            Some(2.0),
            &p,
        )
        .unwrap();
        let reported = o.step(&mut p, &mut filled(1.0, 1.0));
        assert!((reported - n.sqrt()).abs() < 1e-9);
        assert!((global_norm(&p) - 2.0).abs() < 1e-5);
    }

    #[test]
    fn restore_checks_slots() {
        let p = filled(0.0, 0.0);
        let cfg = OptimizerConfig::adam(1e-3);
        let o = Optimizer::new(cfg, None, &p).unwrap();
        let ok = Optimizer::restore(cfg, None, 7, o.slots().to_vec(), &p).unwrap();
        assert_eq!(ok.steps(), 7);
        assert_eq!(
            Optimizer::restore(cfg, None, 7, vec![p.clone()], &p).unwrap_err(),
            OptimizerError::SlotCount {
                found: 1,
                expected: 2
            }
        );
        let other = Params::zeros(&GridSpec::default());
        assert_eq!(
            Optimizer::restore(cfg, None, 7, vec![p.clone(), other], &p).unwrap_err(),
            OptimizerError::SlotShape {
                slot: "second_moment"
            }
        );
        assert!(matches!(
            Optimizer::new(OptimizerConfig::adam(-1.0), None, &p),
            Err(OptimizerError::BadHyperparameter { .. })
        ));
        assert!(matches!(
            Optimizer::new(cfg, Some(0.0), &p),
            Err(OptimizerError::BadHyperparameter {
                name: "clip_norm",
                ..
            })
        ));
    }
}
