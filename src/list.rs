//! `deeptrack list`: the pipelines running on this machine and their
//! roles — the instances launchers registered ([`common::instances`]) and
//! those under iceoryx2's default prefix (processes started by hand).
//!
//! The roles are read from iceoryx2's own records: every node attached to
//! a service `deeptrack/<instance>/<topic>`, alive only (a killed process's
//! nodes stay listed as dead until someone cleans them up, and are left
//! out), grouped by process. A process started as `deeptrack __role NAME`
//! is shown as `NAME`.

use std::collections::{BTreeMap, BTreeSet};

use anyhow::{Context, Result};
use clap::Args;
use common::instances::{self, Registration};
use common::ipc::IpcConfig;
use iceoryx2::node::NodeView as _;
use iceoryx2::prelude::*;

use crate::procs::ROLE_FLAG;

/// Flags of `deeptrack list`.
#[derive(Debug, Clone, Args)]
pub struct ListArgs {
    /// The iceoryx2 prefix searched besides the registered instances'
    /// [default: iceoryx2's own].
    #[arg(long, env = "DEEPTRACK_IOX2_PREFIX")]
    pub iox2_prefix: Option<String>,
}

/// One live process attached to an instance's services.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub struct RoleProcess {
    /// The role (`filter_process`, …) or executable name.
    pub role: String,
    pub pid: i32,
    /// Its iceoryx2 nodes' names.
    pub nodes: BTreeSet<String>,
}

/// What a process runs as: `NAME` of `deeptrack __role NAME`, the
/// subcommand of the launcher (`deeptrack demo`), else its executable.
fn role_of(pid: i32, executable: &str) -> String {
    let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
    let mut args = cmdline
        .split(|&b| b == 0)
        .skip(1)
        .map(String::from_utf8_lossy);
    match (args.next(), args.next()) {
        (Some(flag), Some(role)) if flag == ROLE_FLAG => role.into_owned(),
        (Some(command), _) if executable == "deeptrack" && !command.starts_with('-') => {
            format!("{executable} {command}")
        }
        _ => executable.to_string(),
    }
}

/// The live processes on each instance's services under `prefix`, by
/// instance name.
pub fn instances_under(prefix: Option<&str>) -> Result<BTreeMap<String, Vec<RoleProcess>>> {
    let cfg = IpcConfig {
        instance: "list".into(),
        prefix: prefix.map(str::to_string),
    };
    let config = cfg.iceoryx_config()?;
    let mut found: BTreeMap<String, BTreeMap<i32, RoleProcess>> = BTreeMap::new();
    ipc::Service::list(&config, |service| {
        let name = service.static_details.name().to_string();
        let Some(instance) = name
            .strip_prefix("deeptrack/")
            .and_then(|rest| rest.rsplit_once('/'))
            .map(|(instance, _topic)| instance.to_string())
        else {
            return CallbackProgression::Continue;
        };
        let processes = found.entry(instance).or_default();
        for node in service.dynamic_details.iter().flat_map(|d| &d.nodes) {
            let NodeState::Alive(view) = node else {
                continue;
            };
            let Some(details) = view.details() else {
                continue;
            };
            let pid = details.process_id().value();
            processes
                .entry(pid)
                .or_insert_with(|| RoleProcess {
                    role: role_of(pid, &details.executable().to_string()),
                    pid,
                    nodes: BTreeSet::new(),
                })
                .nodes
                .insert(details.name().to_string());
        }
        CallbackProgression::Continue
    })
    .with_context(|| {
        format!(
            "Unable to list the services under the iceoryx2 prefix {}",
            prefix.unwrap_or("(default)")
        )
    })?;
    Ok(found
        .into_iter()
        .map(|(instance, processes)| (instance, processes.into_values().collect()))
        .filter(|(_, processes): &(String, Vec<RoleProcess>)| !processes.is_empty())
        .collect())
}

/// The lines `deeptrack list` prints for one instance.
fn describe(
    instance: &str,
    registration: Option<&Registration>,
    processes: &[RoleProcess],
    out: &mut Vec<String>,
) {
    out.push(match registration {
        Some(r) => format!(
            "{instance}  (launcher pid {}, iceoryx2 prefix {})",
            r.pid, r.prefix
        ),
        None => instance.to_string(),
    });
    if processes.is_empty() {
        out.push("  no role running yet".into());
    }
    for p in processes {
        let nodes: Vec<&str> = p.nodes.iter().map(String::as_str).collect();
        out.push(format!(
            "  {}  pid {}  nodes {}",
            p.role,
            p.pid,
            nodes.join(" ")
        ));
    }
}

/// Every running instance's lines: registered ones first (with their
/// launcher), then those found under `prefix`.
pub fn lines(prefix: Option<&str>) -> Result<Vec<String>> {
    let mut out = Vec::new();
    let registered = instances::running();
    for r in &registered {
        let mut under = instances_under(Some(&r.prefix))?;
        let processes = under.remove(&r.instance).unwrap_or_default();
        describe(&r.instance, Some(r), &processes, &mut out);
    }
    let private: BTreeSet<&str> = registered.iter().map(|r| r.prefix.as_str()).collect();
    if prefix.is_none_or(|p| !private.contains(p)) {
        for (instance, processes) in instances_under(prefix)? {
            describe(&instance, None, &processes, &mut out);
        }
    }
    Ok(out)
}

/// `deeptrack list`.
pub fn run(args: ListArgs) -> Result<()> {
    let lines = lines(args.iox2_prefix.as_deref())?;
    if lines.is_empty() {
        runtime::log_line!("deeptrack list: no pipeline is running");
    }
    for line in lines {
        runtime::out_line!("{line}")?;
    }
    Ok(())
}
