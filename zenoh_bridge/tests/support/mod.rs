//! What the bridge's multi-host tests share: free loopback ports, bridges
//! and the real roles started on a "host" (an iceoryx2 prefix of its own),
//! and a test's own subscribers on a host's instance.

#![allow(dead_code)] // Each test binary uses its own part of it.

use std::net::TcpListener;
use std::time::{Duration, Instant};

use common::ipc::{IpcConfig, Topic};
use common::msg::{OccupancyMsg, Role, StatusMsg};
use iceoryx2::prelude::*;
use serde_json::Value;
use test_support::{Pipeline, Proc, workspace_binary};

pub const READY: Duration = Duration::from_secs(30);

/// A TCP port on 127.0.0.1 that was free a moment ago.
pub fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("a free port on 127.0.0.1")
        .port()
}

pub fn bridge(pipeline: &Pipeline, flags: &[&str]) -> Proc {
    let mut args = pipeline.args();
    args.extend(
        ["--status-interval", "0"]
            .iter()
            .chain(flags)
            .map(|s| s.to_string()),
    );
    Proc::spawn(
        "deeptrack-bridge",
        std::path::Path::new(env!("CARGO_BIN_EXE_deeptrack-bridge")),
        &args,
    )
}

pub fn ready(p: Proc) -> Proc {
    p.log.wait_for(zenoh_bridge::bridge::READY_LINE, READY);
    p
}

/// The JSON summary a bridge logs when it stops.
pub fn summary(p: &mut Proc) -> Value {
    let status = p.terminate(READY);
    assert!(status.success(), "the bridge exits cleanly: {status}");
    let line = p
        .log
        .lines()
        .into_iter()
        .find_map(|l| l.strip_prefix("bridge: stopped: ").map(String::from))
        .expect("a summary line");
    serde_json::from_str(&line).expect("the summary is JSON")
}

/// The counter `name` of the route `topic`/`direction` in a summary.
pub fn counter(summary: &Value, topic: &str, direction: &str, name: &str) -> u64 {
    summary["routes"]
        .as_array()
        .expect("routes")
        .iter()
        .find(|r| r["topic"] == topic && r["direction"] == direction)
        .unwrap_or_else(|| panic!("a {direction} route of {topic}: {summary}"))[name]
        .as_u64()
        .expect("a count")
}

/// Subscribers on one host's instance, and the listeners they sleep on.
pub struct Watch {
    _node: Node<ipc::Service>,
    occupancy: iceoryx2::port::subscriber::Subscriber<ipc::Service, OccupancyMsg, ()>,
    occupancy_event: iceoryx2::port::listener::Listener<ipc::Service>,
    status: iceoryx2::port::subscriber::Subscriber<ipc::Service, StatusMsg, ()>,
    status_event: iceoryx2::port::listener::Listener<ipc::Service>,
}

/// Sleeps until `listener` is notified, at most 100 ms.
pub fn nap(listener: &iceoryx2::port::listener::Listener<ipc::Service>) {
    common::ipc::wait_for_notification(listener, Duration::from_millis(100)).expect("a wait");
}

impl Watch {
    pub fn new(ipc: &IpcConfig) -> Self {
        let node = ipc.node("test_watch").expect("a node");
        Self {
            occupancy: ipc.subscriber::<OccupancyMsg>(&node).expect("occupancy"),
            occupancy_event: ipc.listener(&node, Topic::Occupancy).expect("a listener"),
            status: ipc.subscriber::<StatusMsg>(&node).expect("status"),
            status_event: ipc.listener(&node, Topic::Status).expect("a listener"),
            _node: node,
        }
    }

    /// Waits (bounded) until `n` answers have arrived; returns their seqs.
    pub fn answers(&self, n: usize, timeout: Duration) -> Vec<u64> {
        let deadline = Instant::now() + timeout;
        let mut seqs = Vec::new();
        while seqs.len() < n {
            assert!(
                Instant::now() < deadline,
                "{n} answers within {timeout:?}; got {seqs:?}"
            );
            while let Some(s) = self.occupancy.receive().expect("receive") {
                assert_eq!(
                    s.geometry.spec().expect("a valid geometry"),
                    test_support::tiny_grid()
                );
                assert!(s.run_id != 0, "a filter's answer carries its run id");
                seqs.push(s.seq);
            }
            nap(&self.occupancy_event);
        }
        seqs
    }

    /// Waits (bounded) for a status of `role` that `wanted` accepts.
    pub fn status(&self, role: Role, wanted: impl Fn(&StatusMsg) -> bool) -> StatusMsg {
        let deadline = Instant::now() + READY;
        loop {
            while let Some(s) = self.status.receive().expect("receive") {
                if s.role() == Some(role) && wanted(&s) {
                    return *s;
                }
            }
            assert!(
                Instant::now() < deadline,
                "a {role} status as wanted within {READY:?}"
            );
            nap(&self.status_event);
        }
    }
}

/// A filter on host `host`'s instance, untrained on the tiny grid, with a
/// 100 ms budget (nothing on the network may hold it up that long) and
/// status every 0.2 s; ready.
pub fn filter(host: &Pipeline) -> Proc {
    let mut args = host.args();
    args.extend(test_support::tiny_grid_args());
    args.extend(test_support::untrained_filter_args(100));
    let filter = Proc::spawn("filter_process", &workspace_binary("filter_process"), &args);
    filter.log.wait_for(filter_process::READY_LINE, READY);
    filter
}

/// A simulated scanner on host `host`'s instance at `rate_hz`, then `extra`.
pub fn sim(host: &Pipeline, rate_hz: u32, extra: &[&str]) -> Proc {
    let mut args = host.args();
    args.extend(test_support::tiny_grid_args());
    args.extend(["--rate-hz".to_string(), rate_hz.to_string()]);
    args.extend(extra.iter().map(|s| s.to_string()));
    Proc::spawn("sim_process", &workspace_binary("sim_process"), &args)
}
