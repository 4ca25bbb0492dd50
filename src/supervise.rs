//! Keeping the pipeline's roles running: the launcher's supervision policy.
//!
//! A perception process is judged by whether it answers, not by whether it
//! is alive, and the pipeline is judged by its filter:
//!
//! * **The filter is watched on its answers.** The supervisor subscribes to
//!   the instance's `scan` and `occupancy` topics itself (just another
//!   subscriber, off the filter's real-time path: the topics overflow
//!   safely, so a slow watcher never holds the filter up) and reads only an
//!   answer's `seq` (of a scan, only that it came). Scans arriving while
//!   no answer comes for the answer timeout (`deeptrack demo
//!   --answer-timeout`) means the filter is frozen (a spinning step thread
//!   ignores SIGTERM): it is killed with SIGKILL and restarted. Only a
//!   ready filter is judged.
//! * **Any role that ends is restarted** with a backoff that doubles from
//!   [`RestartPolicy::first_backoff`], at most
//!   [`RestartPolicy::max_restarts`] times in a row; a role that then stays
//!   up for [`RestartPolicy::stable_after`] has its count forgiven, so a
//!   rare crash never adds up to giving up.
//! * Giving up on an **optional** role (the trainer) is reported, not
//!   failed: the filter keeps its last weights. Giving up on a **required**
//!   role (the scanner, the filter) is the one error, naming the role, how
//!   it ended and its last line.
//! * **Health** comes from the roles' own `status` messages (the
//!   supervisor subscribes to the instance's `status` topic too): its
//!   periodic line says each role's state, rate, misses, rejected scans and
//!   weights version as the role reports them, and a role that has gone
//!   silent.
//! * Roles start in order, each once every role before it has been ready
//!   once (the filter subscribes before the first scan); a restart waits
//!   for nobody, the others keep running.

use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use common::ipc::IpcConfig;
use common::msg::{OccupancyMsg, Role as RoleName, ScanMsg, StatusMsg};
use iceoryx2::node::Node;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::ipc;

use crate::procs::{LineSink, Managed, Program, describe_exit};

/// Where the supervisor's own report lines go (the launcher prefixes them).
pub type Say = Arc<dyn Fn(&str) + Send + Sync>;

/// How a role that ended is restarted.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RestartPolicy {
    /// Restarts in a row after which a role is given up.
    pub max_restarts: u32,
    /// Delay before the first restart in a row; each further one doubles it.
    pub first_backoff: Duration,
    /// The longest delay between two restarts.
    pub max_backoff: Duration,
    /// A role up (and ready) this long has its restarts in a row forgiven.
    pub stable_after: Duration,
    /// A role that has not written its ready line this long after starting
    /// counts as failed to start.
    pub start_timeout: Duration,
}

impl RestartPolicy {
    /// The delay before restart number `restart` in a row (1-based):
    /// [`Self::first_backoff`] doubled per earlier restart, capped at
    /// [`Self::max_backoff`].
    pub fn backoff(&self, restart: u32) -> Duration {
        let doublings = restart.saturating_sub(1).min(30);
        self.first_backoff
            .saturating_mul(1 << doublings)
            .min(self.max_backoff)
    }
}

/// What the supervisor sees of the filter's answers: the scans on the
/// instance's `scan` topic and the answers on its `occupancy` topic.
pub struct AnswerWatch {
    _node: Node<ipc::Service>,
    scan: Subscriber<ipc::Service, ScanMsg, ()>,
    occupancy: Subscriber<ipc::Service, OccupancyMsg, ()>,
    status: Subscriber<ipc::Service, StatusMsg, ()>,
    /// The latest `status` of each role, and when it arrived.
    health: std::collections::BTreeMap<u32, (Instant, StatusMsg)>,
    /// Scans and answers seen since the last [`AnswerWatch::take_window`].
    window: (u64, u64),
    last_answer: Option<(Instant, u64)>,
    /// When the first scan after the last answer arrived.
    unanswered_since: Option<Instant>,
    /// Scans seen since the last answer.
    unanswered: u64,
}

impl AnswerWatch {
    /// Subscribes to `ipc`'s `scan` and `occupancy` topics.
    pub fn open(ipc: &IpcConfig) -> Result<Self> {
        let node = ipc.node("deeptrack_supervisor")?;
        Ok(Self {
            scan: ipc.subscriber::<ScanMsg>(&node)?,
            occupancy: ipc.subscriber::<OccupancyMsg>(&node)?,
            status: ipc.subscriber::<StatusMsg>(&node)?,
            health: std::collections::BTreeMap::new(),
            _node: node,
            window: (0, 0),
            last_answer: None,
            unanswered_since: None,
            unanswered: 0,
        })
    }

    /// Takes in everything that arrived since the last call. Scans are
    /// drained before answers, so a scan answered in between is never
    /// counted as waiting.
    pub fn poll(&mut self, now: Instant) -> Result<()> {
        while let Some(scan) = self.scan.receive().context("Unable to receive a scan")? {
            drop(scan);
            self.window.0 += 1;
            self.unanswered += 1;
            self.unanswered_since.get_or_insert(now);
        }
        while let Some(answer) = self
            .occupancy
            .receive()
            .context("Unable to receive an occupancy answer")?
        {
            self.window.1 += 1;
            self.last_answer = Some((now, answer.seq));
            self.unanswered = 0;
            self.unanswered_since = None;
        }
        while let Some(status) = self
            .status
            .receive()
            .context("Unable to receive a status")?
        {
            self.health.insert(status.role, (now, *status));
        }
        Ok(())
    }

    /// Each role's health as its latest `status` says, for the status line.
    pub fn health(&self, now: Instant) -> String {
        health_line(
            self.health
                .values()
                .map(|(at, s)| (now.saturating_duration_since(*at), s)),
        )
    }

    /// Forgets the scans waiting for an answer (a new filter answers only
    /// the scans that come after it is ready).
    pub fn forget_waiting(&mut self) {
        self.unanswered = 0;
        self.unanswered_since = None;
    }

    /// How many scans have waited, and for how long the oldest has, since
    /// the last answer.
    pub fn waiting(&self, now: Instant) -> Option<(u64, Duration)> {
        self.unanswered_since
            .map(|t| (self.unanswered, now.saturating_duration_since(t)))
    }

    /// `(scans, answers)` since the previous call.
    pub fn take_window(&mut self) -> (u64, u64) {
        std::mem::take(&mut self.window)
    }

    /// When the last answer came and the seq it answered.
    pub fn last_answer(&self) -> Option<(Instant, u64)> {
        self.last_answer
    }
}

/// A role whose latest status is older than this has gone silent (roles
/// publish about once a second).
const SILENT_AFTER: Duration = Duration::from_secs(3);

/// "filter running 20.0 Hz, misses 0, rejected 0, flagged stamps 0, weights
/// v3; sim running 20.0 Hz; trainer silent for 4.2 s": one entry per role,
/// from its latest status and how old that is.
fn health_line<'a>(latest: impl Iterator<Item = (Duration, &'a StatusMsg)>) -> String {
    let entries: Vec<String> = latest
        .map(|(age, s)| {
            let role = s.role().map_or("unknown role", RoleName::name);
            if age > SILENT_AFTER {
                return format!("{role} silent for {:.1} s", age.as_secs_f64());
            }
            let state = s.state().map_or("unknown", |st| st.name());
            match s.role() {
                Some(RoleName::Filter) => format!(
                    "{role} {state} {:.1} Hz, misses {}, rejected {}, flagged stamps {}, weights v{}",
                    s.rate_hz,
                    s.misses,
                    s.rejected(),
                    s.stamps_flagged,
                    s.weights_version
                ),
                Some(RoleName::Trainer) => format!(
                    "{role} {state} {:.1} it/s, weights v{}",
                    s.rate_hz, s.weights_version
                ),
                _ => format!("{role} {state} {:.1} Hz", s.rate_hz),
            }
        })
        .collect();
    if entries.is_empty() {
        "no status yet".into()
    } else {
        entries.join("; ")
    }
}

/// One role of the pipeline, as the launcher starts it.
#[derive(Debug, Clone)]
pub struct RoleSpec {
    /// What the reports call it (the binary's name for the pipeline's roles).
    pub name: &'static str,
    /// How to start it ([`crate::procs::binary`] for the pipeline's roles).
    pub program: Program,
    pub args: Vec<String>,
    /// A stderr line that says the role is ready.
    pub ready: Option<&'static str>,
    /// Whether the pipeline runs on without it once it is given up.
    pub optional: bool,
    /// Whether its liveness is the [`AnswerWatch`]'s answers (the filter).
    pub answers: bool,
}

enum State {
    /// Waiting for the roles before it to be ready.
    NotStarted,
    Running {
        child: Managed,
        ready_at: Option<Instant>,
        started: Instant,
    },
    /// Ended; restarts at `at`.
    Backoff {
        at: Instant,
    },
    GivenUp,
}

struct Role {
    spec: RoleSpec,
    state: State,
    /// Whether it has been ready once (the roles after it may start).
    was_ready: bool,
    in_a_row: u32,
    restarts: u32,
}

/// The roles of one pipeline and the policy that keeps them running; call
/// [`Supervisor::tick`] often (every 50 ms or so), then
/// [`Supervisor::stop`].
pub struct Supervisor {
    roles: Vec<Role>,
    policy: RestartPolicy,
    answer_timeout: Duration,
    watch: AnswerWatch,
    sink: LineSink,
    say: Say,
    status_every: Duration,
    last_status: Instant,
}

impl Supervisor {
    /// Supervises `roles` (started in this order) of the pipeline `ipc`:
    /// their stderr lines go to `sink`, the supervisor's reports to `say`
    /// (a status line every `status_every`). Starts nothing yet.
    pub fn new(
        ipc: &IpcConfig,
        roles: Vec<RoleSpec>,
        policy: RestartPolicy,
        answer_timeout: Duration,
        sink: LineSink,
        say: Say,
        status_every: Duration,
    ) -> Result<Self> {
        let watch = AnswerWatch::open(ipc).context("Unable to watch the filter's answers")?;
        Ok(Self {
            roles: roles
                .into_iter()
                .map(|spec| Role {
                    spec,
                    state: State::NotStarted,
                    was_ready: false,
                    in_a_row: 0,
                    restarts: 0,
                })
                .collect(),
            policy,
            answer_timeout,
            watch,
            sink,
            say,
            status_every,
            last_status: Instant::now(),
        })
    }

    /// One look at the pipeline at `now`: starts what is due, restarts what
    /// ended or froze. An error only when a required role is given up.
    pub fn tick(&mut self, now: Instant) -> Result<()> {
        self.watch.poll(now)?;
        for i in 0..self.roles.len() {
            let earlier_ready = self.roles[..i]
                .iter()
                .all(|r| r.was_ready || matches!(r.state, State::GivenUp));
            let due = match &self.roles[i].state {
                State::NotStarted => earlier_ready,
                State::Backoff { at } => now >= *at,
                State::Running { .. } | State::GivenUp => false,
            };
            if due {
                self.start(i, now)?;
            }
            if let Some(how) = self.check_running(i, now)? {
                self.failed(i, &how, now)?;
            }
        }
        if now.duration_since(self.last_status) >= self.status_every {
            self.status(now);
        }
        Ok(())
    }

    fn start(&mut self, i: usize, now: Instant) -> Result<()> {
        let spec = &self.roles[i].spec;
        let spawned = Managed::spawn_with_ready(
            spec.name,
            &spec.program,
            &spec.args,
            Arc::clone(&self.sink),
            spec.ready,
        );
        match spawned {
            Ok(child) => {
                (self.say)(&format!("started {} (pid {})", spec.name, child.pid()));
                self.roles[i].state = State::Running {
                    child,
                    ready_at: None,
                    started: now,
                };
                Ok(())
            }
            Err(e) => {
                let how = format!("could not be started: {}", runtime::report::one_line(&*e));
                self.failed(i, &how, now)
            }
        }
    }

    /// How a running role failed, if it did: it ended, never got ready, or
    /// (the filter) stopped answering.
    fn check_running(&mut self, i: usize, now: Instant) -> Result<Option<String>> {
        let role = &mut self.roles[i];
        let State::Running {
            child,
            ready_at,
            started,
        } = &mut role.state
        else {
            return Ok(None);
        };
        if let Some(status) = child.try_exit()? {
            return Ok(Some(describe_exit(status)));
        }
        let Some(ready) = *ready_at else {
            if role.spec.ready.is_none() || child.ready() {
                *ready_at = Some(now);
                role.was_ready = true;
                if role.spec.answers {
                    self.watch.forget_waiting();
                }
            } else if now.duration_since(*started) >= self.policy.start_timeout {
                child.signal(libc::SIGKILL)?;
                return Ok(Some(format!(
                    "was not ready within {:.0} s and was killed (SIGKILL)",
                    self.policy.start_timeout.as_secs_f64()
                )));
            }
            return Ok(None);
        };
        if role.in_a_row > 0 && now.duration_since(ready) >= self.policy.stable_after {
            role.in_a_row = 0;
        }
        if role.spec.answers
            && let Some((scans, waited)) = self.watch.waiting(now)
            && waited >= self.answer_timeout
        {
            child.signal(libc::SIGKILL)?;
            return Ok(Some(format!(
                "was frozen ({scans} scans went unanswered for {:.1} s) and was killed (SIGKILL)",
                waited.as_secs_f64()
            )));
        }
        Ok(None)
    }

    /// Role `i` ended `how`: schedules its restart, or gives it up.
    fn failed(&mut self, i: usize, how: &str, now: Instant) -> Result<()> {
        let role = &mut self.roles[i];
        let who = match std::mem::replace(&mut role.state, State::GivenUp) {
            State::Running { mut child, .. } => {
                // Reaps it (it has exited or was sent SIGKILL).
                child.stop(Duration::from_secs(5))?;
                format!(
                    "{} (pid {}) {how}; its last line was: {}",
                    role.spec.name,
                    child.pid(),
                    child.last_line()
                )
            }
            _ => format!("{} {how}", role.spec.name),
        };
        role.in_a_row += 1;
        let max = self.policy.max_restarts;
        if role.in_a_row > max {
            if role.spec.optional {
                (self.say)(&format!(
                    "{who}; giving it up after {max} restarts in a row; the pipeline runs on without it"
                ));
                return Ok(());
            }
            bail!(
                "Unable to keep the pipeline running since {} failed {} times in a row (--max-restarts {max}); the last time, {who}",
                role.spec.name,
                role.in_a_row
            );
        }
        role.restarts += 1;
        let delay = self.policy.backoff(role.in_a_row);
        (self.say)(&format!(
            "{who}; restarting it in {delay:?} (restart {} of at most {max} in a row)",
            role.in_a_row
        ));
        role.state = State::Backoff { at: now + delay };
        Ok(())
    }

    /// The supervisor's status line: answers per scan over the last period,
    /// the age of the last answer, each role's restarts.
    fn status(&mut self, now: Instant) {
        let health = self.watch.health(now);
        let period = now.duration_since(self.last_status);
        self.last_status = now;
        let (scans, answers) = self.watch.take_window();
        let last = match self.watch.last_answer() {
            Some((at, seq)) => format!(
                "last answer (seq {seq}) {:.2} s ago",
                now.duration_since(at).as_secs_f64()
            ),
            None => "no answer yet".into(),
        };
        let restarts: Vec<String> = self
            .roles
            .iter()
            .map(|r| {
                let state = match r.state {
                    State::GivenUp => " (given up)",
                    State::Backoff { .. } => " (restarting)",
                    _ => "",
                };
                format!("{} {}{state}", r.spec.name, r.restarts)
            })
            .collect();
        (self.say)(&format!(
            "answers {answers} of {scans} scans in the last {:.1} s; {last}; restarts: {}; health: {health}",
            period.as_secs_f64(),
            restarts.join(", ")
        ));
    }

    /// Stops every running role, the last started first (the scanner, so
    /// nobody waits for data), reporting how each ended and its summary.
    pub fn stop(&mut self) {
        for role in self.roles.iter_mut().rev() {
            let State::Running { child, .. } = &mut role.state else {
                continue;
            };
            match child.stop(Duration::from_secs(5)) {
                Ok(status) => (self.say)(&format!("{} {}", child.name, describe_exit(status))),
                Err(e) => (self.say)(&runtime::report::one_line(&*e)),
            }
            let summary = child.stdout();
            if !summary.trim().is_empty() {
                (self.say)(&format!("{} summary: {}", child.name, summary.trim()));
            }
            role.state = State::NotStarted;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Mutex;

    #[test]
    fn the_health_line_says_what_each_role_reports_and_who_went_silent() {
        use common::msg::{RoleState, SCAN_REJECTION_REASONS};
        let filter = StatusMsg {
            role: RoleName::Filter as u32,
            state: RoleState::Running as u32,
            rate_hz: 20.0,
            misses: 2,
            rejections: std::array::from_fn(|i| if i < 2 { 3 } else { 0 }),
            stamps_flagged: 1,
            weights_version: 7,
            ..StatusMsg::default()
        };
        // Checked at compile time: the fixture above fills two reasons.
        const { assert!(SCAN_REJECTION_REASONS >= 2) };
        let trainer = StatusMsg {
            role: RoleName::Trainer as u32,
            state: RoleState::Waiting as u32,
            rate_hz: 1.5,
            weights_version: 7,
            ..StatusMsg::default()
        };
        let sim = StatusMsg {
            role: RoleName::Sim as u32,
            state: RoleState::Running as u32,
            rate_hz: 20.0,
            ..StatusMsg::default()
        };
        let fresh = Duration::from_millis(500);
        let line = health_line(
            [
                (fresh, &filter),
                (fresh, &trainer),
                (Duration::from_millis(4200), &sim),
            ]
            .into_iter(),
        );
        assert_eq!(
            line,
            "filter running 20.0 Hz, misses 2, rejected 6, flagged stamps 1, weights v7; \
             trainer waiting 1.5 it/s, weights v7; sim silent for 4.2 s"
        );
        assert_eq!(health_line(std::iter::empty()), "no status yet");
    }

    fn policy() -> RestartPolicy {
        RestartPolicy {
            max_restarts: 2,
            first_backoff: Duration::from_millis(1),
            max_backoff: Duration::from_millis(4),
            stable_after: Duration::from_secs(30),
            start_timeout: Duration::from_secs(30),
        }
    }

    fn sh(name: &'static str, script: &str, optional: bool) -> RoleSpec {
        RoleSpec {
            name,
            program: Program::at("/bin/sh"),
            args: vec!["-c".into(), script.into()],
            ready: None,
            optional,
            answers: false,
        }
    }

    /// Ticks a supervisor of `roles` until `done` holds for its report
    /// lines or a tick fails; returns the lines and that error.
    fn supervise(
        tag: &str,
        roles: Vec<RoleSpec>,
        done: impl Fn(&[String]) -> bool,
    ) -> (Vec<String>, Option<anyhow::Error>) {
        let unique = format!("{tag}_{}", std::process::id());
        let ipc = IpcConfig {
            instance: unique.clone(),
            prefix: Some(format!("dtu_{unique}_")),
        };
        let lines = Arc::new(Mutex::new(Vec::new()));
        let say: Say = {
            let lines = Arc::clone(&lines);
            Arc::new(move |l: &str| lines.lock().unwrap().push(l.to_string()))
        };
        let quiet: LineSink = Arc::new(|_, _| {});
        let mut s = Supervisor::new(
            &ipc,
            roles,
            policy(),
            Duration::from_secs(2),
            quiet,
            say,
            Duration::from_secs(3600),
        )
        .unwrap();
        let deadline = Instant::now() + Duration::from_secs(30);
        let error = loop {
            if let Err(e) = s.tick(Instant::now()) {
                break Some(e);
            }
            if done(&lines.lock().unwrap()) {
                break None;
            }
            assert!(Instant::now() < deadline, "{:#?}", lines.lock().unwrap());
            std::thread::sleep(Duration::from_millis(1));
        };
        s.stop();
        drop(s);
        common::ipc::remove_shm_files(ipc.prefix.as_deref().unwrap()).unwrap();
        let lines = lines.lock().unwrap().clone();
        (lines, error)
    }

    fn starts(lines: &[String], name: &str) -> usize {
        let start = format!("started {name} (pid ");
        lines.iter().filter(|l| l.starts_with(&start)).count()
    }

    #[test]
    fn an_optional_role_that_keeps_failing_is_given_up_and_the_rest_runs_on() {
        let (lines, error) = supervise(
            "sup_optional",
            vec![
                sh("steady", "exec sleep 60", false),
                sh("flaky", "echo no data >&2; exit 4", true),
            ],
            |lines| lines.iter().any(|l| l.contains("giving it up")),
        );
        assert!(error.is_none(), "{error:?}");
        assert_eq!(starts(&lines, "steady"), 1, "{lines:#?}");
        assert_eq!(starts(&lines, "flaky"), 3, "{lines:#?}");
        let restarts: Vec<&String> = lines.iter().filter(|l| l.contains("restarting")).collect();
        assert_eq!(restarts.len(), 2, "{lines:#?}");
        assert!(
            restarts[1].contains("exited with code 4; its last line was: no data")
                && restarts[1].contains("restarting it in 2ms (restart 2 of at most 2"),
            "{restarts:?}"
        );
        // Stopped at the end, by SIGTERM.
        assert!(
            lines
                .iter()
                .any(|l| l == "steady killed by signal 15 (SIGTERM)"),
            "{lines:#?}"
        );
    }

    #[test]
    fn a_required_role_that_keeps_failing_is_the_error_naming_it() {
        let (lines, error) = supervise(
            "sup_required",
            vec![sh("scanner", "echo no device >&2; exit 3", false)],
            |_| false,
        );
        let error = error.expect("gives up").to_string();
        assert_eq!(starts(&lines, "scanner"), 3, "{lines:#?}");
        assert!(
            error.starts_with(
                "Unable to keep the pipeline running since scanner failed 3 times in a row (--max-restarts 2); the last time, scanner (pid "
            ) && error.ends_with("exited with code 3; its last line was: no device"),
            "{error}"
        );
    }

    #[test]
    fn the_backoff_doubles_up_to_its_cap() {
        let p = RestartPolicy {
            max_restarts: 5,
            first_backoff: Duration::from_millis(500),
            max_backoff: Duration::from_secs(3),
            stable_after: Duration::from_secs(30),
            start_timeout: Duration::from_secs(30),
        };
        let ms: Vec<u128> = (1..=5).map(|r| p.backoff(r).as_millis()).collect();
        assert_eq!(ms, [500, 1000, 2000, 3000, 3000]);
        assert_eq!(p.backoff(u32::MAX), Duration::from_secs(3));
    }
}
