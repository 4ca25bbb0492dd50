//! The filter proper, free of IPC: one scan in, one occupancy answer out.
//! [`Filter::step`] and [`Filter::write_answer`] are what the step thread
//! runs for every scan; they do not allocate, lock or do I/O, and their cost
//! does not depend on the scene.

use common::geometry::GridSpec;
use common::grid::{Observation, Occupancy};
use common::msg::{GridGeometry, OccupancyMsg, ScanMsg, ScanRejection};
use common::scan::{ScanDecoder, ScanError, ScanGeometry};
use network::forward::{Belief, Network, NetworkError, ShapeError, Workspace};
use network::kernels::{KernelPath, WarmUp};
use network::model::Params;
use thiserror::Error;

use crate::ego::{EgoConfig, EgoEvent, EgoMotion, PoseJump};
use crate::gaps::{GapAction, GapConfig, GapDetector};

/// Why one scan got no answer. The step thread keeps the first one for the
/// monitor's log.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum StepError {
    /// The scan's geometry or ranges are unusable.
    #[error(transparent)]
    Scan(#[from] ScanError),
    /// A buffer does not fit the network (a bug, reported rather than a panic).
    #[error(transparent)]
    Shape(#[from] ShapeError),
}

impl StepError {
    /// The counter the scan is counted under.
    pub fn rejection(&self) -> ScanRejection {
        match self {
            StepError::Scan(e) => e.rejection(),
            StepError::Shape(_) => ScanRejection::Internal,
        }
    }
}

/// Forward seq jumps larger than this are a restarted or foreign stream
/// (the belief is reset), not lost scans: a `seq = u64::MAX` once made the
/// gap counter read 18446744073709551356. A million scans is over a day at 10 Hz.
pub const MAX_SEQ_GAP: u64 = 1_000_000;

/// Why a filter could not be built.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum FilterBuildError {
    #[error(transparent)]
    Scan(#[from] ScanError),
    #[error(transparent)]
    Params(#[from] NetworkError),
    #[error(transparent)]
    Shape(#[from] ShapeError),
}

/// What happened to the stream at this scan.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StreamEvents {
    /// Scans missing between the previous one and this one (by `seq`).
    pub gap: u64,
    /// Empty steps run for missed scans before this one ([`crate::gaps`]).
    pub filled: u64,
    /// The belief was reset (reset flag, new episode, seq went backwards,
    /// an outage beyond `--max-gap-steps` or the pose jumped).
    pub reset: bool,
    /// The reset was an outage's: this many scans were missed, more than
    /// `--max-gap-steps`.
    pub gap_reset: Option<u64>,
    /// The reset was the pose's: it moved beyond the `--max-pose-jump`
    /// bounds since the previous posed scan.
    pub pose_jump: Option<PoseJump>,
}

/// A validated weight snapshot travelling from the monitor to the step thread.
pub struct Snapshot {
    pub params: Params,
    pub version: u64,
    /// Run id of the trainer that published it.
    pub run_id: u64,
}

pub struct Filter {
    grid: GridSpec,
    decoder: ScanDecoder,
    network: Network,
    workspace: Workspace,
    belief: Belief,
    ego: EgoMotion,
    gaps: GapDetector,
    observation: Observation,
    occupancy: Occupancy,
    forecast: Occupancy,
    predict_ahead: u32,
    weights_version: u64,
    weights_run_id: u64,
    /// This process's run id, stamped on every answer (drawn at build
    /// time: the first draw allocates, the step must not).
    run_id: u64,
    last: Option<(u64, u64)>,
    /// The lanes of `--wait hybrid`'s warm-up bursts ([`Filter::warm_up`]).
    warm: WarmUp,
}

impl Filter {
    /// A filter for `grid` running `params`; the decoder starts with the
    /// default scanner geometry and adapts to whatever the scans say.
    /// Ego-motion compensation is on with the default bounds
    /// ([`Filter::set_ego_motion`] changes them), and so is filling missed
    /// scans ([`Filter::set_gap_fill`]).
    pub fn new(
        grid: GridSpec,
        params: &Params,
        path: KernelPath,
        predict_ahead: u32,
    ) -> Result<Self, FilterBuildError> {
        let decoder = ScanDecoder::new(
            &grid,
            &ScanGeometry::full_circle(720, 0.05, grid.max_corner_distance()),
        )?;
        let network = Network::new(params, path)?;
        let workspace = Workspace::new(&network);
        let mut belief = Belief::new(&network);
        belief.reset_to_initial(&network)?;
        Ok(Self {
            grid,
            decoder,
            network,
            workspace,
            belief,
            ego: EgoMotion::new(grid, EgoConfig::default()),
            gaps: GapDetector::new(GapConfig::default()),
            observation: Observation::empty(&grid),
            occupancy: Occupancy::zeros(&grid),
            forecast: Occupancy::zeros(&grid),
            predict_ahead,
            weights_version: 0,
            weights_run_id: 0,
            run_id: runtime::run::run_id(),
            last: None,
            warm: WarmUp::new(),
        })
    }

    pub fn grid(&self) -> &GridSpec {
        &self.grid
    }

    pub fn weights_version(&self) -> u64 {
        self.weights_version
    }

    pub fn kernel_path(&self) -> KernelPath {
        self.network.path()
    }

    /// Sets the ego-motion compensation (`--ego-motion`, `--max-pose-jump`).
    pub fn set_ego_motion(&mut self, config: EgoConfig) {
        self.ego.set_config(config);
    }

    /// Sets the filling of missed scans (`--gap-fill`, `--max-gap-steps`,
    /// `--scan-period-ms`).
    pub fn set_gap_fill(&mut self, config: GapConfig) {
        self.gaps.set_config(config);
    }

    /// The scanner's period, ns, once known (`--scan-period-ms`, or learned
    /// from the stamps): when `--wait hybrid` expects the next scan.
    pub fn scan_period_ns(&self) -> Option<u64> {
        self.gaps.period_ns()
    }

    /// One warm-up burst on the network's kernel path
    /// ([`crate::wake::BURST_ROUNDS`] rounds): `--wait hybrid` runs these
    /// while a scan is due, so the step runs at the hot loop's speed. Does
    /// not allocate or touch the belief.
    pub fn warm_up(&mut self) {
        self.network
            .kernels()
            .warm_up(&mut self.warm, crate::wake::BURST_ROUNDS);
    }

    /// The current belief (tests compare it across filters).
    pub fn belief(&self) -> &Belief {
        &self.belief
    }

    /// Swaps in new weights between two steps (repacks in place, no
    /// allocation). The belief carries over: live snapshots change the
    /// weights slowly, and a reset would blank the output for the warm-up.
    /// On error the running weights stay.
    pub fn swap_weights(&mut self, snapshot: &Snapshot) -> Result<(), NetworkError> {
        self.network.set_params(&snapshot.params)?;
        self.weights_version = snapshot.version;
        self.weights_run_id = snapshot.run_id;
        Ok(())
    }

    /// Bookkeeping of seq/episode and stamps: gaps and belief resets. A
    /// jump forward by more than [`MAX_SEQ_GAP`] is a reset, not a gap.
    /// Missed scans ([`crate::gaps`]) are run as empty steps here, in the
    /// frame of the last posed scan: the belief is warped to this scan's
    /// pose afterwards, once, as after a regular interval (the missed scans
    /// carried no pose; the motion is the posed scans' difference either way).
    fn track_stream(&mut self, scan: &ScanMsg) -> Result<StreamEvents, ShapeError> {
        let mut ev = StreamEvents::default();
        match self.last {
            Some((episode, seq))
                if episode == scan.episode
                    && !scan.is_reset()
                    && scan.seq > seq
                    && scan.seq - seq - 1 <= MAX_SEQ_GAP =>
            {
                ev.gap = scan.seq - seq - 1;
            }
            Some(_) => ev.reset = true,
            None => {}
        }
        if scan.is_reset() {
            ev.reset = true;
        }
        if self.last.is_none() || ev.reset {
            self.gaps.restart(scan.stamp_ns);
        } else {
            match self.gaps.judge(ev.gap, scan.stamp_ns) {
                GapAction::None => {}
                GapAction::Fill(n) => {
                    self.network.advance_empty(
                        &mut self.workspace,
                        &mut self.belief,
                        n as usize,
                    )?;
                    ev.filled = n;
                }
                GapAction::Reset(n) => {
                    ev.reset = true;
                    ev.gap_reset = Some(n);
                }
            }
        }
        if ev.reset {
            self.belief.reset_to_initial(&self.network)?;
        }
        self.last = Some((scan.episode, scan.seq));
        Ok(ev)
    }

    /// Decodes `scan`, brings the belief into its sensor frame
    /// ([`crate::ego`]), runs one step (and the forecast, if configured) and
    /// returns the stream events. A scan that cannot be decoded leaves the
    /// belief untouched and is reported, never a panic.
    pub fn step(&mut self, scan: &ScanMsg) -> Result<StreamEvents, StepError> {
        self.decoder.decode_msg(scan, &mut self.observation)?;
        let mut ev = self.track_stream(scan)?;
        if ev.reset {
            self.ego.restart(&scan.pose);
        } else if let EgoEvent::Jumped(jump) =
            self.ego
                .before_step(&scan.pose, &self.network, &mut self.belief)?
        {
            ev.reset = true;
            ev.pose_jump = Some(jump);
        }
        self.network.step(
            &mut self.workspace,
            &mut self.belief,
            &self.observation,
            &mut self.occupancy,
        )?;
        if self.predict_ahead > 0 {
            self.network.predict(
                &mut self.workspace,
                &self.belief,
                self.predict_ahead as usize,
                &mut self.forecast,
            )?;
        }
        Ok(ev)
    }

    pub fn occupancy(&self) -> &Occupancy {
        &self.occupancy
    }

    /// Writes the answer to the last stepped scan into a loaned sample,
    /// `publish_stamp_ns` last (the "written" stamp of [`crate::deadline`]).
    ///
    /// # Safety
    /// `out` must point to writable memory for one `OccupancyMsg` (a loaned,
    /// possibly uninitialised sample).
    pub unsafe fn write_answer(&self, scan: &ScanMsg, compute_ns: u64, out: *mut OccupancyMsg) {
        let n = self.grid.cells();
        // SAFETY: the caller guarantees `out` is valid for writes; fields are
        // written through raw pointers so no reference to uninitialised memory exists.
        unsafe {
            (*out).run_id = self.run_id;
            (*out).seq = scan.seq;
            (*out).scan_stamp_ns = scan.stamp_ns;
            (*out).episode = scan.episode;
            (*out).weights_version = self.weights_version;
            (*out).weights_run_id = self.weights_run_id;
            (*out).compute_ns = compute_ns;
            (*out).geometry = GridGeometry::from(&self.grid);
            (*out).predict_ahead = self.predict_ahead;
            let probs = core::ptr::addr_of_mut!((*out).probabilities) as *mut f32;
            core::ptr::copy_nonoverlapping(self.occupancy.as_slice().as_ptr(), probs, n);
            if self.predict_ahead > 0 {
                let fc = core::ptr::addr_of_mut!((*out).forecast) as *mut f32;
                core::ptr::copy_nonoverlapping(self.forecast.as_slice().as_ptr(), fc, n);
            }
            // The written stamp (crate::deadline): the answer is complete,
            // not yet sent; the deadline is judged after send and notify.
            (*out).publish_stamp_ns = runtime::clock::now_ns();
        }
    }
}
