//! The `deeptrack` launcher's library: what the launcher, its tools and the
//! multi-process integration tests share.
//!
//! * [`cli`] — the launcher's command line; [`demo`] — the live pipeline;
//!   [`topic`] — inspecting its topics
//! * [`list`] — the running pipelines and their roles
//! * [`procs`] — starting, watching and stopping the pipeline's processes
//! * [`stages`] — the flags that make each stage of the pipeline
//! * [`supervise`] — the launcher's policy: restart what ends or freezes
//! * [`loadtest`] — the real processes driven at a rate and measured
//! * [`eval`] — scoring weights against ground truth beside two baselines
//! * [`render`] — PNG frames and GIFs of observation | prediction | truth
//! * [`view`] — the live terminal view of a running pipeline
//! * [`replay`] — a recording's scans published on an instance;
//!   [`record`] — an instance's topics written to MCAP
//! * [`companion`] — `ros2` and `bridge`, which become their own binaries;
//!   [`remote`] — the tools' `--zenoh`, through a private bridge
//! * [`panels`] — the colours those pictures share; [`picture`] — fonts and files
//! * [`scenario`], [`weights_source`] — the flags and weights the tools share
pub mod cli;
pub mod companion;
pub mod demo;
pub mod eval;
pub mod list;
pub mod loadtest;
pub mod panels;
pub mod picture;
pub mod procs;
pub mod record;
pub mod remote;
pub mod render;
pub mod replay;
pub mod scenario;
pub mod stages;
pub mod supervise;
pub mod topic;
pub mod view;
pub mod weights_source;
