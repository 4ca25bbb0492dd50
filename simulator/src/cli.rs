//! The simulated world's command-line flags, shared by every tool that
//! simulates, and the named presets.
//!
//! * `--world paper` (default): the paper's scenario, exactly as it always
//!   was — circles (or `--shape`) crossing an empty grid, the tool's own
//!   scanner flags, the grid flags' defaults (50 × 50 cells of 1 m).
//! * `--world people-indoor`: [`SimConfig::people_indoor`] — rooms,
//!   corridors and clutter, people and pairs walking at 0.3–1.8 m/s, the
//!   legtracker scanner (768 beams over 269.6°, 0.03–11 m, "0 = no
//!   return", dropouts and errors).
//!
//! * `--robot-motion drive`: the scanner drives through the world
//!   ([`crate::robot`]) at up to `--robot-speed` m/s and `--robot-turn-rate`
//!   rad/s, and each scan carries its odometry pose, optionally with
//!   `--odometry-noise` and `--odometry-drift`. The paper's world is in
//!   cells and steps: a step lasts a nominal 0.1 s
//!   ([`crate::robot::PAPER_STEP_HZ`]), so on its 1 m cells 1 m/s is 0.1
//!   cells per step and 1 rad/s is 5.7° per step; its defaults
//!   ([`DriveConfig::paper`]) are 5 cells/s (0.5 cells per step) and
//!   1 rad/s. The default, `off`, is the robot standing still, exactly as
//!   before.
//!
//! **The grid stays the grid flags'** (or the weights' for `eval`/`render`):
//! a preset does not change them, since the grid is the contract between
//! the simulator, the filter and the weights. Instead the people-indoor
//! world refuses cells too coarse for its people
//! ([`SimConfigError::CellsTooCoarse`], naming its grid: `--resolution 0.2
//! --grid-width 80 --grid-height 80 --robot-row 40 --robot-col 40`), so it
//! can never run silently at the paper's 1 m cells.

use common::geometry::GridSpec;
use thiserror::Error;

use common::scan::ScanError;

use crate::{
    DriveConfig, DriveConfigError, Motion, RobotMotion, ScannerConfig, ScannerConfigError,
    ShapeMode, SimConfig, SimConfigError,
};

common::named_values! {
    /// A named world.
    pub enum WorldPreset {
        /// The paper's scenario: objects crossing an empty grid.
        Paper => "paper",
        /// Rooms, corridors and clutter with people walking, seen by the
        /// legtracker scanner; needs cells of at most 0.212 m (its grid: 80x80
        /// cells of 0.2 m, robot at row 40, column 40).
        PeopleIndoor => "people-indoor",
    }
}

common::named_values! {
    /// A named scanner.
    pub enum ScannerPreset {
        /// The tool's own scanner flags (sim_process: --beams, --fov-deg; the
        /// others: 720 beams over 360°), REP 117 infinities, no dropouts.
        Paper => "paper",
        /// The legtracker recordings' device: 768 beams from -135° over 269.6°,
        /// 0.03-11 m, 0 for no return, 5% dropouts, 0.1% NaN errors.
        Legtracker => "legtracker",
    }
}

common::named_values! {
    /// How the robot moves.
    pub enum RobotMotionPreset {
        /// The scanner stands still at the grid's robot cell; scans carry
        /// no pose.
        Off => "off",
        /// The scanner drives through the world (straight runs, turns,
        /// stops; never into walls, boxes, people or the paper's objects)
        /// and each scan carries its odometry pose.
        Drive => "drive",
    }
}

/// The simulated world's flags, spelled the same by `sim_process`, the
/// trainer's simulator source and the launcher's `eval`/`render`.
#[derive(Debug, Clone, clap::Args)]
pub struct WorldArgs {
    /// The simulated world: `paper` (the paper's scenario) or
    /// `people-indoor` (walls, boxes and people; pass its grid:
    /// --resolution 0.2 --grid-width 80 --grid-height 80 --robot-row 40
    /// --robot-col 40).
    #[arg(long, value_enum, default_value_t = WorldPreset::Paper)]
    pub world: WorldPreset,
    /// Object shapes of the paper's world: circles (the paper), axis-aligned
    /// squares, or both [default: circle].
    #[arg(long, value_enum)]
    pub shape: Option<ShapeMode>,
    /// Probability in [0, 1] that a beam returns a uniformly random range
    /// (paper: 0.01).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub noise: f32,
    /// Fewest objects in the world; below it, arrivals are forced
    /// [default: 2; people-indoor: 1].
    #[arg(long, allow_negative_numbers = true)]
    pub min_objects: Option<usize>,
    /// Most objects in the world, at most 32 (a pair counts twice)
    /// [default: 12; people-indoor: 8].
    #[arg(long, allow_negative_numbers = true)]
    pub max_objects: Option<usize>,
    /// Scans per second of the people-indoor world, which turns its walking
    /// speeds (m/s) into metres per step [default: 7.5, the legtracker
    /// recordings' rate]. `sim_process` publishes at this rate unless its
    /// --rate-hz says otherwise.
    #[arg(long, allow_negative_numbers = true)]
    pub scan_hz: Option<f32>,
    /// Boxes per 100 m² of floor in the people-indoor world [default: 3].
    #[arg(long, allow_negative_numbers = true)]
    pub clutter: Option<f32>,
    /// Range of a person's radius in the people-indoor world, metres, as
    /// LO,HI [default: 0.15,0.35].
    #[arg(long, value_parser = parse_range)]
    pub person_radius: Option<(f32, f32)>,
    /// Range of a walking speed in the people-indoor world, metres per
    /// second, as LO,HI [default: 0.3,1.8].
    #[arg(long, value_parser = parse_range)]
    pub person_speed: Option<(f32, f32)>,
    /// Probability in [0, 1] that a beam returns no echo [default: the
    /// scanner's: 0 for paper, 0.05 for legtracker].
    #[arg(long, allow_negative_numbers = true)]
    pub dropout: Option<f32>,
    /// Probability in [0, 1] that a beam reports an error, NaN [default:
    /// the scanner's: 0 for paper, 0.001 for legtracker].
    #[arg(long, allow_negative_numbers = true)]
    pub error_rate: Option<f32>,
    /// The scanner [default: the world's: paper for paper, legtracker for
    /// people-indoor].
    #[arg(long, value_enum)]
    pub scanner: Option<ScannerPreset>,
    /// How the robot moves: `off` (stands still, scans carry no pose) or
    /// `drive` (drives through the world and publishes its odometry pose
    /// with each scan; truth stays in the current sensor frame).
    #[arg(long, value_enum, default_value_t = RobotMotionPreset::Off)]
    pub robot_motion: RobotMotionPreset,
    /// Top speed of the driving robot, m/s [default: 1; paper: 5 cells/s,
    /// i.e. 0.5 cells per step, since a step of the paper's world lasts a
    /// nominal 0.1 s (5 m/s on its 1 m cells)].
    #[arg(long, allow_negative_numbers = true)]
    pub robot_speed: Option<f32>,
    /// Top turn rate of the driving robot, rad/s [default: 1, which is
    /// 7.6° per step at 7.5 Hz and 5.7° per step in the paper's world's
    /// nominal 0.1 s step].
    #[arg(long, allow_negative_numbers = true)]
    pub robot_turn_rate: Option<f32>,
    /// Odometry noise of the driving robot: relative standard deviation of
    /// each step's distance and turn in the published pose (the scans and
    /// truth stay true) [default: 0].
    #[arg(long, allow_negative_numbers = true)]
    pub odometry_noise: Option<f32>,
    /// Odometry drift of the driving robot: heading bias of the published
    /// pose, rad per metre travelled, its sign drawn per episode
    /// [default: 0].
    #[arg(long, allow_negative_numbers = true)]
    pub odometry_drift: Option<f32>,
}

/// A flag that the chosen world (or robot motion) does not have.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("Unable to use {flag} with {setting} since {why}")]
pub struct WorldFlagError {
    pub flag: &'static str,
    /// The choice that lacks it, as typed: `--world paper`,
    /// `--robot-motion off`.
    pub setting: String,
    pub why: &'static str,
}

/// Why the world flags give no usable simulator configuration.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum WorldError {
    /// A flag the chosen world does not have.
    #[error(transparent)]
    Flag(#[from] WorldFlagError),
    /// The resulting configuration is invalid.
    #[error(transparent)]
    Config(#[from] SimConfigError),
}

/// The command-line flag behind a configuration error, for every role that
/// simulates; `beams` names the role's flags for the beam layout (the
/// trainer derives it from the grid, `sim_process` has `--beams`).
pub fn config_flag(e: &SimConfigError, beams: &'static str) -> &'static str {
    match e {
        SimConfigError::ObjectCounts { .. } => "--min-objects/--max-objects",
        SimConfigError::TooManyObjects(_) => "--max-objects",
        SimConfigError::Scanner(ScannerConfigError::Noise(_)) => "--noise",
        SimConfigError::Scanner(ScannerConfigError::Dropout(_)) => "--dropout",
        SimConfigError::Scanner(ScannerConfigError::ErrorRate(_)) => "--error-rate",
        SimConfigError::Scanner(ScannerConfigError::Geometry(ScanError::RangeLimits {
            ..
        }))
        | SimConfigError::Grid(_)
        | SimConfigError::CellsTooCoarse { .. } => {
            "--grid-width/--grid-height/--resolution/--robot-row/--robot-col"
        }
        SimConfigError::Scanner(ScannerConfigError::Geometry(_)) => beams,
        SimConfigError::People(_) => "--world/--scan-hz/--person-radius/--person-speed",
        SimConfigError::Structure(_) => "--world/--clutter",
        SimConfigError::Drive(DriveConfigError::Speed(_)) => "--robot-speed",
        SimConfigError::Drive(DriveConfigError::TurnRate(_)) => "--robot-turn-rate",
        SimConfigError::Drive(DriveConfigError::OdometryNoise(_)) => "--odometry-noise",
        SimConfigError::Drive(DriveConfigError::OdometryDrift(_)) => "--odometry-drift",
        SimConfigError::Drive(DriveConfigError::Length { .. }) => "--world/--robot-motion",
        // The rest are not on the command line: the chosen world's defaults,
        // which cannot fail.
        _ => "--world/--shape",
    }
}

/// `LO,HI` as two numbers (their order and sign are checked with the
/// rest of the configuration).
fn parse_range(s: &str) -> Result<(f32, f32), String> {
    let (lo, hi) = s
        .split_once(',')
        .ok_or_else(|| format!("{s:?} is not of the form LO,HI"))?;
    let number = |x: &str| {
        x.trim()
            .parse::<f32>()
            .map_err(|e| format!("{x:?} is not a number: {e}"))
    };
    Ok((number(lo)?, number(hi)?))
}

impl WorldArgs {
    /// The simulator configuration on `grid`; `scanner` (its noise set
    /// from `--noise`) is used by `--scanner paper`. Not yet validated: each
    /// caller names the flag at fault its own way ([`SimConfig::validate`]).
    pub fn sim_config(
        &self,
        grid: GridSpec,
        scanner: ScannerConfig,
    ) -> Result<SimConfig, WorldFlagError> {
        let refuse = |flag, why| WorldFlagError {
            flag,
            setting: format!("--world {}", self.world.name()),
            why,
        };
        let mut config = match self.world {
            WorldPreset::Paper => {
                if self.scan_hz.is_some() {
                    return Err(refuse(
                        "--scan-hz",
                        "its speeds are in cells per step, not metres per second",
                    ));
                }
                if self.clutter.is_some() {
                    return Err(refuse("--clutter", "it has no structure"));
                }
                if self.person_radius.is_some() || self.person_speed.is_some() {
                    return Err(refuse(
                        "--person-radius/--person-speed",
                        "it has no people (its sizes and speeds are in cells)",
                    ));
                }
                SimConfig {
                    grid,
                    shape: self.shape.unwrap_or(ShapeMode::Circle),
                    ..SimConfig::default()
                }
            }
            WorldPreset::PeopleIndoor => {
                if self.shape.is_some() {
                    return Err(refuse("--shape", "its people are circles"));
                }
                let mut config = SimConfig::people_indoor(grid);
                if let Motion::People(people) = &mut config.motion {
                    if let Some(hz) = self.scan_hz {
                        people.scan_hz = hz;
                    }
                    if let Some(clutter) = self.clutter {
                        people.structure.clutter_per_100m2 = clutter;
                    }
                    if let Some(radius) = self.person_radius {
                        people.radius_m = radius;
                    }
                    if let Some(speed) = self.person_speed {
                        people.speed_mps = speed;
                    }
                }
                config
            }
        };
        if let Some(n) = self.min_objects {
            config.min_objects = n;
        }
        if let Some(n) = self.max_objects {
            config.max_objects = n;
        }
        let world_scanner = match self.world {
            WorldPreset::Paper => ScannerPreset::Paper,
            WorldPreset::PeopleIndoor => ScannerPreset::Legtracker,
        };
        config.scanner = match self.scanner.unwrap_or(world_scanner) {
            ScannerPreset::Paper => scanner,
            ScannerPreset::Legtracker => ScannerConfig::legtracker(),
        };
        config.scanner.noise = self.noise;
        if let Some(p) = self.dropout {
            config.scanner.dropout = p;
        }
        if let Some(p) = self.error_rate {
            config.scanner.error_rate = p;
        }
        config.robot = self.robot_motion(&grid)?;
        Ok(config)
    }

    /// The robot motion of `--robot-motion` and its flags (refused with
    /// `off`, where the robot has no speed or odometry), on the defaults of
    /// the world ([`DriveConfig::paper`] scaled to `grid`'s cells, or
    /// [`DriveConfig::default`]).
    fn robot_motion(&self, grid: &GridSpec) -> Result<RobotMotion, WorldFlagError> {
        let flags = [
            ("--robot-speed", self.robot_speed),
            ("--robot-turn-rate", self.robot_turn_rate),
            ("--odometry-noise", self.odometry_noise),
            ("--odometry-drift", self.odometry_drift),
        ];
        match self.robot_motion {
            RobotMotionPreset::Off => match flags.iter().find(|(_, v)| v.is_some()) {
                Some(&(flag, _)) => Err(WorldFlagError {
                    flag,
                    setting: "--robot-motion off".to_string(),
                    why: "the robot stands still and its scans carry no pose (pass --robot-motion drive)",
                }),
                None => Ok(RobotMotion::Off),
            },
            RobotMotionPreset::Drive => {
                let d = match self.world {
                    WorldPreset::Paper => DriveConfig::paper(grid.resolution),
                    WorldPreset::PeopleIndoor => DriveConfig::default(),
                };
                Ok(RobotMotion::Drive(DriveConfig {
                    max_speed_mps: self.robot_speed.unwrap_or(d.max_speed_mps),
                    max_turn_rate: self.robot_turn_rate.unwrap_or(d.max_turn_rate),
                    odometry_noise: self.odometry_noise.unwrap_or(d.odometry_noise),
                    odometry_drift: self.odometry_drift.unwrap_or(d.odometry_drift),
                    ..d
                }))
            }
        }
    }

    /// The scan rate the world's motion is defined at: `--scan-hz` or the
    /// people-indoor default; `None` for the paper's world (speeds per step).
    pub fn scan_hz(&self) -> Option<f32> {
        match self.world {
            WorldPreset::Paper => None,
            WorldPreset::PeopleIndoor => Some(
                self.scan_hz
                    .unwrap_or(crate::PeopleConfig::default().scan_hz),
            ),
        }
    }

    /// [`Self::sim_config`], validated.
    pub fn validated_config(
        &self,
        grid: GridSpec,
        scanner: ScannerConfig,
    ) -> Result<SimConfig, WorldError> {
        let config = self.sim_config(grid, scanner)?;
        config.validate()?;
        Ok(config)
    }

    /// `(flag, value)` of every world setting that decides a training
    /// trajectory, for the trainer's recipe. The paper's world lists
    /// exactly what it always did (so its checkpoints still resume); other
    /// worlds add their name and settings.
    pub fn recipe(&self) -> Vec<(&'static str, String)> {
        let mut recipe = Vec::new();
        if self.world != WorldPreset::Paper {
            recipe.push(("world", self.world.name().to_string()));
        } else {
            recipe.push((
                "shape",
                self.shape.unwrap_or(ShapeMode::Circle).name().to_string(),
            ));
        }
        let preset = match self.world {
            WorldPreset::Paper => SimConfig::default(),
            WorldPreset::PeopleIndoor => SimConfig::people_indoor(GridSpec::default()),
        };
        recipe.extend([
            ("noise", self.noise.to_string()),
            (
                "min-objects",
                self.min_objects.unwrap_or(preset.min_objects).to_string(),
            ),
            (
                "max-objects",
                self.max_objects.unwrap_or(preset.max_objects).to_string(),
            ),
        ]);
        for (flag, value) in [
            ("scan-hz", self.scan_hz),
            ("clutter", self.clutter),
            ("dropout", self.dropout),
            ("error-rate", self.error_rate),
        ] {
            if let Some(v) = value {
                recipe.push((flag, v.to_string()));
            }
        }
        for (flag, range) in [
            ("person-radius", self.person_radius),
            ("person-speed", self.person_speed),
        ] {
            if let Some((lo, hi)) = range {
                recipe.push((flag, format!("{lo},{hi}")));
            }
        }
        if let Some(s) = self.scanner {
            recipe.push(("scanner", s.name().to_string()));
        }
        if self.robot_motion != RobotMotionPreset::Off {
            recipe.push(("robot-motion", self.robot_motion.name().to_string()));
        }
        for (flag, value) in [
            ("robot-speed", self.robot_speed),
            ("robot-turn-rate", self.robot_turn_rate),
            ("odometry-noise", self.odometry_noise),
            ("odometry-drift", self.odometry_drift),
        ] {
            if let Some(v) = value {
                recipe.push((flag, v.to_string()));
            }
        }
        recipe
    }
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;
    use crate::PEOPLE_INDOOR_GRID;

    #[derive(Debug, Parser)]
    struct Cli {
        #[command(flatten)]
        world: WorldArgs,
    }

    fn world(args: &[&str]) -> WorldArgs {
        Cli::try_parse_from(std::iter::once("sim").chain(args.iter().copied()))
            .unwrap()
            .world
    }

    #[test]
    fn the_default_is_the_papers_scenario_with_its_old_recipe() {
        let w = world(&[]);
        let config = w
            .validated_config(GridSpec::default(), ScannerConfig::default())
            .unwrap();
        assert_eq!(config, SimConfig::default());
        let recipe: Vec<_> = w
            .recipe()
            .into_iter()
            .map(|(k, v)| format!("{k}={v}"))
            .collect();
        assert_eq!(
            recipe,
            ["shape=circle", "noise=0", "min-objects=2", "max-objects=12"]
        );
        // The caller's scanner is the paper world's.
        let front = ScannerConfig::field_of_view(181, std::f32::consts::PI);
        let config = world(&["--shape", "mixed", "--noise", "0.01"])
            .sim_config(GridSpec::default(), front)
            .unwrap();
        assert_eq!(config.shape, ShapeMode::Mixed);
        assert_eq!(config.scanner.beam_count, 181);
        assert_eq!(config.scanner.noise, 0.01);
    }

    #[test]
    fn people_indoor_has_its_scanner_and_settings() {
        let w = world(&[
            "--world",
            "people-indoor",
            "--scan-hz",
            "10",
            "--clutter",
            "0",
            "--person-radius",
            "0.2,0.3",
            "--person-speed",
            "0.5, 1.5",
            "--dropout",
            "0.1",
        ]);
        let config = w
            .validated_config(PEOPLE_INDOOR_GRID, ScannerConfig::default())
            .unwrap();
        assert_eq!(
            config.scanner,
            ScannerConfig {
                dropout: 0.1,
                ..ScannerConfig::legtracker()
            }
        );
        let Motion::People(people) = config.motion else {
            panic!("{:?}", config.motion)
        };
        assert_eq!(people.scan_hz, 10.0);
        assert_eq!(people.structure.clutter_per_100m2, 0.0);
        assert_eq!(
            (people.radius_m, people.speed_mps),
            ((0.2, 0.3), (0.5, 1.5))
        );
        let keys: Vec<_> = w.recipe().into_iter().map(|(k, _)| k).collect();
        assert_eq!(
            keys,
            [
                "world",
                "noise",
                "min-objects",
                "max-objects",
                "scan-hz",
                "clutter",
                "dropout",
                "person-radius",
                "person-speed"
            ]
        );
        // The paper's scanner on request, and the legtracker one for the paper's world.
        let paper_scanner = world(&["--world", "people-indoor", "--scanner", "paper"])
            .sim_config(PEOPLE_INDOOR_GRID, ScannerConfig::default())
            .unwrap();
        assert_eq!(paper_scanner.scanner, ScannerConfig::default());
        let legtracker = world(&["--scanner", "legtracker"])
            .sim_config(GridSpec::default(), ScannerConfig::default())
            .unwrap();
        assert_eq!(legtracker.scanner, ScannerConfig::legtracker());
        assert_eq!(legtracker.motion, Motion::Crossing);
    }

    #[test]
    fn flags_the_world_lacks_and_coarse_cells_are_refused() {
        for (args, flag) in [
            (&["--scan-hz", "10"][..], "--scan-hz"),
            (&["--clutter", "2"][..], "--clutter"),
            (
                &["--person-speed", "1,2"][..],
                "--person-radius/--person-speed",
            ),
            (
                &["--world", "people-indoor", "--shape", "square"][..],
                "--shape",
            ),
        ] {
            let e = world(args)
                .sim_config(PEOPLE_INDOOR_GRID, ScannerConfig::default())
                .unwrap_err()
                .to_string();
            assert!(
                e.starts_with(&format!("Unable to use {flag} with --world")),
                "{e}"
            );
            assert!(e.contains(" since "), "{e}");
        }
        let coarse = world(&["--world", "people-indoor"])
            .validated_config(GridSpec::default(), ScannerConfig::default())
            .unwrap_err();
        assert!(
            matches!(
                coarse,
                WorldError::Config(SimConfigError::CellsTooCoarse { .. })
            ),
            "{coarse:?}"
        );
        let slow = world(&["--world", "people-indoor", "--scan-hz", "0"])
            .validated_config(PEOPLE_INDOOR_GRID, ScannerConfig::default())
            .unwrap_err();
        assert!(slow.to_string().contains("0 Hz"), "{slow}");
        let backwards = world(&["--world", "people-indoor", "--person-speed", "2,1"])
            .validated_config(PEOPLE_INDOOR_GRID, ScannerConfig::default())
            .unwrap_err()
            .to_string();
        assert!(
            backwards.starts_with("Unable to draw the speeds"),
            "{backwards}"
        );
        let bad_rate = world(&["--dropout", "1.5"])
            .validated_config(GridSpec::default(), ScannerConfig::default())
            .unwrap_err()
            .to_string();
        assert!(bad_rate.contains("dropout of 1.5"), "{bad_rate}");
        assert!(
            Cli::try_parse_from(["sim", "--person-radius", "0.2"]).is_err(),
            "a single number is not a range"
        );
    }
}
