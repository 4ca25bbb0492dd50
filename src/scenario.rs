//! The simulated scenario and dropout schedule flags that `eval` and
//! `render` share (the simulator's own flags, spelled as `sim_process`
//! spells them).

use clap::Args;
use common::geometry::GridSpec;
use simulator::cli::{WorldArgs, WorldError};
use simulator::{ScannerConfig, SimConfig};

use crate::eval::schedule::{FrameSchedule, NothingShown};

/// Scenario flags. The grid is not among them: it is the weights'.
#[derive(Debug, Clone, Args)]
pub struct ScenarioArgs {
    #[command(flatten)]
    pub world: WorldArgs,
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
    pub fn sim_config(&self, grid: GridSpec) -> Result<SimConfig, WorldError> {
        self.world.validated_config(grid, ScannerConfig::default())
    }

    pub fn schedule(&self) -> Result<FrameSchedule, NothingShown> {
        FrameSchedule::new(self.shown, self.blanked)
    }
}
