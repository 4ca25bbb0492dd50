//! `deeptrack view`: the live picture of a running pipeline in the terminal,
//! observation | prediction | truth side by side, with a status line.
//!
//! It is just another subscriber of `scan`, `occupancy` and `truth`: it
//! never publishes and never blocks a publisher (the topics drop the oldest
//! sample when a reader falls behind), so it cannot slow the filter. Each
//! wake-up drains every subscriber, keeps the last few messages of each
//! stream ([`state`]), and redraws at most `--max-fps` times a second with
//! the newest complete frame; intermediate frames are skipped, not queued.
//! The observation panel is decoded from the scan itself (the filter's own
//! decoder), so it shows what the filter was given.
//!
//! Without truth (a real scanner) the truth panel says "no truth"; without
//! a filter the prediction panel says "no occupancy", and a second in,
//! stderr says which of scan and occupancy nothing publishes on.

pub mod state;
pub mod term;

use std::io::Write as _;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Args;
use common::cli::GridArgs;
use common::geometry::GridSpec;
use common::grid::Observation;
use common::ipc::{IpcArgs, IpcConfig, PublisherWatch, Topic};
use common::msg::{OccupancyMsg, ScanMsg, TruthMsg};
use common::scan::{ScanDecoder, ScanGeometry};
use runtime::clock::now_ns;
use runtime::shutdown::Shutdown;

use state::{LiveState, OccupancyFrame};

/// Flags of `deeptrack view`.
#[derive(Debug, Clone, Args)]
pub struct ViewArgs {
    #[command(flatten)]
    pub ipc: IpcArgs,
    #[command(flatten)]
    pub remote: crate::remote::RemoteArgs,
    /// The grid scans are decoded onto until an occupancy or truth message
    /// says which grid the pipeline runs.
    #[command(flatten)]
    pub grid: GridArgs,
    /// Exit after this many occupancy messages (0 = until Ctrl-C).
    #[arg(long, default_value_t = 0)]
    pub frames: u64,
    /// Don't draw: print one status line every --status-interval (and one at
    /// exit) to stdout, the live occluded-cell F1 included.
    #[arg(long)]
    pub plain: bool,
    /// Seconds between --plain status lines.
    #[arg(long, default_value_t = 1.0)]
    pub status_interval: f64,
    /// Most redraws per second.
    #[arg(long, default_value_t = 20.0)]
    pub max_fps: f64,
    /// Frames the live occluded-cell F1 is computed over.
    #[arg(long, default_value_t = 100)]
    pub f1_window: usize,
    /// The drawn view's first line: what is watched (the demo says how to
    /// find it from another terminal there, since the view hides its
    /// stderr).
    #[arg(skip)]
    pub header: String,
}

/// Puts the terminal back (colours, cursor, main screen) however the view
/// ends: normal exit, error, Ctrl-C (the loop stops on the flag) or panic.
struct TerminalGuard;

impl TerminalGuard {
    fn enter() -> Self {
        let mut stdout = std::io::stdout();
        let _ = stdout.write_all(term::ENTER.as_bytes());
        let _ = stdout.flush();
        Self
    }
}

impl Drop for TerminalGuard {
    fn drop(&mut self) {
        let mut stdout = std::io::stdout();
        let _ = stdout.write_all(term::LEAVE.as_bytes());
        let _ = stdout.flush();
    }
}

/// The grid a message says the pipeline runs, if valid.
fn grid_of(geometry: &common::msg::GridGeometry) -> Option<GridSpec> {
    geometry.spec().ok()
}

/// Scans decoded for the view: one decoder, rebuilt when the grid changes
/// (the scan geometry it adopts by itself).
struct Decoder {
    decoder: Option<ScanDecoder>,
    /// Scans that could not be decoded.
    bad: u64,
}

impl Decoder {
    fn decode(&mut self, grid: &GridSpec, msg: &ScanMsg) -> Option<Observation> {
        if self.decoder.as_ref().is_none_or(|d| d.grid() != grid) {
            self.decoder = ScanDecoder::new(grid, &ScanGeometry::from(msg)).ok();
        }
        let mut obs = Observation::empty(grid);
        match self.decoder.as_mut().map(|d| d.decode_msg(msg, &mut obs)) {
            Some(Ok(())) => Some(obs),
            _ => {
                self.bad += 1;
                None
            }
        }
    }
}

impl ViewArgs {
    /// The view's defaults for the pipeline `ipc` (as the demo shows it).
    pub fn for_pipeline(ipc: &IpcConfig) -> Self {
        #[derive(clap::Parser)]
        struct Wrapper {
            #[command(flatten)]
            args: ViewArgs,
        }
        let mut argv = vec![
            "view".to_string(),
            "--instance".into(),
            ipc.instance.clone(),
        ];
        if let Some(p) = &ipc.prefix {
            argv.extend(["--iox2-prefix".into(), p.clone()]);
        }
        <Wrapper as clap::Parser>::parse_from(argv).args
    }

    /// The header: as given, else the instance watched.
    fn header(&self) -> String {
        if self.header.is_empty() {
            format!("deeptrack view: instance {}", self.ipc.instance)
        } else {
            self.header.clone()
        }
    }
}

/// `deeptrack view`: until Ctrl-C or `--frames`.
pub fn run(mut args: ViewArgs) -> Result<()> {
    let shutdown = Shutdown::install().context("Unable to install the signal handlers")?;
    let topics = [Topic::Scan, Topic::Occupancy, Topic::Truth];
    let _mirror = crate::remote::Mirror::start(&args.remote, &topics, &mut args.ipc)?;
    if let (Some(endpoint), Some(robot), true) = (
        &args.remote.zenoh,
        &args.remote.robot,
        args.header.is_empty(),
    ) {
        args.header = format!("deeptrack view: robot {robot} through Zenoh at {endpoint}");
    }
    watch(&args, &mut || Ok(!shutdown.requested()))
}

/// The view loop. `keep_going` is asked at every wake-up (at least every
/// 50 ms): `Ok(false)` ends the view, an error ends it and is returned
/// (the terminal is restored either way).
pub fn watch(args: &ViewArgs, keep_going: &mut dyn FnMut() -> Result<bool>) -> Result<()> {
    for (flag, value) in [
        ("--max-fps", args.max_fps),
        ("--status-interval", args.status_interval),
    ] {
        anyhow::ensure!(
            value.is_finite() && value > 0.0,
            "Unable to run the view with {flag} {value} since it must be a positive number"
        );
    }
    let header = args.header();
    let grid = args.grid.spec()?;
    let cfg = IpcConfig::from(&args.ipc);
    let node = cfg.node("deeptrack_view")?;
    let scans = cfg.subscriber::<ScanMsg>(&node)?;
    let truths = cfg.subscriber::<TruthMsg>(&node)?;
    let occupancies = cfg.subscriber::<OccupancyMsg>(&node)?;
    // Woken by the filter's answers; scans and truth are drained on the way.
    let listener = cfg.listener(&node, Topic::Occupancy)?;
    // Says so when nothing scans or nothing filters, a second in.
    let mut scan_watch = PublisherWatch::<ScanMsg>::new(&cfg);
    let mut occupancy_watch = PublisherWatch::<OccupancyMsg>::new(&cfg);
    let (mut any_scan, mut any_occupancy) = (false, false);

    let guard = (!args.plain).then(TerminalGuard::enter);
    let mut state = LiveState::new(grid, args.f1_window);
    let mut decoder = Decoder {
        decoder: None,
        bad: 0,
    };
    let redraw_every = Duration::from_secs_f64(1.0 / args.max_fps);
    let status_interval = Duration::from_secs_f64(args.status_interval);
    let mut last_draw = Instant::now() - redraw_every;
    let mut last_status = Instant::now();
    let mut screen = String::new();
    let done = |state: &LiveState| args.frames > 0 && state.frames >= args.frames;
    while !done(&state) && keep_going()? {
        let now = Instant::now();
        while let Some(sample) = scans.receive().context("Unable to receive a scan")? {
            any_scan = true;
            let grid = *state.grid();
            if let Some(obs) = decoder.decode(&grid, &sample) {
                state.add_scan((sample.seq, sample.stamp_ns), obs);
            }
        }
        while let Some(sample) = truths.receive().context("Unable to receive truth")? {
            if let Some(g) = grid_of(&sample.geometry) {
                state.set_grid(g);
                let cells = sample.cells[..g.cells()].to_vec();
                state.add_truth((sample.seq, sample.stamp_ns), cells, now);
            }
        }
        while let Some(sample) = occupancies
            .receive()
            .context("Unable to receive occupancy")?
        {
            any_occupancy = true;
            if let Some(g) = grid_of(&sample.geometry) {
                state.set_grid(g);
                let frame = OccupancyFrame::new(
                    sample.probabilities[..g.cells()].to_vec(),
                    sample.weights_version,
                    sample.compute_ns,
                    now_ns().saturating_sub(sample.scan_stamp_ns),
                );
                state.add_occupancy((sample.seq, sample.scan_stamp_ns), frame);
            }
            if done(&state) {
                break;
            }
        }
        let now = Instant::now();
        if args.plain {
            if now.duration_since(last_status) >= status_interval {
                runtime::out_line!("view: {}", state.status(now))?;
                last_status = now;
            }
        } else if now.duration_since(last_draw) >= redraw_every && state.take_dirty() {
            let shown = state.shown(now);
            let status = format!(
                "{}  bad_scans={}  (Ctrl-C quits)",
                state.status(now),
                decoder.bad
            );
            let size = term::TermSize::of_stdout();
            term::draw(
                state.grid(),
                &shown.panels,
                &header,
                &status,
                size,
                &mut screen,
            );
            runtime::log::write_stdout(format_args!("{screen}"))?;
            last_draw = now;
        }
        if done(&state) {
            break;
        }
        scan_watch.check(&node, any_scan)?;
        occupancy_watch.check(&node, any_occupancy)?;
        // A signal (Ctrl-C) interrupts the wait; `keep_going` then sees it.
        common::ipc::wait_for_notification(&listener, redraw_every.min(Duration::from_millis(50)))
            .context("Unable to wait for a notification")?;
    }
    drop(guard);
    runtime::out_line!(
        "view: {} bad_scans={}",
        state.status(Instant::now()),
        decoder.bad
    )?;
    Ok(())
}
