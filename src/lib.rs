//! The `deeptrack` launcher's library: what the launcher, its tools and the
//! multi-process integration tests share.
pub mod procs;
