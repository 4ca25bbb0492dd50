//! Publishing weight snapshots on the `weights` topic for the filter.
//!
//! A snapshot is ~1 MB, so it is written in place into a loaned
//! shared-memory sample ([`snapshot::write_snapshot`]), never built on the
//! stack, then sent, then the topic's event is notified so a filter blocked
//! on it wakes up. Versions increase strictly, across resumes too: the last
//! published version is part of every checkpoint.
//!
//! The topic keeps a history of one sample, so a filter that starts (or
//! restarts) late still gets the latest snapshot. iceoryx2 delivers history
//! when the *publisher* updates its connections, so [`SnapshotPublisher::
//! update_connections`] is called after every iteration and while waiting
//! for live data: a late filter gets the latest snapshot within one
//! iteration, not one publishing period.
//!
//! The publisher also carries the trainer's `status` (about once a
//! second, [`SnapshotPublisher::report_status`]) and stamps every snapshot
//! with this process's run id, so a filter tells a restarted trainer's
//! snapshots from ones it has already seen.
//!
//! **A fleet.** A live run on several instances (`--live-instance`, one
//! per robot) sends every snapshot to the `weights` topic of each of them
//! as well as to its own `--instance`'s: the same snapshot (weights,
//! version, run id) on every topic, so each robot's filter swaps in what
//! the others do, and a filter of any instance tells this run's versions
//! apart from another trainer's. `weights` takes one writer per instance
//! (`common::ipc`), so opening fails, naming the instance, when another
//! trainer already publishes to one of them. `status` stays on the
//! trainer's own instance.

use anyhow::{Context, Result};
use common::geometry::GridSpec;
use common::ipc::{IpcConfig, Topic};
use common::msg::{Role, RoleState, StatusMsg, WeightsMsg};
use common::status::StatusPublisher;
use iceoryx2::node::Node;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::ipc;
use network::model::Params;
use network::snapshot;

/// The `weights` topic of one instance.
struct Target {
    publisher: Publisher<ipc::Service, WeightsMsg, ()>,
    notifier: Notifier<ipc::Service>,
    /// The topic's service name, for errors.
    service: String,
}

impl Target {
    fn open(ipc: &IpcConfig, node: &Node<ipc::Service>) -> Result<Self> {
        Ok(Self {
            publisher: ipc.publisher::<WeightsMsg>(node)?,
            notifier: ipc.notifier(node, Topic::Weights)?,
            service: ipc.service_path(Topic::Weights),
        })
    }
}

/// The `weights` publishers of a training run.
pub struct SnapshotPublisher {
    _node: Node<ipc::Service>,
    /// The trainer's own instance first, then the others of the fleet.
    targets: Vec<Target>,
    status: StatusPublisher,
    grid: GridSpec,
    version: u64,
}

impl std::fmt::Debug for SnapshotPublisher {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SnapshotPublisher")
            .field("grid", &self.grid)
            .field("version", &self.version)
            .finish_non_exhaustive()
    }
}

impl SnapshotPublisher {
    /// Opens the topic of `ipc` and those of `fleet` (the other instances
    /// the run sends its snapshots to, on `ipc`'s prefix); the first
    /// snapshot gets version `last_version + 1`.
    pub fn open(
        ipc: &IpcConfig,
        fleet: &[IpcConfig],
        grid: GridSpec,
        last_version: u64,
    ) -> Result<Self> {
        let node = ipc.node("trainer")?;
        let mut targets = vec![Target::open(ipc, &node)?];
        for other in fleet {
            targets.push(Target::open(other, &node).with_context(|| {
                format!(
                    "Unable to send snapshots to --live-instance {}",
                    other.instance
                )
            })?);
        }
        let status = StatusPublisher::open(ipc, &node, Role::Trainer)?;
        Ok(Self {
            _node: node,
            targets,
            status,
            grid,
            version: last_version,
        })
    }

    /// Version of the last snapshot published (0 = none).
    pub fn version(&self) -> u64 {
        self.version
    }

    /// Publishes `params` as the next version on every instance's topic;
    /// returns it.
    pub fn publish(&mut self, params: &Params, iteration: u64, loss: f32) -> Result<u64> {
        let version = self.version + 1;
        for target in &self.targets {
            let mut sample = target
                .publisher
                .loan_uninit()
                .with_context(|| format!("Unable to loan a sample of {}", target.service))?;
            snapshot::write_snapshot(
                sample.payload_mut(),
                params,
                &self.grid,
                version,
                iteration,
                loss,
            )
            .with_context(|| format!("Unable to write weights snapshot v{version}"))?
            .run_id = runtime::run::run_id();
            // SAFETY: write_snapshot initialised every byte of the payload.
            let sample = unsafe { sample.assume_init() };
            sample.send().with_context(|| {
                format!(
                    "Unable to send weights snapshot v{version} on {}",
                    target.service
                )
            })?;
            target
                .notifier
                .notify()
                .with_context(|| format!("Unable to notify the listeners of {}", target.service))?;
        }
        self.version = version;
        Ok(version)
    }

    /// Publishes the trainer's `status` if a status period has passed since
    /// the last: `iteration` iterations done, `waiting` for live data,
    /// `rejected` snapshots held back by the gate (`crate::gate`). Best
    /// effort: callers log an error and train on.
    pub fn report_status(&mut self, iteration: u64, waiting: bool, rejected: u64) -> Result<()> {
        if !self.status.due() {
            return Ok(());
        }
        self.status
            .publish(StatusMsg {
                state: if waiting {
                    RoleState::Waiting
                } else {
                    RoleState::Running
                } as u32,
                total: iteration,
                rejected_snapshots: rejected,
                weights_version: self.version,
                weights_run_id: runtime::run::run_id(),
                ..StatusMsg::default()
            })
            .context("Unable to publish the trainer's status")?;
        Ok(())
    }

    /// Connects subscribers that appeared since the last call and hands
    /// them the latest snapshot (the topic's history), on every instance.
    pub fn update_connections(&self) -> Result<()> {
        for target in &self.targets {
            target.publisher.update_connections().with_context(|| {
                format!("Unable to update the connections of {}", target.service)
            })?;
        }
        Ok(())
    }
}
