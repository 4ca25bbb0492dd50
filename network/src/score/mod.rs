//! Scoring a filter without the launcher: the counting ([`metrics`]), the
//! dropout schedule of the evaluation ([`schedule`]), what is scored
//! ([`predictor`]: the network, and the [`baselines`]) and the protocol on
//! recorded real scans ([`recorded`]). `deeptrack eval` and `validate` (the
//! launcher's `src/eval/`, which re-exports these paths) and the live
//! trainer's snapshot gate (`trainer_process/src/gate.rs`) use the same code,
//! so a gate figure is an `eval --recording` figure.

pub mod baselines;
pub mod metrics;
pub mod predictor;
pub mod recorded;
pub mod schedule;
