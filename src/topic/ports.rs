//! `topic list` and `topic info`: the services of an instance and the
//! processes behind a topic's ports.

use std::collections::BTreeMap;

use anyhow::{Context, Result};
use common::ipc::{IpcConfig, PortOwner};
use iceoryx2::prelude::*;
use iceoryx2::service::static_config::messaging_pattern::MessagingPattern;

use super::header::Header;

/// The deeptrack services of `cfg.instance` (every instance with `all`):
/// service name → payload type. A topic's pub/sub and event services
/// share the name, so each topic is one entry; the type comes from the
/// pub/sub one.
fn services(cfg: &IpcConfig, all: bool) -> Result<BTreeMap<String, Option<String>>> {
    let icfg = cfg.iceoryx_config()?;
    let wanted = if all {
        "deeptrack/".to_string()
    } else {
        format!("deeptrack/{}/", cfg.instance)
    };
    let mut found = BTreeMap::<String, Option<String>>::new();
    ipc::Service::list(&icfg, |s| {
        let name = s.static_details.name().to_string();
        if name.starts_with(&wanted) {
            let payload = match s.static_details.messaging_pattern() {
                MessagingPattern::PublishSubscribe(c) => {
                    Some(c.message_type_details().payload.type_name().to_string())
                }
                _ => None,
            };
            let entry = found.entry(name).or_default();
            if payload.is_some() {
                *entry = payload;
            }
        }
        CallbackProgression::Continue
    })
    .context("Unable to list the iceoryx2 services")?;
    Ok(found)
}

pub(super) fn list(cfg: &IpcConfig, all: bool, types: bool) -> Result<()> {
    let found = services(cfg, all)?;
    if found.is_empty() {
        // On stderr: a script reading the names still reads none.
        if all {
            runtime::log_line!("no topics on any instance yet");
        } else {
            runtime::log_line!("no topics on instance {} yet", cfg.instance);
        }
    }
    for (name, payload) in found {
        match (types, payload) {
            (true, Some(t)) => runtime::out_line!("{name} [{t}]")?,
            (true, None) => runtime::out_line!("{name} [event only]")?,
            (false, _) => runtime::out_line!("{name}")?,
        }
    }
    Ok(())
}

pub(super) fn info<T: Header>(cfg: &IpcConfig) -> Result<()> {
    let node = cfg.node("deeptrack_topic")?;
    let ports = cfg.topic_ports::<T>(&node)?;
    let q = T::QOS;
    runtime::out_line!("topic: {}", cfg.service_path(T::TOPIC))?;
    runtime::out_line!("type: {}", ports.payload_type)?;
    runtime::out_line!(
        "payload: {} B per message (fixed-size samples)",
        size_of::<T>()
    )?;
    runtime::out_line!(
        "qos: buffer {}, history {}, max publishers {}, max subscribers {}, a full buffer drops its oldest sample",
        q.buffer,
        q.history,
        q.max_publishers,
        q.max_subscribers
    )?;
    for (what, owners) in [
        ("publishers", &ports.publishers),
        ("subscribers", &ports.subscribers),
    ] {
        runtime::out_line!("{what}: {}", owners.len())?;
        for owner in owners {
            runtime::out_line!("  {}", describe(owner))?;
        }
    }
    Ok(())
}

/// "pid 4242 (filter_process) node filter_step".
fn describe(owner: &PortOwner) -> String {
    match &owner.process {
        Some(p) => format!("{owner} node {}", p.node_name),
        None => owner.to_string(),
    }
}
