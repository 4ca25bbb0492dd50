//! The contract between deeptrack processes: what a publisher and a
//! subscriber must agree on, and nothing else (the network, the simulator and
//! the real-time plumbing live in crates of their own). Each contract lives in
//! exactly one module:
//!
//! * [`geometry`] — grid spec, robot cell, frames and transforms
//! * [`grid`] — observation {visible, occupied} and occupancy grids
//! * [`scan`] — scan geometry and scan → observation decoding (REP 117)
//! * [`msg`] — the iceoryx2 payload types; [`ipc`] — nodes, services, naming, QoS;
//!   [`status`] — publishing each role's health on the `status` topic
//! * [`cli`] — the grid flags every process spells the same way
//! * [`instances`] — running pipelines found by their instance name
//! * [`config`] — the deployment configuration file (`--config FILE`)
//! * [`summary`] — the JSON a process prints for another program (run
//!   summaries, bench and load-test output)
pub mod cli;
pub mod config;
pub mod geometry;
pub mod grid;
pub mod instances;
pub mod ipc;
pub mod msg;
pub mod scan;
pub mod status;
pub mod summary;
