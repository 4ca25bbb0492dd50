//! The trainer: learns the network's weights asynchronously, beside the
//! filter, from raw observation sequences.
//!
//! * [`dropout`] — the unsupervised training signal: which frames and cells
//!   of a sequence the network is shown.
//! * [`optim`] — SGD, Adagrad, Adam over every parameter tensor, with
//!   optional global gradient-norm clipping.
//! * [`train`] — [`train::Trainer`]: one iteration = dropout, forward and
//!   back-propagation through time over a batch, one optimiser step.
//! * [`mod@bench`] — the training-speed benchmark of the `bench` subcommand.
pub mod bench;
pub mod dropout;
pub mod optim;
pub mod train;
