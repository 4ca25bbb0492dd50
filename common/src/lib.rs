//! Everything two deeptrack processes must agree on. Each contract lives in
//! exactly one module:
//!
//! * [`geometry`] — grid spec, robot cell, frames and transforms
//! * [`grid`] — observation {visible, occupied} and occupancy grids
//! * [`scan`] — scan geometry and scan → observation decoding (REP 117)
//! * [`msg`] — the iceoryx2 payload types; [`ipc`] — nodes, services, naming, QoS;
//!   [`status`] — publishing each role's health on the `status` topic
//! * [`clock`] — the monotonic clock of every stamp; [`run`] — run ids
//! * [`net`] — the network: parameters, reference and fast forward step
//! * [`weights`] — weight files (safetensors) and weight snapshot validation;
//!   [`metadata`] — the safetensors metadata entries weight files and checkpoints share
//! * [`atomic_file`] — crash-safe file replacement (temp file, fsync, rename)
//! * [`sim`] — the simulated world, laser scanner and ground truth
//! * [`rt`], [`shutdown`], [`latency`], [`cli`], [`report`], [`log`] — what every process's main loop shares
pub mod atomic_file;
pub mod cli;
pub mod clock;
pub mod geometry;
pub mod grid;
pub mod ipc;
pub mod latency;
pub mod log;
pub mod metadata;
pub mod msg;
pub mod net;
pub mod report;
pub mod rt;
pub mod run;
pub mod scan;
pub mod shutdown;
pub mod sim;
pub mod status;
pub mod weights;
