//! The simulated world's command-line flags, shared by every tool that simulates.

use common::geometry::GridSpec;

use crate::{ScannerConfig, ShapeMode, SimConfig};

/// The simulated world's flags, spelled the same by `sim_process`, the
/// trainer's simulator source and the launcher's `eval`/`render`.
#[derive(Debug, Clone, clap::Args)]
pub struct WorldArgs {
    /// Object shapes: circles (the paper), axis-aligned squares, or both.
    #[arg(long, value_enum, default_value_t = ShapeMode::Circle)]
    pub shape: ShapeMode,
    /// Probability in [0, 1] that a beam returns a uniformly random range
    /// (paper: 0.01).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub noise: f32,
    /// Fewest objects in the world; below it, arrivals are forced.
    #[arg(long, default_value_t = 2)]
    pub min_objects: usize,
    /// Most objects in the world (at most 32).
    #[arg(long, default_value_t = 12)]
    pub max_objects: usize,
}

impl WorldArgs {
    /// The simulator configuration on `grid` with `scanner` (its noise set
    /// from `--noise`), not yet validated: each caller names the flag at
    /// fault its own way.
    pub fn sim_config(&self, grid: GridSpec, scanner: ScannerConfig) -> SimConfig {
        SimConfig {
            grid,
            shape: self.shape,
            min_objects: self.min_objects,
            max_objects: self.max_objects,
            scanner: ScannerConfig {
                noise: self.noise,
                ..scanner
            },
            ..SimConfig::default()
        }
    }
}
