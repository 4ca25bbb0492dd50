//! The command line and its validation into a [`Plan`].

use anyhow::{Result, anyhow};
use clap::Parser;
use common::cli::{GridArgs, grid_flags};
use common::ipc::{IpcArgs, IpcConfig};
use simulator::cli::{WorldArgs, config_flag};
use simulator::{ScannerConfig, SimConfig};

/// The simulated world and laser scanner of deeptrack: publishes `scan` (raw
/// ranges, as a real scanner would) and `truth` (the ground-truth occupancy
/// grid and object list) on deeptrack/INSTANCE/scan and deeptrack/INSTANCE/truth
/// at a steady rate.
///
/// Distances are in metres (sizes of the grid in cells of --resolution
/// metres), angles in degrees on the command line, time in seconds.
#[derive(Debug, Parser)]
#[command(version)]
pub struct Cli {
    #[command(flatten)]
    pub config: common::config::ConfigArgs,

    #[command(flatten)]
    pub ipc: IpcArgs,

    #[command(flatten)]
    pub grid: GridArgs,

    /// Scans published per second, Hz. Steps are paced to absolute
    /// deadlines (step k at start + k/RATE); from 1000 Hz up the last 100 µs
    /// before each deadline are spun [default: 10]. With --world
    /// people-indoor the default is its --scan-hz, so people walk in real time.
    #[arg(long, allow_negative_numbers = true)]
    pub rate_hz: Option<f64>,

    /// Seed of the first episode; episode e > 0 uses a seed derived from it
    /// (see --episode-steps). The same seed gives the same scans and truth.
    #[arg(long, allow_negative_numbers = true, default_value_t = 0)]
    pub seed: u64,

    #[command(flatten)]
    pub world: WorldArgs,

    /// Steps to publish before exiting; 0 = until SIGINT/SIGTERM.
    #[arg(long, allow_negative_numbers = true, default_value_t = 0)]
    pub steps: u64,

    /// Steps per episode: every N steps a new world starts (new derived
    /// seed, next episode id, reset flag on its first scan); 0 = one endless
    /// episode.
    #[arg(long, allow_negative_numbers = true, default_value_t = 0)]
    pub episode_steps: u64,

    /// Number of laser beams, 1..=2048.
    #[arg(long, allow_negative_numbers = true, default_value_t = 720)]
    pub beams: usize,

    /// Field of view, degrees, centred on the robot's forward (+x) axis. 360
    /// is a full circle starting straight behind (-180°) with no repeated
    /// bearing; less spreads the beams from -FOV/2 to +FOV/2 inclusive.
    #[arg(long, default_value_t = 360.0, allow_negative_numbers = true)]
    pub fov_deg: f32,

    /// Seconds between status lines on stderr.
    #[arg(long, default_value_t = 2.0, allow_negative_numbers = true)]
    pub status_interval: f64,
}

/// A validated run.
#[derive(Debug, Clone)]
pub struct Plan {
    pub ipc: IpcConfig,
    pub sim: SimConfig,
    pub rate_hz: f64,
    pub seed: u64,
    pub steps: u64,
    pub episode_steps: u64,
    pub status_interval_s: f64,
}

/// "Unable to start since --ARG is invalid: WHY": every error names the flag.
fn invalid(flag: &str, why: impl std::fmt::Display) -> anyhow::Error {
    anyhow!("Unable to start since {flag} is invalid: {why}")
}

impl Cli {
    /// Checks every argument; the error names the flag at fault.
    pub fn plan(&self) -> Result<Plan> {
        let rate_hz = self
            .rate_hz
            .or(self.world.scan_hz().map(f64::from))
            .unwrap_or(10.0);
        if !(rate_hz.is_finite() && rate_hz > 0.0) {
            return Err(invalid(
                "--rate-hz",
                format!("{rate_hz} is not a positive, finite number of scans per second"),
            ));
        }
        if !(self.status_interval.is_finite() && self.status_interval > 0.0) {
            return Err(invalid(
                "--status-interval",
                format!(
                    "{} is not a positive, finite number of seconds",
                    self.status_interval
                ),
            ));
        }
        if !(self.fov_deg.is_finite() && self.fov_deg > 0.0 && self.fov_deg <= 360.0) {
            return Err(invalid(
                "--fov-deg",
                format!("{} is not within (0, 360] degrees", self.fov_deg),
            ));
        }
        let grid = self.grid.spec().map_err(|e| invalid(grid_flags(&e), e))?;
        let sim = self.world.sim_config(
            grid,
            ScannerConfig::field_of_view(self.beams, self.fov_deg.to_radians()),
        )?;
        sim.validate()
            .map_err(|e| invalid(config_flag(&e, "--beams/--fov-deg"), e))?;
        Ok(Plan {
            ipc: IpcConfig::from(&self.ipc),
            sim,
            rate_hz,
            seed: self.seed,
            steps: self.steps,
            episode_steps: self.episode_steps,
            status_interval_s: self.status_interval,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use simulator::ShapeMode;

    fn parse(extra: &[&str]) -> Cli {
        Cli::try_parse_from(std::iter::once("sim_process").chain(extra.iter().copied())).unwrap()
    }

    #[test]
    fn defaults_are_the_papers_scenario() {
        let plan = parse(&[]).plan().unwrap();
        assert_eq!(plan.sim, SimConfig::default());
        assert_eq!(plan.rate_hz, 10.0);
    }

    #[test]
    fn people_indoor_paces_at_its_scan_rate() {
        let grid = [
            "--world",
            "people-indoor",
            "--resolution",
            "0.2",
            "--grid-width",
            "80",
            "--grid-height",
            "80",
            "--robot-row",
            "40",
            "--robot-col",
            "40",
        ];
        let plan = parse(&grid).plan().unwrap();
        assert_eq!(plan.rate_hz, 7.5);
        assert_eq!(plan.sim.scanner.beam_count, 768);
        let faster = [&grid[..], &["--scan-hz", "10"]].concat();
        assert_eq!(parse(&faster).plan().unwrap().rate_hz, 10.0);
        let paced = [&grid[..], &["--rate-hz", "20"]].concat();
        assert_eq!(parse(&paced).plan().unwrap().rate_hz, 20.0);
        // On the paper's grid the error names the grid flags.
        let e = parse(&grid[..2]).plan().unwrap_err().to_string();
        assert!(e.contains("--resolution") && e.contains("0.2 m"), "{e}");
    }

    #[test]
    fn every_bad_value_names_its_flag() {
        let cases: &[(&[&str], &str)] = &[
            (&["--rate-hz", "0"], "--rate-hz"),
            (&["--rate-hz", "inf"], "--rate-hz"),
            (&["--rate-hz", "NaN"], "--rate-hz"),
            (&["--noise", "1.5"], "--noise"),
            (&["--noise", "-0.1"], "--noise"),
            (&["--dropout", "2"], "--dropout"),
            (&["--error-rate", "-1"], "--error-rate"),
            (
                &["--min-objects", "5", "--max-objects", "4"],
                "--min-objects",
            ),
            (&["--max-objects", "33"], "--max-objects"),
            (&["--beams", "0"], "--beams"),
            (&["--beams", "5000"], "--beams"),
            (&["--fov-deg", "400"], "--fov-deg"),
            (&["--grid-width", "0"], "--grid-width"),
            (&["--resolution=-1"], "--resolution"),
            (&["--robot-row", "50"], "--robot-row"),
            (&["--status-interval", "0"], "--status-interval"),
        ];
        for (args, flag) in cases {
            let e = parse(args).plan().unwrap_err().to_string();
            assert!(e.contains(flag), "{args:?}: {e}");
            assert!(!e.contains('\n'), "{e}");
        }
    }

    #[test]
    fn partial_field_of_view_is_centred_forward() {
        let plan = parse(&["--beams", "181", "--fov-deg", "180", "--shape", "mixed"])
            .plan()
            .unwrap();
        let s = plan.sim.scanner;
        assert_eq!(s.beam_count, 181);
        assert!((s.angle_min + std::f32::consts::FRAC_PI_2).abs() < 1e-6);
        assert!((s.angle_increment - 1f32.to_radians()).abs() < 1e-6);
        assert_eq!(plan.sim.shape, ShapeMode::Mixed);
    }
}
