//! `--zenoh ENDPOINT --robot NAME`: a tool reads a robot on another host.
//!
//! The tool itself stays a plain iceoryx2 subscriber (and this launcher
//! free of the Zenoh stack): it starts a private `deeptrack-bridge` that
//! receives the robot's topics from Zenoh into an instance and iceoryx2
//! prefix of its own on this host (a *mirror*), reads that instance, and
//! stops the bridge and removes the mirror's shared-memory files when it
//! is done.

use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use common::ipc::{IpcArgs, Topic};

use crate::companion::BRIDGE_BINARY;
use crate::procs::{LineSink, Managed};

/// The line `deeptrack-bridge` prints once its ports exist
/// (`zenoh_bridge::bridge::READY_LINE`; zenoh_bridge/tests/two_hosts.rs reads a
/// remote robot through it).
pub const BRIDGE_READY_LINE: &str = "bridge: ready";
/// How long the mirror may take to connect and open its ports.
const MIRROR_READY: Duration = Duration::from_secs(20);
/// How long the mirror may take to stop at SIGTERM before it is killed.
const MIRROR_STOP: Duration = Duration::from_secs(5);

/// The flags of a tool that can read a remote robot.
#[derive(Debug, Clone, clap::Args)]
pub struct RemoteArgs {
    /// Read a robot on another host through Zenoh instead of a local instance: ENDPOINT is
    /// its bridge's (or a Zenoh router's) endpoint, e.g. tcp/10.0.0.2:7447. Needs --robot.
    #[arg(long, value_name = "ENDPOINT", requires = "robot")]
    pub zenoh: Option<String>,
    /// The remote robot's name (its bridge's --robot).
    #[arg(long, value_name = "NAME", requires = "zenoh")]
    pub robot: Option<String>,
}

/// A private bridge receiving a remote robot's topics into a local instance.
pub struct Mirror {
    bridge: Managed,
    prefix: String,
}

impl Mirror {
    /// Starts the mirror of `topics` when `remote` asks for one, and points
    /// `ipc` at it; `None` (and `ipc` untouched) for a local read.
    pub fn start(remote: &RemoteArgs, topics: &[Topic], ipc: &mut IpcArgs) -> Result<Option<Self>> {
        let (Some(endpoint), Some(robot)) = (&remote.zenoh, &remote.robot) else {
            return Ok(None);
        };
        let program = crate::procs::binary(BRIDGE_BINARY)?;
        let instance = format!("remote-{}", std::process::id());
        let prefix = format!("dtz_{}_", std::process::id());
        let topics: Vec<&str> = topics.iter().map(|t| t.name()).collect();
        let args: Vec<String> = [
            "--instance",
            &instance,
            "--iox2-prefix",
            &prefix,
            "--robot",
            &format!("{robot}={instance}"),
            "--in",
            &topics.join(","),
            "--mode",
            "client",
            "--connect",
            endpoint,
            "--status-interval",
            "0",
        ]
        .map(String::from)
        .to_vec();
        // Every line of its stderr but the ready line is passed on.
        let sink: LineSink = Arc::new(|_, line: &str| {
            if !line.contains(BRIDGE_READY_LINE) {
                runtime::log_line!("{line}");
            }
        });
        let bridge = Managed::spawn_with_ready(
            BRIDGE_BINARY,
            &program,
            &args,
            sink,
            Some(BRIDGE_READY_LINE),
        )
        .context("Unable to start the bridge for --zenoh")?;
        let mut mirror = Self { bridge, prefix };
        if !mirror.bridge.wait_ready(MIRROR_READY)? {
            bail!(
                "Unable to read robot {robot} through Zenoh at {endpoint} since the bridge did not get ready within {MIRROR_READY:?} (its lines above say why)"
            );
        }
        *ipc = IpcArgs {
            instance,
            iox2_prefix: Some(mirror.prefix.clone()),
        };
        Ok(Some(mirror))
    }
}

impl Drop for Mirror {
    fn drop(&mut self) {
        let _ = self.bridge.stop(MIRROR_STOP);
        let _ = common::ipc::remove_shm_files(&self.prefix);
    }
}
