//! Run ids: which process start made a message.
//!
//! Sequence numbers and snapshot versions restart when a process restarts,
//! so on their own a consumer cannot tell a restarted filter from lost
//! answers, or a restarted trainer's v1 from the v1 it already has. Every
//! answer, snapshot and status carries the run id of the process that made
//! it: random per process start, never 0 (0 means "none": the weights a
//! filter started with).

use std::sync::OnceLock;

/// This process's run id: drawn once, the same on every call.
pub fn run_id() -> u64 {
    static ID: OnceLock<u64> = OnceLock::new();
    *ID.get_or_init(|| {
        loop {
            let id: u64 = rand::random();
            if id != 0 {
                break id;
            }
        }
    })
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_run_id_is_nonzero_and_stable_within_a_process() {
        let id = super::run_id();
        assert_ne!(id, 0);
        assert_eq!(super::run_id(), id);
    }
}
