//! The trainer: learns the network's weights asynchronously, beside the
//! filter, from raw observation sequences.
//!
//! * [`dropout`] — the unsupervised training signal: which frames and cells
//!   of a sequence the network is shown.
//! * [`optim`] — SGD, Adagrad, Adam over every parameter tensor, with
//!   optional global gradient-norm clipping.
//! * [`schedule`] — the learning rate by iteration (constant, or a linear
//!   or cosine decay).
//! * [`train`] — [`train::Trainer`]: one iteration = dropout, forward and
//!   back-propagation through time over a batch, one optimiser step.
//! * [`mod@bench`] — the training-speed benchmark of the `bench` subcommand.
//!
//! The process around them:
//!
//! * [`cli`] — the command line and its validation into a [`cli::Plan`];
//! * [`source`] — training sequences from the simulator or the live stream;
//! * [`run`] — the iteration loop, exact resumption, the outputs;
//! * [`checkpoint`] — checkpoint files; [`publish`] — weight snapshots;
//! * [`progress`] — the progress bar or log lines.
pub mod bench;
pub mod checkpoint;
pub mod cli;
pub mod dropout;
pub mod entry;
pub mod optim;
pub mod progress;
pub mod publish;
pub mod run;
pub mod schedule;
pub mod source;
pub mod train;
