//! Everything two deeptrack processes must agree on. Each contract lives in
//! exactly one module:
//!
//! * [`geometry`] — grid spec, robot cell, frames and transforms
//! * [`grid`] — observation {visible, occupied} and occupancy grids
//! * [`msg`] — the iceoryx2 payload types; [`ipc`] — nodes, services, naming
//! * [`clock`] — the monotonic clock of every stamp
//! * [`net`] — the network: parameters, reference and fast forward step
//! * [`sim`] — the simulated world, laser scanner and ground truth
pub mod clock;
pub mod geometry;
pub mod grid;
pub mod msg;
pub mod net;
pub mod sim;
