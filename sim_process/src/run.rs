//! The run: the publish loop, paced to absolute deadlines
//! ([`crate::pacer`]), its status and its summary.

use std::time::Instant;

use anyhow::{Context, Result};
use common::ipc::{IpcConfig, Topic};
use common::msg::{GridGeometry, Role, RoleState, SCAN_FLAG_RESET, ScanMsg, StatusMsg, TruthMsg};
use common::status::StatusPublisher;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::*;
use runtime::clock::now_ns;
use runtime::latency::LatencyHistogram;
use runtime::shutdown::Shutdown;
use simulator::Simulator;

use crate::cli::Plan;
use crate::pacer::Pacer;

/// The start of the stderr line `sim_process` prints once its publishers
/// are open, before the first scan: a test that must not miss scans waits
/// for it.
pub const READY_LINE: &str = "sim_process: publishing";

/// The seed of episode `episode` of a run started with `seed`: the seed
/// itself for episode 0 (so a one-episode run reproduces
/// `Simulator::new(config, seed)` exactly), a SplitMix64 mix after that.
pub fn episode_seed(seed: u64, episode: u64) -> u64 {
    if episode == 0 {
        return seed;
    }
    let mut z = seed.wrapping_add(episode.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Why the run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    /// `--steps` were published.
    Steps,
    /// SIGINT or SIGTERM.
    Signal,
}

/// What a run did, for the final line.
#[derive(Debug, Clone)]
pub struct Summary {
    pub steps: u64,
    pub episodes: u64,
    pub overruns: u64,
    /// Achieved rate between the first and the last publish, Hz.
    pub rate_hz: f64,
    pub seconds: f64,
    /// How late steps woke, p99, µs.
    pub late_p99_us: f64,
    /// Work per step (scan, truth, publish, world step), p50 and max, µs.
    pub work_p50_us: f64,
    pub work_max_us: f64,
    pub reason: StopReason,
}

impl std::fmt::Display for Summary {
    /// One `key=value` line for scripts.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "sim_process: done steps={} episodes={} seconds={:.3} rate_hz={:.2} overruns={} late_p99_us={:.0} work_p50_us={:.1} work_max_us={:.0} reason={}",
            self.steps,
            self.episodes,
            self.seconds,
            self.rate_hz,
            self.overruns,
            self.late_p99_us,
            self.work_p50_us,
            self.work_max_us,
            match self.reason {
                StopReason::Steps => "steps",
                StopReason::Signal => "signal",
            }
        )
    }
}

/// The fields every message of one step shares.
#[derive(Debug, Clone, Copy)]
struct StepHeader {
    seq: u64,
    stamp_ns: u64,
    episode: u64,
    flags: u32,
}

/// The two topics' publishers and wake-up notifiers.
struct Outputs {
    scan: Publisher<ipc::Service, ScanMsg, ()>,
    truth: Publisher<ipc::Service, TruthMsg, ()>,
    scan_event: Notifier<ipc::Service>,
    truth_event: Notifier<ipc::Service>,
    scan_time_s: f32,
}

impl Outputs {
    fn open(ipc: &IpcConfig, node: &Node<ipc::Service>, rate_hz: f64) -> Result<Self> {
        let scan = ipc.publisher::<ScanMsg>(node)?;
        let truth = ipc.publisher::<TruthMsg>(node)?;
        let scan_event = ipc.notifier(node, Topic::Scan)?;
        let truth_event = ipc.notifier(node, Topic::Truth)?;
        Ok(Self {
            scan,
            truth,
            scan_event,
            truth_event,
            scan_time_s: (1.0 / rate_hz) as f32,
        })
    }

    /// Scans `sim` into a loaned sample and sends it; returns the stamp and
    /// how many subscribers it reached.
    fn publish_scan(&self, sim: &mut Simulator, mut header: StepHeader) -> Result<(u64, usize)> {
        let mut sample =
            common::ipc::loan_zeroed_scan(&self.scan).context("Unable to loan a scan sample")?;
        let msg = sample.payload_mut();
        msg.seq = header.seq;
        msg.episode = header.episode;
        msg.flags = header.flags;
        msg.scan_time = self.scan_time_s;
        header.stamp_ns = now_ns();
        msg.stamp_ns = header.stamp_ns;
        sim.scan_into_msg(msg);
        let receivers = sample.send().context("Unable to send a scan")?;
        self.scan_event
            .notify()
            .context("Unable to notify the scan listeners")?;
        Ok((header.stamp_ns, receivers))
    }

    /// Sends the ground truth of the step just scanned.
    fn publish_truth(&self, sim: &Simulator, header: StepHeader) -> Result<()> {
        let mut sample = self
            .truth
            .loan_uninit()
            .context("Unable to loan a truth sample")?;
        // SAFETY: as in `publish_scan`: all-zero bytes are a valid TruthMsg.
        let msg = unsafe {
            sample.payload_mut().as_mut_ptr().write_bytes(0, 1);
            sample.payload_mut().assume_init_mut()
        };
        msg.seq = header.seq;
        msg.stamp_ns = header.stamp_ns;
        msg.episode = header.episode;
        msg.geometry = GridGeometry::from(&sim.config().grid);
        msg.object_count = sim.object_states_into(&mut msg.objects) as u32;
        sim.truth_into(&mut msg.cells)
            .context("Unable to rasterise the truth into the sample")?;
        // SAFETY: fully initialised above.
        let sample = unsafe { sample.assume_init() };
        sample.send().context("Unable to send a truth")?;
        self.truth_event
            .notify()
            .context("Unable to notify the truth listeners")?;
        Ok(())
    }
}

/// Periodic status on stderr: the rate achieved since the previous line,
/// and since the start how late steps woke and how long their work took;
/// and the `status` topic, once a second.
struct Status {
    interval_s: f64,
    last_at: Instant,
    last_step: u64,
    publisher: StatusPublisher,
    /// Wake-up time minus deadline.
    lateness: LatencyHistogram,
    /// Scan, truth, publishing and the world step.
    work: LatencyHistogram,
}

impl Status {
    fn maybe_print(
        &mut self,
        step: u64,
        episode: u64,
        objects: usize,
        subscribers: usize,
        overruns: u64,
        target_hz: f64,
    ) {
        let elapsed = self.last_at.elapsed().as_secs_f64();
        if elapsed < self.interval_s {
            return;
        }
        let rate = (step - self.last_step) as f64 / elapsed;
        let (late, work) = (self.lateness.percentiles(), self.work.percentiles());
        runtime::log_line!(
            "sim_process: step {step} episode {episode} rate {rate:.2} Hz (target {target_hz}) objects {objects} subscribers {subscribers} overruns {overruns} late p99 {:.0} us work p50 {:.1} us max {:.0} us",
            late.p99,
            work.p50,
            work.max
        );
        self.last_at = Instant::now();
        self.last_step = step;
    }

    /// Publishes the `status` message if a status period has passed; a
    /// failure is logged, never fatal (status is for watchers).
    fn maybe_publish(&mut self, step: u64, overruns: u64) {
        if !self.publisher.due() {
            return;
        }
        let work = self.work.percentiles();
        let status = StatusMsg {
            state: RoleState::Running as u32,
            total: step,
            step_p50_ns: (work.p50 * 1e3) as u64,
            step_p99_ns: (work.p99 * 1e3) as u64,
            step_max_ns: (work.max * 1e3) as u64,
            gaps: overruns,
            ..StatusMsg::default()
        };
        if let Err(e) = self.publisher.publish(status) {
            runtime::log_line!("sim_process: {e}");
        }
    }
}

/// Runs until `--steps` are published or SIGINT/SIGTERM; prints the status
/// and the final summary line on stderr.
pub fn run(plan: &Plan) -> Result<Summary> {
    let shutdown = Shutdown::install().context("Unable to install the signal handlers")?;
    let ipc = &plan.ipc;
    let node = ipc.node("sim_process")?;
    let outputs = Outputs::open(ipc, &node, plan.rate_hz)?;
    let mut sim = Simulator::new(plan.sim.clone(), episode_seed(plan.seed, 0))?;
    runtime::log_line!(
        "{READY_LINE} {} and {} at {} Hz (seed {}, {} beams)",
        ipc.service_path(Topic::Scan),
        ipc.service_path(Topic::Truth),
        plan.rate_hz,
        plan.seed,
        sim.scan_geometry().beam_count,
    );

    let status = StatusPublisher::open(ipc, &node, Role::Sim)?;
    let summary = publish_loop(plan, &shutdown, &outputs, &mut sim, status)?;
    runtime::log_line!("{summary}");
    Ok(summary)
}

fn publish_loop(
    plan: &Plan,
    shutdown: &Shutdown,
    outputs: &Outputs,
    sim: &mut Simulator,
    publisher: StatusPublisher,
) -> Result<Summary> {
    let started = Instant::now();
    let mut pacer = Pacer::new(plan.rate_hz, now_ns());
    let mut status = Status {
        interval_s: plan.status_interval_s,
        last_at: started,
        last_step: 0,
        publisher,
        lateness: LatencyHistogram::new(),
        work: LatencyHistogram::new(),
    };
    let (mut step, mut episode, mut reset) = (0u64, 0u64, true);
    let (mut first_stamp, mut last_stamp) = (None, 0u64);
    let reason = loop {
        if plan.steps > 0 && step >= plan.steps {
            break StopReason::Steps;
        }
        let Some(due_ns) = pacer.wait(|| shutdown.requested()) else {
            break StopReason::Signal;
        };
        let woke_ns = now_ns();
        status.lateness.record_ns(woke_ns.saturating_sub(due_ns));
        if plan.episode_steps > 0 && step > 0 && step % plan.episode_steps == 0 {
            episode += 1;
            sim.reset(episode_seed(plan.seed, episode));
            reset = true;
        }
        let header = StepHeader {
            seq: step,
            stamp_ns: 0,
            episode,
            flags: if reset { SCAN_FLAG_RESET } else { 0 },
        };
        let (stamp_ns, subscribers) = outputs.publish_scan(sim, header)?;
        outputs.publish_truth(sim, StepHeader { stamp_ns, ..header })?;
        first_stamp.get_or_insert(stamp_ns);
        last_stamp = stamp_ns;
        reset = false;
        step += 1;
        sim.step();
        status.work.record_ns(now_ns() - woke_ns);
        status.maybe_print(
            step,
            episode,
            sim.objects().len(),
            subscribers,
            pacer.overruns(),
            plan.rate_hz,
        );
        status.maybe_publish(step, pacer.overruns());
    };
    let span_s = first_stamp.map_or(0.0, |first| (last_stamp - first) as f64 / 1e9);
    Ok(Summary {
        steps: step,
        episodes: if step == 0 { 0 } else { episode + 1 },
        overruns: pacer.overruns(),
        rate_hz: if span_s > 0.0 {
            (step - 1) as f64 / span_s
        } else {
            0.0
        },
        seconds: started.elapsed().as_secs_f64(),
        late_p99_us: status.lateness.percentiles().p99,
        work_p50_us: status.work.percentiles().p50,
        work_max_us: status.work.percentiles().max,
        reason,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn episode_zero_keeps_the_seed_and_later_episodes_differ() {
        assert_eq!(episode_seed(42, 0), 42);
        let seeds: std::collections::HashSet<u64> =
            (0..1000).map(|e| episode_seed(42, e)).collect();
        assert_eq!(seeds.len(), 1000);
        assert_ne!(episode_seed(42, 1), episode_seed(43, 1));
    }
}
