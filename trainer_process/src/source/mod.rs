//! Where training sequences come from.
//!
//! * [`sim`] — generated in-process by the simulator from the seeds of a
//!   finite data set (reproducible: a sequence is a function of its seed).
//! * [`live`] — random windows of the most recent steps of the live `scan`
//!   (and `truth`) stream of one or more instances, kept in a bounded ring
//!   per instance (`ring`, `fleet`), with scans and truths paired by `seq`
//!   for supervised training (`pairing`).
//! * [`recording`] — windows of recorded real scans (MCAP, ROS 1 bags,
//!   CARMEN logs), with a held-back time span per recording.
mod fleet;
pub mod live;
mod pairing;
pub mod recording;
mod ring;
pub mod sim;
