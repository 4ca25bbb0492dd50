//! Training sequences generated in-process by the simulator, from seeds.
//!
//! The paper trains on a finite data set of 10,000 sequences of 200 steps.
//! Storing it is unnecessary: the simulator is a pure function of its seed,
//! so *sequence* `s` of the data set is the episode of seed `s`
//! ([`Simulator::new`]), and the data set is the seed range
//! `[0, dataset_size)`. Each draw picks a seed from that range and a random
//! burn-in of `0..`[`BURN_IN_STEPS`] steps, so that sequences do not always
//! start at the episode's start; with the default 100-step sequences a draw
//! covers steps 0..199 of its episode, the paper's 200-step sequences.
//! Evaluation uses seeds from [`EVAL_SEED_BASE`] on, which training never
//! touches (`dataset_size ≤ EVAL_SEED_BASE` is enforced here).
//!
//! Each step is exactly what the filter sees: a scan of the simulated
//! scanner, decoded by [`ScanDecoder`] (and, for supervised training, the
//! ground-truth raster). The simulator, the range buffer and the truth
//! buffer are reused from sequence to sequence: generating allocates nothing.

use common::grid::{Observation, Occupancy};
use common::scan::{ScanDecoder, ScanError};
use network::loss::TargetOccupied;
use network::warp::OdometryPose;
use rand::Rng;
use simulator::{EVAL_SEED_BASE, SimConfig, SimConfigError, Simulator};
use thiserror::Error;

/// Burn-in drawn uniformly from `0..BURN_IN_STEPS` before a sequence starts.
pub const BURN_IN_STEPS: u64 = 100;

/// Why the simulator source cannot be built.
#[derive(Debug, Error)]
pub enum SimSourceError {
    /// The scenario is invalid.
    #[error("Unable to simulate since {0}")]
    Config(#[from] SimConfigError),
    /// The scanner's beams cannot be decoded onto the grid.
    #[error("Unable to decode the simulated scans since {0}")]
    Decoder(#[from] ScanError),
    /// The data set is empty or would reach into the evaluation seeds.
    #[error(
        "Unable to draw training sequences from {0} seeds since the data set must hold 1..={EVAL_SEED_BASE} (evaluation uses the seeds from {EVAL_SEED_BASE} on)"
    )]
    DatasetSize(u64),
}

/// Which part of the data set one training sequence is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SequenceDraw {
    /// Episode seed, in `[0, dataset_size)`.
    pub seed: u64,
    /// Steps simulated (not scanned) before the first step of the sequence.
    pub burn_in: u64,
}

/// Generates training sequences from the seeds of a finite data set.
#[derive(Debug)]
pub struct SimSource {
    sim: Simulator,
    /// With `--stationary-share`: the same world with the robot standing
    /// still, for the episodes of seeds below `stationary_below`.
    still: Option<Simulator>,
    stationary_below: u64,
    decoder: ScanDecoder,
    ranges: Vec<f32>,
    cells: Vec<u8>,
    dataset_size: u64,
    /// The rule [`SimSource::generate`] decodes targets by.
    target_occupied: TargetOccupied,
}

impl SimSource {
    /// A source of the scenario `config` over the seeds `[0, dataset_size)`,
    /// whose targets (when asked for) are decoded by `target_occupied`.
    pub fn new(
        config: SimConfig,
        dataset_size: u64,
        target_occupied: TargetOccupied,
    ) -> Result<Self, SimSourceError> {
        if dataset_size == 0 || dataset_size > EVAL_SEED_BASE {
            return Err(SimSourceError::DatasetSize(dataset_size));
        }
        let grid = config.grid;
        let sim = Simulator::new(config, 0)?;
        let geometry = *sim.scan_geometry();
        Ok(Self {
            decoder: ScanDecoder::new(&grid, &geometry)?,
            ranges: vec![0.0; geometry.beam_count],
            cells: vec![0; grid.cells()],
            sim,
            still: None,
            stationary_below: 0,
            dataset_size,
            target_occupied,
        })
    }

    /// Episodes of seeds below `seeds` stand still (a driving robot's data
    /// set mixed with a stationary one: the same world, the scanner at the
    /// grid's robot cell); 0 keeps every episode as configured.
    pub fn with_stationary_below(mut self, seeds: u64) -> Result<Self, SimSourceError> {
        self.stationary_below = seeds;
        self.still = match seeds {
            0 => None,
            _ => Some(Simulator::new(
                SimConfig {
                    robot: simulator::RobotMotion::Off,
                    ..self.sim.config().clone()
                },
                0,
            )?),
        };
        Ok(self)
    }

    pub fn config(&self) -> &SimConfig {
        self.sim.config()
    }

    /// Draws which sequence of the data set comes next: the seed first, then
    /// the burn-in (a fixed order, so a given RNG state always gives the
    /// same sequence).
    pub fn draw<R: Rng>(&self, rng: &mut R) -> SequenceDraw {
        SequenceDraw {
            seed: rng.random_range(0..self.dataset_size),
            burn_in: rng.random_range(0..BURN_IN_STEPS),
        }
    }

    /// Generates the sequence `draw` into `observations` (one per step) and,
    /// if given, the same scans decoded by the source's target rule into
    /// `targets` ([`TargetOccupied::decode`]), its ground truth into `truth`
    /// and the scanner's odometry pose into `poses` (each as long).
    ///
    /// Step `t` is the scan and truth of episode step `burn_in + t`; the
    /// world advances after each, as `sim_process` does.
    pub fn generate(
        &mut self,
        draw: SequenceDraw,
        observations: &mut [Observation],
        mut targets: Option<&mut [Observation]>,
        mut truth: Option<&mut [Occupancy]>,
        mut poses: Option<&mut [Option<OdometryPose>]>,
    ) {
        if let Some(p) = &poses {
            assert_eq!(p.len(), observations.len(), "one pose per step");
        }
        if let Some(t) = &truth {
            assert_eq!(t.len(), observations.len(), "one truth grid per step");
        }
        if let Some(t) = &targets {
            assert_eq!(t.len(), observations.len(), "one target grid per step");
        }
        let sim = match &mut self.still {
            Some(still) if draw.seed < self.stationary_below => still,
            _ => &mut self.sim,
        };
        sim.reset(draw.seed);
        for _ in 0..draw.burn_in {
            sim.step();
        }
        for (t, observation) in observations.iter_mut().enumerate() {
            sim.scan_into(&mut self.ranges)
                .expect("the range buffer holds every beam");
            self.decoder
                .decode(&self.ranges, observation)
                .expect("buffers are sized for the decoder's grid and scanner");
            if let Some(targets) = targets.as_deref_mut() {
                self.target_occupied
                    .decode(&self.decoder, &self.ranges, &mut targets[t])
                    .expect("buffers are sized for the decoder's grid and scanner");
            }
            if let Some(poses) = poses.as_deref_mut() {
                // The published odometry of a driving robot (noise and drift
                // included, as a filter gets it); none standing still.
                poses[t] = sim.odometry_pose().map(|p| OdometryPose {
                    x: p.x,
                    y: p.y,
                    yaw: p.yaw,
                });
            }
            if let Some(truth) = truth.as_deref_mut() {
                sim.truth_into(&mut self.cells)
                    .expect("the cell buffer holds the grid");
                for (p, &c) in truth[t].as_slice_mut().iter_mut().zip(&self.cells) {
                    *p = f32::from(c);
                }
            }
            sim.step();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::geometry::GridSpec;
    use rand::SeedableRng;
    use rand_pcg::Pcg64Mcg;

    fn small() -> SimConfig {
        SimConfig {
            grid: GridSpec {
                width: 20,
                height: 20,
                resolution: 1.0,
                robot_row: 17,
                robot_col: 10,
            },
            ..SimConfig::default()
        }
    }

    fn sequence(
        source: &mut SimSource,
        draw: SequenceDraw,
        steps: usize,
    ) -> (Vec<Observation>, Vec<Occupancy>) {
        let grid = source.config().grid;
        let mut obs = vec![Observation::empty(&grid); steps];
        let mut truth = vec![Occupancy::zeros(&grid); steps];
        source.generate(draw, &mut obs, None, Some(&mut truth), None);
        (obs, truth)
    }

    #[test]
    fn a_sequence_is_the_episode_of_its_seed_after_the_burn_in() {
        let mut source = SimSource::new(small(), 10, TargetOccupied::Official).unwrap();
        let (obs, truth) = sequence(
            &mut source,
            SequenceDraw {
                seed: 3,
                burn_in: 7,
            },
            5,
        );
        // The same steps straight from a simulator of that seed.
        let mut sim = Simulator::new(small(), 3).unwrap();
        let geometry = *sim.scan_geometry();
        let decoder = ScanDecoder::new(&small().grid, &geometry).unwrap();
        let mut ranges = vec![0.0; geometry.beam_count];
        let mut cells = vec![0u8; small().grid.cells()];
        let mut expected = Observation::empty(&small().grid);
        for _ in 0..7 {
            sim.step();
        }
        for t in 0..5 {
            sim.scan_into(&mut ranges).unwrap();
            decoder.decode(&ranges, &mut expected).unwrap();
            sim.truth_into(&mut cells).unwrap();
            assert_eq!(obs[t], expected, "step {t}");
            let want: Vec<f32> = cells.iter().map(|&c| f32::from(c)).collect();
            assert_eq!(truth[t].as_slice(), &want[..], "truth of step {t}");
            sim.step();
        }
        // Something is seen and something is occupied.
        assert!(obs[0].visible().iter().any(|&v| v == 1.0));
        assert!(truth.iter().any(|t| t.as_slice().contains(&1.0)));
    }

    #[test]
    fn behind_targets_are_the_same_scans_decoded_by_the_behind_rule() {
        let mut source = SimSource::new(small(), 10, TargetOccupied::Behind).unwrap();
        let draw = SequenceDraw {
            seed: 4,
            burn_in: 3,
        };
        let grid = small().grid;
        let mut obs = vec![Observation::empty(&grid); 6];
        let mut targets = vec![Observation::empty(&grid); 6];
        source.generate(draw, &mut obs, Some(&mut targets), None, None);
        // The inputs are unchanged by asking for targets.
        let (plain, _) = sequence(&mut source, draw, 6);
        assert_eq!(obs, plain);
        let mut sim = Simulator::new(small(), 4).unwrap();
        let geometry = *sim.scan_geometry();
        let decoder = ScanDecoder::new(&grid, &geometry).unwrap();
        let mut ranges = vec![0.0; geometry.beam_count];
        let mut expected = Observation::empty(&grid);
        for _ in 0..3 {
            sim.step();
        }
        let mut fewer = 0;
        for t in 0..6 {
            sim.scan_into(&mut ranges).unwrap();
            decoder.decode_behind(&ranges, &mut expected).unwrap();
            assert_eq!(targets[t], expected, "step {t}");
            let count = |o: &Observation| o.occupied().iter().filter(|&&v| v == 1.0).count();
            fewer += usize::from(count(&targets[t]) < count(&obs[t]));
            sim.step();
        }
        assert!(fewer > 0, "the behind rule drops cells in front of hits");
    }

    #[test]
    fn generation_is_reproducible_and_independent_of_history() {
        let mut a = SimSource::new(small(), 100, TargetOccupied::Official).unwrap();
        let mut b = SimSource::new(small(), 100, TargetOccupied::Official).unwrap();
        let d = SequenceDraw {
            seed: 42,
            burn_in: 3,
        };
        let first = sequence(&mut a, d, 6);
        // `b` generates something else first: reusing the simulator must not leak state.
        sequence(
            &mut b,
            SequenceDraw {
                seed: 9,
                burn_in: 50,
            },
            6,
        );
        assert_eq!(sequence(&mut b, d, 6), first);
        assert_ne!(
            sequence(
                &mut b,
                SequenceDraw {
                    seed: 43,
                    burn_in: 3
                },
                6
            ),
            first
        );
    }

    #[test]
    fn draws_stay_inside_the_training_seeds() {
        let source = SimSource::new(small(), 5, TargetOccupied::Official).unwrap();
        let mut rng = Pcg64Mcg::seed_from_u64(1);
        let mut seen = [false; 5];
        for _ in 0..500 {
            let d = source.draw(&mut rng);
            assert!(d.seed < 5 && d.burn_in < BURN_IN_STEPS);
            seen[d.seed as usize] = true;
        }
        assert!(seen.iter().all(|&s| s));
    }

    #[test]
    fn data_sets_reaching_the_evaluation_seeds_are_refused() {
        for n in [0, EVAL_SEED_BASE + 1] {
            let e = SimSource::new(small(), n, TargetOccupied::Official).unwrap_err();
            assert!(matches!(e, SimSourceError::DatasetSize(m) if m == n));
        }
        SimSource::new(small(), EVAL_SEED_BASE, TargetOccupied::Official).unwrap();
    }

    #[test]
    fn a_stationary_share_keeps_the_low_seeds_still_and_drives_the_rest() {
        let grid = GridSpec {
            width: 40,
            height: 40,
            resolution: 0.2,
            robot_row: 20,
            robot_col: 20,
        };
        let config = SimConfig {
            robot: simulator::RobotMotion::Drive(simulator::DriveConfig::default()),
            ..SimConfig::people_indoor(grid)
        };
        let mut mixed = SimSource::new(config.clone(), 10, TargetOccupied::Official)
            .unwrap()
            .with_stationary_below(5)
            .unwrap();
        let mut still = SimSource::new(
            SimConfig {
                robot: simulator::RobotMotion::Off,
                ..config
            },
            10,
            TargetOccupied::Official,
        )
        .unwrap();
        let run = |source: &mut SimSource, seed: u64| {
            let mut obs = vec![Observation::empty(&grid); 40];
            let mut poses = vec![None; 40];
            let draw = SequenceDraw { seed, burn_in: 3 };
            source.generate(draw, &mut obs, None, None, Some(&mut poses));
            (obs, poses)
        };
        // Seed 4 stands still: exactly the stationary world's sequence.
        let (obs, poses) = run(&mut mixed, 4);
        assert!(poses.iter().all(Option::is_none));
        assert_eq!(obs, run(&mut still, 4).0);
        // Seeds 5.. drive: every step posed, and the robot gets somewhere
        // (it may start with a stop).
        let mut moved = false;
        for seed in 5..10 {
            let (_, poses) = run(&mut mixed, seed);
            assert!(poses.iter().all(Option::is_some));
            moved |= poses[0] != poses[39];
        }
        assert!(moved);
    }
}
