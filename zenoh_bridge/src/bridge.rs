//! The bridge's threads and its life:
//!
//! * **out** (its own thread and iceoryx2 node): sleeps on a WaitSet of the
//!   out topics' event listeners (bounded at 100 ms), drains every
//!   [`Outlet`] at each wake-up.
//! * **main**: Zenoh's callbacks queue inbound samples and writer-token
//!   changes in the [`Inbox`]; the main thread delivers them through the
//!   [`Inlet`]s, answers nothing itself (late readers' queries are answered
//!   by a Zenoh callback from the newest sample kept), publishes each
//!   robot's `status` about once a second (role `bridge`), and prints a
//!   status line every `--status-interval`.
//!
//! Writers are watched through liveliness tokens
//! ([`crate::session::writer_token`]): a bridge that finds another live
//! writer of one of its out keys at start refuses to run (two robots given
//! one name); one that appears later is counted as a duplicate on both
//! sides. On an inbound key, a writer going away is a lost link, and a new
//! writer after it a restarted peer; when a writer of a topic with a
//! history appears, the bridge asks it for its newest sample, so a filter
//! behind a restarted link still gets the fleet's latest snapshot.
//!
//! At the end (SIGINT/SIGTERM, `--seconds`) one JSON summary goes to stdout.

use std::sync::atomic::Ordering::Relaxed;
use std::sync::mpsc;
use std::sync::{Arc, Mutex, PoisonError};
use std::thread;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use common::ipc::{IpcConfig, Topic};
use common::msg::{Role, RoleState, StatusMsg};
use common::status::StatusPublisher;
use iceoryx2::identifiers::UniquePublisherId;
use iceoryx2::prelude::*;
use runtime::shutdown::Shutdown;
use serde::Serialize;
use zenoh::Wait as _;
use zenoh::sample::SampleKind;

use crate::cli::{BridgeArgs, Plan};
use crate::inbox::{Event, Inbox};
use crate::routes::{
    self, Direction, Inlet, Latest, Outlet, OutletSetup, Route, RouteCounters, RouteReport,
};
use crate::session;

/// Printed once every Zenoh and iceoryx2 port exists.
pub const READY_LINE: &str = "bridge: ready";
/// Every wait's bound: how late a stop is noticed.
const WAKE_BOUND: Duration = Duration::from_millis(100);
/// How long the start-up check for another writer of an out key waits for answers.
const WRITER_QUERY_TIMEOUT: Duration = Duration::from_millis(500);

/// What the bridge did, as its summary JSON reports it.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub run_id: String,
    pub seconds: f64,
    pub routes: Vec<RouteReport>,
}

/// Runs the bridge until SIGINT/SIGTERM or `--seconds`; prints the summary.
pub fn run(args: &BridgeArgs, plan: Plan) -> Result<()> {
    let shutdown = Shutdown::install().context("Unable to install the signal handlers")?;
    let summary = bridge(args, plan, &shutdown)?;
    let json = serde_json::to_string(&summary).context("Unable to write the summary as JSON")?;
    runtime::log::result_line(format_args!("{json}"));
    runtime::log_line!("bridge: stopped: {json}");
    Ok(())
}

/// Every route of `plan`: out routes first, then in routes, robot by robot.
fn routes_of(plan: &Plan) -> Vec<Arc<Route>> {
    let mut routes = Vec::new();
    let mut add = |robot: usize, topic, direction, key_robot: &str| {
        routes.push(Arc::new(Route {
            robot,
            robot_name: plan.robots[robot].name.clone(),
            topic,
            direction,
            key: session::data_key(key_robot, topic),
            key_robot: key_robot.into(),
            counters: RouteCounters::default(),
        }));
    };
    for (i, robot) in plan.robots.iter().enumerate() {
        for topic in &plan.out {
            add(i, *topic, Direction::Out, &robot.name);
        }
    }
    for (i, robot) in plan.robots.iter().enumerate() {
        for r in &plan.inbound {
            add(
                i,
                r.topic,
                Direction::In,
                r.from.as_deref().unwrap_or(&robot.name),
            );
        }
    }
    routes
}

/// Runs the bridge of `plan` until `shutdown` or `--seconds`.
pub fn bridge(args: &BridgeArgs, plan: Plan, shutdown: &Shutdown) -> Result<Summary> {
    let started = Instant::now();
    let run_id = runtime::run::run_id();
    let zenoh = session::open(args)?;
    let routes = routes_of(&plan);
    let outs: Vec<Arc<Route>> = routes
        .iter()
        .filter(|r| r.direction == Direction::Out)
        .cloned()
        .collect();
    let ins: Vec<Arc<Route>> = routes
        .iter()
        .filter(|r| r.direction == Direction::In)
        .cloned()
        .collect();

    refuse_other_writers(&zenoh, &outs, run_id)?;
    let _tokens = outs
        .iter()
        .map(|r| {
            zenoh
                .liveliness()
                .declare_token(session::writer_token(&r.key_robot, r.topic, run_id))
                .wait()
                .map_err(|e| anyhow::anyhow!("{e}"))
                .with_context(|| format!("Unable to declare the writer token of {}", r.key))
        })
        .collect::<Result<Vec<_>>>()?;

    // Inbound: local publishers on this thread, Zenoh subscribers feeding the inbox.
    let first = &plan.robots[0].ipc;
    let node = first.node("bridge_in")?;
    let mut inlets: Vec<Box<dyn Inlet>> = ins
        .iter()
        .map(|r| routes::inlet(&plan.robots[r.robot].ipc, &node, r.clone()))
        .collect::<Result<_>>()?;
    let own: Vec<UniquePublisherId> = inlets.iter().map(|i| i.publisher_id()).collect();
    let inbox = Inbox::new(
        ins.iter()
            .map(|r| (routes::inbound_queue(r.topic), r.clone()))
            .collect(),
    );
    let _subscribers = ins
        .iter()
        .enumerate()
        .map(|(i, r)| {
            let inbox = inbox.clone();
            zenoh
                .declare_subscriber(r.key.clone())
                .callback(move |sample| {
                    inbox.push_sample(i, sample.payload().to_bytes().into_owned())
                })
                .wait()
                .map_err(|e| anyhow::anyhow!("{e}"))
                .with_context(|| format!("Unable to subscribe to {}", r.key))
        })
        .collect::<Result<Vec<_>>>()?;
    // Writer tokens of every key this bridge reads or writes (one watch per key).
    let mut watched: Vec<(String, Topic)> = Vec::new();
    for r in &routes {
        if !watched
            .iter()
            .any(|(k, t)| *k == r.key_robot && *t == r.topic)
        {
            watched.push((r.key_robot.clone(), r.topic));
        }
    }
    let _watches = watched
        .iter()
        .map(|(robot, topic)| {
            let inbox = inbox.clone();
            zenoh
                .liveliness()
                .declare_subscriber(session::writer_tokens(robot, *topic))
                .history(true)
                .callback(move |sample| {
                    inbox.push_writer(
                        sample.key_expr().as_str().into(),
                        sample.kind() == SampleKind::Put,
                    )
                })
                .wait()
                .map_err(|e| anyhow::anyhow!("{e}"))
                .with_context(|| {
                    format!("Unable to watch the writers of deeptrack/{robot}/{topic}")
                })
        })
        .collect::<Result<Vec<_>>>()?;

    // Late readers of topics with a history get the newest sample sent.
    let latest: Vec<Option<Latest>> = outs
        .iter()
        .map(|r| routes::has_history(r.topic).then(|| Arc::new(Mutex::new(None))))
        .collect();
    let _queryables = outs
        .iter()
        .zip(&latest)
        .filter_map(|(r, l)| l.clone().map(|l| (r, l)))
        .map(|(r, latest)| {
            zenoh
                .declare_queryable(r.key.clone())
                .callback(move |query| {
                    let newest = latest
                        .lock()
                        .unwrap_or_else(PoisonError::into_inner)
                        .clone();
                    if let Some(bytes) = newest {
                        let _ = query.reply(query.key_expr().clone(), bytes).wait();
                    }
                })
                .wait()
                .map_err(|e| anyhow::anyhow!("{e}"))
                .with_context(|| format!("Unable to declare the history queryable of {}", r.key))
        })
        .collect::<Result<Vec<_>>>()?;

    // Outbound: its own thread, which says when its ports exist.
    let (ready_tx, ready_rx) = mpsc::channel();
    let out_thread = {
        let (plan, zenoh, outs, stop) =
            (plan.clone(), zenoh.clone(), outs.clone(), shutdown.clone());
        thread::Builder::new()
            .name("bridge_out".into())
            .spawn(move || out_loop(&plan, &zenoh, &outs, latest, own, &stop, ready_tx))
            .context("Unable to start the bridge's out thread")?
    };
    match ready_rx.recv() {
        Ok(Ok(())) => {}
        Ok(Err(e)) => {
            let _ = out_thread.join();
            return Err(e);
        }
        Err(_) => {
            bail!("Unable to start the bridge since its out thread ended before it was ready")
        }
    }
    let mut status: Vec<StatusPublisher> = plan
        .robots
        .iter()
        .map(|r| StatusPublisher::open(&r.ipc, &node, Role::Bridge))
        .collect::<Result<_, _>>()?;
    runtime::log_line!(
        "{READY_LINE}: robots {}; out {}; in {}; zenoh {} listen {:?} connect {:?}",
        plan.robots
            .iter()
            .map(|r| format!("{}={}", r.name, r.ipc.instance))
            .collect::<Vec<_>>()
            .join(","),
        list(
            &plan
                .out
                .iter()
                .map(|t| t.name().to_string())
                .collect::<Vec<_>>()
        ),
        list(
            &plan
                .inbound
                .iter()
                .map(|r| r.to_string())
                .collect::<Vec<_>>()
        ),
        args.mode.name(),
        args.listen,
        args.connect,
    );

    let end = args.seconds.map(|s| started + Duration::from_secs_f64(s));
    let line_every =
        (args.status_interval > 0.0).then(|| Duration::from_secs_f64(args.status_interval));
    let mut next_line = line_every.map(|e| started + e);
    let mut writers = WriterWatch::default();
    let result = loop {
        if shutdown.requested() || end.is_some_and(|e| Instant::now() >= e) {
            break Ok(());
        }
        if out_thread.is_finished() {
            break Err(anyhow::anyhow!("the bridge's out thread stopped"));
        }
        let mut failed = None;
        for event in inbox.take(WAKE_BOUND) {
            match event {
                Event::Sample { route, bytes } => {
                    if let Err(e) = inlets[route].deliver(&bytes) {
                        failed = Some(e);
                    }
                }
                Event::Writer { key, alive } => {
                    writers.changed(&key, alive, run_id, &routes, &zenoh, &inbox, &ins)
                }
            }
        }
        if let Some(e) = failed {
            break Err(e);
        }
        for (robot, publisher) in status.iter_mut().enumerate() {
            if publisher.due() {
                let _ = publisher.publish(robot_status(robot, &routes, publisher.last_total()));
            }
        }
        if let (Some(every), Some(due)) = (line_every, next_line)
            && Instant::now() >= due
        {
            runtime::log_line!("bridge: {}", status_line(&routes));
            next_line = Some(due + every);
        }
    };
    shutdown.request();
    let out = out_thread.join();
    result?;
    match out {
        Ok(r) => r?,
        Err(_) => bail!("Unable to stop the bridge cleanly since its out thread panicked"),
    }
    drop(_subscribers);
    let _ = zenoh.close().wait();
    Ok(Summary {
        run_id: format!("{run_id:016x}"),
        seconds: started.elapsed().as_secs_f64(),
        routes: routes.iter().map(|r| r.report()).collect(),
    })
}

fn list(items: &[String]) -> String {
    if items.is_empty() {
        "-".into()
    } else {
        items.join(",")
    }
}

/// Asks the network for writers of `outs`' keys other than this run, and
/// refuses to start if there is one.
fn refuse_other_writers(zenoh: &zenoh::Session, outs: &[Arc<Route>], run_id: u64) -> Result<()> {
    for r in outs {
        let replies = zenoh
            .liveliness()
            .get(session::writer_tokens(&r.key_robot, r.topic))
            .timeout(WRITER_QUERY_TIMEOUT)
            .wait()
            .map_err(|e| anyhow::anyhow!("{e}"))
            .with_context(|| format!("Unable to ask who writes {}", r.key))?;
        while let Ok(reply) = replies.recv() {
            let Ok(sample) = reply.result() else { continue };
            if let Some(other) =
                session::token_run_id(sample.key_expr().as_str(), &r.key_robot, r.topic)
                && other != run_id
            {
                bail!(
                    "Unable to bridge {} since another bridge (run {other:016x}) already writes it: give each robot its own --robot name",
                    r.key
                );
            }
        }
    }
    Ok(())
}

/// What the bridge knows of each watched key's writers.
#[derive(Debug, Default)]
struct WriterWatch {
    /// Per key: the writer run ids seen alive now, and whether any writer
    /// was ever seen (so the next one is a restart).
    keys: Vec<(String, Vec<u64>, bool)>,
}

impl WriterWatch {
    #[allow(clippy::too_many_arguments)]
    fn changed(
        &mut self,
        token: &str,
        alive: bool,
        run_id: u64,
        routes: &[Arc<Route>],
        zenoh: &zenoh::Session,
        inbox: &Arc<Inbox>,
        ins: &[Arc<Route>],
    ) {
        let Some((route, writer)) = routes
            .iter()
            .find_map(|r| session::token_run_id(token, &r.key_robot, r.topic).map(|w| (r, w)))
        else {
            return;
        };
        if writer == run_id {
            return;
        }
        let at = match self.keys.iter().position(|(k, _, _)| *k == route.key) {
            Some(i) => i,
            None => {
                self.keys.push((route.key.clone(), Vec::new(), false));
                self.keys.len() - 1
            }
        };
        let (_, live, seen) = &mut self.keys[at];
        let same_key = routes.iter().filter(|r| r.key == route.key);
        if alive {
            if live.contains(&writer) {
                return;
            }
            live.push(writer);
            let restart = std::mem::replace(seen, true);
            for r in same_key {
                match r.direction {
                    Direction::Out => {
                        r.counters.duplicate_writers.fetch_add(1, Relaxed);
                        runtime::log_line!(
                            "bridge: another bridge (run {writer:016x}) also writes {}: two robots share the name {}",
                            r.key,
                            r.key_robot
                        );
                    }
                    Direction::In => {
                        if restart {
                            r.counters.peer_restarts.fetch_add(1, Relaxed);
                        }
                        runtime::log_line!(
                            "bridge: {} {} (run {writer:016x})",
                            r.key,
                            if restart {
                                "has a new writer"
                            } else {
                                "has its writer"
                            }
                        );
                        if routes::has_history(r.topic) {
                            ask_newest(zenoh, inbox, ins, r);
                        }
                    }
                }
            }
        } else if let Some(i) = live.iter().position(|w| *w == writer) {
            live.swap_remove(i);
            for r in same_key.filter(|r| r.direction == Direction::In) {
                r.counters.links_lost.fetch_add(1, Relaxed);
                runtime::log_line!(
                    "bridge: lost the writer of {} (run {writer:016x}): its link dropped or it stopped",
                    r.key
                );
            }
        }
    }
}

/// Asks `route`'s key for its writer's newest sample (a topic with a
/// history); the answer is delivered like a live sample.
fn ask_newest(zenoh: &zenoh::Session, inbox: &Arc<Inbox>, ins: &[Arc<Route>], route: &Arc<Route>) {
    let Some(index) = ins.iter().position(|r| Arc::ptr_eq(r, route)) else {
        return;
    };
    let inbox = inbox.clone();
    let asked = zenoh
        .get(route.key.clone())
        .callback(move |reply| {
            if let Ok(sample) = reply.result() {
                inbox.push_sample(index, sample.payload().to_bytes().into_owned());
            }
        })
        .wait();
    if let Err(e) = asked {
        runtime::log_line!(
            "bridge: unable to ask {} for its newest sample: {e}",
            route.key
        );
    }
}

/// The out thread: builds its ports, says so on `ready`, then forwards
/// until `stop`.
fn out_loop(
    plan: &Plan,
    zenoh: &zenoh::Session,
    outs: &[Arc<Route>],
    latest: Vec<Option<Latest>>,
    own: Vec<UniquePublisherId>,
    stop: &Shutdown,
    ready: mpsc::Sender<Result<()>>,
) -> Result<()> {
    let setup = || -> Result<_> {
        let node = plan.robots[0].ipc.node("bridge_out")?;
        let mut outlets: Vec<Box<dyn Outlet>> = Vec::new();
        let mut listeners = Vec::new();
        for (route, latest) in outs.iter().zip(latest) {
            let ipc: &IpcConfig = &plan.robots[route.robot].ipc;
            outlets.push(routes::outlet(OutletSetup {
                ipc,
                node: &node,
                session: zenoh,
                route: route.clone(),
                own: own.clone(),
                latest,
            })?);
            listeners.push(ipc.listener(&node, route.topic)?);
        }
        let waitset = WaitSetBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .context("Unable to create the bridge's WaitSet")?;
        Ok((node, outlets, listeners, waitset))
    };
    let (_node, mut outlets, listeners, waitset) = match setup() {
        Ok(s) => s,
        Err(e) => {
            let _ = ready.send(Err(e));
            return Ok(());
        }
    };
    let _guards = listeners
        .iter()
        .map(|l| waitset.attach_notification(l))
        .collect::<Result<Vec<_>, _>>()
        .context("Unable to attach the out topics' listeners to the WaitSet")?;
    let _ = ready.send(Ok(()));
    while !stop.requested() {
        for outlet in &mut outlets {
            outlet.drain()?;
        }
        if listeners.is_empty() {
            thread::park_timeout(WAKE_BOUND);
            continue;
        }
        waitset
            .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, WAKE_BOUND)
            .context("Unable to wait for the out topics' events")?;
        for listener in &listeners {
            listener
                .try_wait(|_| {})
                .context("Unable to consume the out topics' events")?;
        }
    }
    Ok(())
}

/// Robot `robot`'s status: its routes' totals.
fn robot_status(robot: usize, routes: &[Arc<Route>], last_total: u64) -> StatusMsg {
    let mut s = StatusMsg::default();
    for r in routes.iter().filter(|r| r.robot == robot) {
        let c = &r.counters;
        s.total += c.forwarded.load(Relaxed);
        s.gaps += c.dropped.load(Relaxed) + c.lost.load(Relaxed);
        s.links_lost += c.links_lost.load(Relaxed);
        s.peer_restarts += c.peer_restarts.load(Relaxed);
        s.duplicate_writers += c.duplicate_writers.load(Relaxed);
        s.refused_samples += c.refused.load(Relaxed);
    }
    s.state = if s.total > last_total {
        RoleState::Running
    } else {
        RoleState::Waiting
    } as u32;
    s
}

/// One compact line of every route's counters.
fn status_line(routes: &[Arc<Route>]) -> String {
    routes
        .iter()
        .map(|r| {
            let c = r.report();
            let mut s = format!(
                "{} {} {}",
                r.key,
                match r.direction {
                    Direction::Out => "out",
                    Direction::In => "in",
                },
                c.forwarded
            );
            for (name, n) in [
                ("dropped", c.dropped),
                ("lost", c.lost),
                ("refused", c.refused),
                ("links_lost", c.links_lost),
                ("peer_restarts", c.peer_restarts),
                ("duplicate_writers", c.duplicate_writers),
            ] {
                if n > 0 {
                    s.push_str(&format!(" {name} {n}"));
                }
            }
            s
        })
        .collect::<Vec<_>>()
        .join("; ")
}
