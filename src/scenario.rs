//! The simulated scenario and dropout schedule flags that `eval` and
//! `render` share (the simulator's own flags, spelled as `sim_process`
//! spells them).

use clap::Args;
use common::geometry::GridSpec;
use common::sim::{ScannerConfig, ShapeMode, SimConfig, SimConfigError};

use crate::eval::schedule::{FrameSchedule, NothingShown};

/// Scenario flags. The grid is not among them: it is the weights'.
#[derive(Debug, Clone, Args)]
pub struct ScenarioArgs {
    /// Object shapes: circles (the paper), axis-aligned squares, or both.
    #[arg(long, value_enum, default_value_t = ShapeMode::Circle)]
    pub shape: ShapeMode,
    /// Probability in [0, 1] that a beam returns a uniformly random range (paper: 0.01).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub noise: f32,
    /// Fewest objects in the world; below it, arrivals are forced.
    #[arg(long, default_value_t = 2)]
    pub min_objects: usize,
    /// Most objects in the world (at most 32).
    #[arg(long, default_value_t = 12)]
    pub max_objects: usize,
    /// Dropout schedule: frames shown per cycle (official: 10).
    #[arg(long, default_value_t = 10)]
    pub shown: usize,
    /// Dropout schedule: frames blanked after them, fed to the filter as
    /// all-unobserved (official: 10; 0 = every frame shown).
    #[arg(long, default_value_t = 10)]
    pub blanked: usize,
}

impl ScenarioArgs {
    /// The validated simulator configuration on `grid`.
    pub fn sim_config(&self, grid: GridSpec) -> Result<SimConfig, SimConfigError> {
        let config = SimConfig {
            grid,
            shape: self.shape,
            min_objects: self.min_objects,
            max_objects: self.max_objects,
            scanner: ScannerConfig {
                noise: self.noise,
                ..ScannerConfig::default()
            },
            ..SimConfig::default()
        };
        config.validate()?;
        Ok(config)
    }

    pub fn schedule(&self) -> Result<FrameSchedule, NothingShown> {
        FrameSchedule::new(self.shown, self.blanked)
    }
}
