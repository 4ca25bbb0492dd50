//! One evaluated sequence, held in memory: per step the un-dropped
//! observation decoded from the scan, the ground-truth raster and the truth
//! cells of each object. Generating the whole sequence first lets every
//! predictor run over exactly the same data, and lets a prediction made at
//! step `t` be compared with the truth of step `t + n`.
//!
//! A 50×50 sequence of 200 steps takes about 4.5 MB.

use common::geometry::GridSpec;
use common::grid::Observation;
use common::scan::{ScanDecoder, ScanError};
use network::warp::{EgoConfig, OdometryPose, PoseFollower, SensorMotion, StepMotion};
use simulator::{SimConfig, SimConfigError, Simulator, truth};
use thiserror::Error;

/// One step of a sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// What the scanner saw (before any dropout), `[2, H, W]`.
    pub observation: Observation,
    /// Ground truth, row-major, 1 = occupied.
    pub truth: Vec<u8>,
    /// Row-major truth cells of every object with at least one cell on the
    /// grid (an object's cells are those of the truth raster it alone makes).
    pub objects: Vec<Vec<u32>>,
    /// How the scanner moved from the previous frame into this one, by the
    /// poses the scans carry (a driving robot's odometry, noise included)
    /// and the filter's rule ([`PoseFollower`]); `None` standing still and
    /// in the first frame.
    pub motion: Option<SensorMotion>,
}

/// A sequence of frames on one grid.
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    grid: GridSpec,
    frames: Vec<Frame>,
}

/// Why an episode cannot be made.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum EpisodeError {
    /// The simulator's configuration is invalid.
    #[error(transparent)]
    Sim(#[from] SimConfigError),
    /// The simulator's scans cannot be decoded onto its grid.
    #[error(transparent)]
    Scan(#[from] ScanError),
    /// A hand-made frame does not fit the grid.
    #[error("Unable to use frame {step} since its {what} does not fit the {width}x{height} grid")]
    FrameShape {
        step: usize,
        what: &'static str,
        width: usize,
        height: usize,
    },
}

impl Episode {
    /// A hand-made sequence (for tests and other data sources); checks that
    /// every frame fits `grid`.
    pub fn new(grid: GridSpec, frames: Vec<Frame>) -> Result<Self, EpisodeError> {
        let cells = grid.cells();
        for (step, f) in frames.iter().enumerate() {
            let bad = |what| EpisodeError::FrameShape {
                step,
                what,
                width: grid.width,
                height: grid.height,
            };
            if f.observation.data.dim() != (2, grid.height, grid.width) {
                return Err(bad("observation"));
            }
            if f.truth.len() != cells {
                return Err(bad("truth"));
            }
            if f.objects.iter().flatten().any(|&c| c as usize >= cells) {
                return Err(bad("object cell list"));
            }
        }
        Ok(Self { grid, frames })
    }

    /// `steps` steps of the simulator's episode `seed`, from step 0: at each
    /// step the scan is decoded and the truth rasterised, then the world
    /// advances (the order of `sim_process`).
    pub fn simulate(config: &SimConfig, seed: u64, steps: usize) -> Result<Self, EpisodeError> {
        let mut sim = Simulator::new(config.clone(), seed)?;
        let grid = config.grid;
        let decoder = ScanDecoder::new(&grid, sim.scan_geometry())?;
        let mut ranges = vec![0.0; sim.scan_geometry().beam_count];
        let mut single = vec![0u8; grid.cells()];
        let mut frames = Vec::with_capacity(steps);
        let mut follower = PoseFollower::new(grid, EgoConfig::default());
        for step in 0..steps {
            sim.scan_into(&mut ranges)
                .expect("the buffer has one entry per beam");
            let mut observation = Observation::empty(&grid);
            decoder.decode(&ranges, &mut observation)?;
            let mut truth_cells = vec![0u8; grid.cells()];
            sim.truth_into(&mut truth_cells)
                .expect("the buffer has one entry per cell");
            let objects = sim
                .objects()
                .iter()
                .filter_map(|object| {
                    truth::rasterise_into(&grid, std::slice::from_ref(object), &mut single)
                        .expect("the buffer has one entry per cell");
                    let cells: Vec<u32> = (0..single.len() as u32)
                        .filter(|&c| single[c as usize] != 0)
                        .collect();
                    (!cells.is_empty()).then_some(cells)
                })
                .collect();
            let pose = sim.odometry_pose().map(|p| OdometryPose {
                x: p.x,
                y: p.y,
                yaw: p.yaw,
            });
            let motion = match step {
                0 => {
                    follower.restart(pose);
                    None
                }
                _ => match follower.next(pose) {
                    StepMotion::Moved(motion) => Some(motion),
                    // A simulated robot never jumps (its odometry noise is
                    // per step): nothing to reset.
                    StepMotion::Still | StepMotion::Jumped(_) => None,
                },
            };
            frames.push(Frame {
                observation,
                truth: truth_cells,
                objects,
                motion,
            });
            sim.step();
        }
        Ok(Self { grid, frames })
    }

    pub fn grid(&self) -> &GridSpec {
        &self.grid
    }

    pub fn frames(&self) -> &[Frame] {
        &self.frames
    }

    pub fn len(&self) -> usize {
        self.frames.len()
    }

    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_simulated_episode_matches_the_simulator_and_splits_the_truth_by_object() {
        let config = SimConfig::default();
        let ep = Episode::simulate(&config, 1_000_000_007, 30).unwrap();
        assert_eq!(ep.len(), 30);
        let mut sim = Simulator::new(config.clone(), 1_000_000_007).unwrap();
        let mut truth = vec![0u8; config.grid.cells()];
        for frame in ep.frames() {
            sim.truth_into(&mut truth).unwrap();
            assert_eq!(frame.truth, truth);
            // The objects' cells together are exactly the occupied cells.
            let mut union = vec![0u8; truth.len()];
            for cells in &frame.objects {
                assert!(!cells.is_empty());
                for &c in cells {
                    union[c as usize] = 1;
                }
            }
            assert_eq!(union, truth);
            // Something is seen, and every occupied observation is visible.
            let (v, o) = frame.observation.as_slice().split_at(truth.len());
            assert!(v.contains(&1.0));
            assert!(o.iter().zip(v).all(|(&o, &v)| o <= v));
            sim.step();
        }
    }

    #[test]
    fn hand_made_frames_must_fit_the_grid() {
        let grid = GridSpec {
            width: 3,
            height: 1,
            resolution: 1.0,
            robot_row: 0,
            robot_col: 1,
        };
        let frame = Frame {
            observation: Observation::empty(&grid),
            truth: vec![0; 3],
            objects: vec![vec![2]],
            motion: None,
        };
        assert!(Episode::new(grid, vec![frame.clone()]).is_ok());
        let mut bad = frame.clone();
        bad.truth.pop();
        assert!(matches!(
            Episode::new(grid, vec![frame.clone(), bad]),
            Err(EpisodeError::FrameShape {
                step: 1,
                what: "truth",
                ..
            })
        ));
        let mut bad = frame;
        bad.objects = vec![vec![3]];
        assert!(Episode::new(grid, vec![bad]).is_err());
    }
}
