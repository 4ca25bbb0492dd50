//! Where training sequences come from.
//!
//! * [`sim`] — generated in-process by the simulator from the seeds of a
//!   finite data set (reproducible: a sequence is a function of its seed).
//! * [`live`] — random windows of the most recent steps of the live `scan`
//!   (and `truth`) stream, kept in a bounded ring (`ring`), with scans and
//!   truths paired by `seq` for supervised training (`pairing`).
pub mod live;
mod pairing;
mod ring;
pub mod sim;
