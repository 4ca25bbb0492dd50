//! `deeptrack-bridge`: a pipeline's topics over Zenoh, so that a planner,
//! monitor or recorder on another host sees a robot's answers, and a fleet
//! of robots feeds one trainer whose snapshots go back to every robot
//! (docs/BRIDGE.md).
//!
//! Each module is one part of it: [`cli`] (flags and the checked plan),
//! [`session`] (the Zenoh session, keys and writer tokens), [`wire`] (what
//! one sample carries), [`routes`] (each topic's way out and in),
//! [`inbox`] (inbound samples queued for the thread that publishes them),
//! [`bridge`] (the threads and the bridge's life).

pub mod bridge;
pub mod cli;
pub mod inbox;
pub mod routes;
pub mod session;
pub mod wire;
