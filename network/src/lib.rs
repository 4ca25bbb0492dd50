//! The Deep Tracking network: shapes and parameters ([`model`]), the plain
//! reference implementation ([`mod@reference`]), the SIMD layer kernels
//! ([`kernels`]), the fast, allocation-free forward step ([`forward`]), the
//! training objective ([`loss`]), weight files ([`weight_file`],
//! [`metadata`]), weight snapshots ([`snapshot`]), the scoring of a filter on
//! recorded scans and beside baselines ([`score`]), the ego-motion resampling
//! of the belief ([`warp`]) and, with the `backward` feature (the trainer's),
//! back-propagation through time ([`backward`]).
#[cfg(feature = "backward")]
pub mod backward;
pub mod forward;
pub mod kernels;
pub mod loss;
pub mod metadata;
pub mod model;
pub mod reference;
pub mod score;
pub mod snapshot;
pub mod warp;
pub mod weight_file;
