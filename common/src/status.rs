//! Publishing the `status` topic: each role's health, about once a second
//! (see [`StatusMsg`]).
//!
//! The publisher fills the fields every role shares (seq, stamp, run id,
//! pid, role, dropped log lines) and paces them: it says when a status is
//! [`due`](StatusPublisher::due) and derives the window and the rate from
//! the role's running total; the role fills the rest. Status is for
//! people and watchdogs, never on a real-time path: the filter publishes it
//! from its monitor thread.

use iceoryx2::node::Node;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::ipc;
use thiserror::Error;

use std::time::{Duration, Instant};

use crate::ipc::{IpcConfig, IpcError, Topic};
use crate::msg::{Role, StatusMsg};
use runtime::clock::now_ns;

/// How often roles publish their status, ns.
pub const STATUS_PERIOD_NS: u64 = 1_000_000_000;

/// Why a status message could not be published.
#[derive(Debug, Error)]
pub enum StatusPublishError {
    /// No shared-memory sample was free (every subscriber holds its buffer full).
    #[error("Unable to publish the status since no sample could be loaned: {0:?}")]
    Loan(iceoryx2::port::LoanError),
    /// The sample could not be delivered.
    #[error("Unable to publish the status since sending failed: {0:?}")]
    Send(iceoryx2::port::SendError),
}

/// One role's `status` publisher.
pub struct StatusPublisher {
    role: Role,
    seq: u64,
    publisher: Publisher<ipc::Service, StatusMsg, ()>,
    notifier: Notifier<ipc::Service>,
    /// When the last status went out (or the publisher opened), and the
    /// role's total then: the window of the next status.
    last: (Instant, u64),
}

impl std::fmt::Debug for StatusPublisher {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StatusPublisher")
            .field("role", &self.role)
            .field("seq", &self.seq)
            .finish_non_exhaustive()
    }
}

impl StatusPublisher {
    /// Opens the instance's `status` topic on `node` for `role`.
    pub fn open(ipc: &IpcConfig, node: &Node<ipc::Service>, role: Role) -> Result<Self, IpcError> {
        Ok(Self {
            role,
            seq: 0,
            publisher: ipc.publisher::<StatusMsg>(node)?,
            notifier: ipc.notifier(node, Topic::Status)?,
            last: (Instant::now(), 0),
        })
    }

    /// Whether a status period has passed since the last status.
    pub fn due(&self) -> bool {
        self.last.0.elapsed() >= Duration::from_nanos(STATUS_PERIOD_NS)
    }

    /// The role's total at the last status (0 before the first).
    pub fn last_total(&self) -> u64 {
        self.last.1
    }

    /// Publishes `status` with the shared fields filled in, and its window
    /// and rate: the time since the last status and `status.total`'s growth
    /// over it. The window restarts even when sending fails, so a failing
    /// status is retried next period, not at once. A subscriber that cannot
    /// be woken is not an error (status is best effort).
    pub fn publish(&mut self, mut status: StatusMsg) -> Result<(), StatusPublishError> {
        let (since, total_then) = std::mem::replace(&mut self.last, (Instant::now(), status.total));
        let window = since.elapsed();
        status.window_ns = window.as_nanos() as u64;
        status.rate_hz = (status.total.saturating_sub(total_then) as f64
            / window.as_secs_f64().max(1e-9)) as f32;
        self.seq += 1;
        status.seq = self.seq;
        status.stamp_ns = now_ns();
        status.run_id = runtime::run::run_id();
        status.pid = std::process::id();
        status.role = self.role as u32;
        status.log_lines_dropped = runtime::log::dropped_lines();
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(StatusPublishError::Loan)?;
        sample
            .write_payload(status)
            .send()
            .map_err(StatusPublishError::Send)?;
        let _ = self.notifier.notify();
        Ok(())
    }
}
