//! What every multi-process integration test needs: the real binaries, a
//! pipeline of its own (unique instance and iceoryx2 prefix, so tests run in
//! parallel), children that die with the test, and no files left behind.
//!
//! Built on the launcher's own supervision ([`deeptrack::procs`]) and
//! naming ([`common::ipc`]), so the tests start processes exactly the way
//! the launcher does.

#![allow(dead_code)] // each test binary uses a different part

use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::ipc::{IpcConfig, remove_shm_files, shm_files};
use deeptrack::procs::Managed;

/// How to start a workspace binary built next to the test executable (see
/// [`deeptrack::procs::binary`]); panics with the command that builds it if
/// it is missing.
pub fn binary(name: &str) -> deeptrack::procs::Program {
    deeptrack::procs::binary(name).unwrap_or_else(|e| {
        panic!("{e:#}\n(for this test: cargo build --release -p {name}, then rerun it)")
    })
}

/// A private pipeline: `--instance` and `--iox2-prefix` no other test uses.
/// Dropping it removes `/dev/shm/<prefix>*`.
pub struct Pipeline {
    pub ipc: IpcConfig,
    pub prefix: String,
}

impl Pipeline {
    pub fn new(tag: &str) -> Self {
        static NEXT: AtomicUsize = AtomicUsize::new(0);
        let n = NEXT.fetch_add(1, Ordering::Relaxed);
        let unique = format!("{tag}_{}_{n}", std::process::id());
        let prefix = format!("dtt_{unique}_");
        Self {
            ipc: IpcConfig {
                instance: unique,
                prefix: Some(prefix.clone()),
            },
            prefix,
        }
    }

    /// The flags that put a process into this pipeline.
    pub fn args(&self) -> Vec<String> {
        vec![
            "--instance".into(),
            self.ipc.instance.clone(),
            "--iox2-prefix".into(),
            self.prefix.clone(),
        ]
    }

    /// The `/dev/shm` files of this pipeline, except iceoryx2's per-prefix
    /// node registry (`*.global_mgmt`, 16 bytes), which it keeps by design
    /// after a clean exit.
    pub fn leftover_shm(&self) -> Vec<String> {
        shm_files(&self.prefix)
            .expect("/dev/shm is readable")
            .into_iter()
            .filter(|f| !f.ends_with(".global_mgmt"))
            .collect()
    }
}

impl Drop for Pipeline {
    fn drop(&mut self) {
        remove_shm_files(&self.prefix).ok();
    }
}

/// A running child whose stderr lines are kept; killed (SIGTERM, then
/// SIGKILL) when dropped.
pub struct Child {
    pub process: Managed,
    lines: Arc<Mutex<Vec<String>>>,
}

impl Child {
    /// Starts the workspace binary `name` with `args`.
    pub fn spawn(name: &str, args: &[String]) -> Self {
        let lines = Arc::new(Mutex::new(Vec::new()));
        let sink = {
            let lines = Arc::clone(&lines);
            Arc::new(move |who: &str, line: &str| {
                eprintln!("[{who}] {line}");
                lines
                    .lock()
                    .expect("no panics while holding")
                    .push(line.to_string());
            })
        };
        let process =
            Managed::spawn(name, &binary(name), args, sink).unwrap_or_else(|e| panic!("{e:#}"));
        Self { process, lines }
    }

    /// Every stderr line so far.
    pub fn lines(&self) -> Vec<String> {
        self.lines.lock().expect("no panics while holding").clone()
    }

    /// Waits until a stderr line contains `needle`; panics after `timeout`
    /// (a bound against hanging, not a synchronisation delay).
    pub fn wait_for_line(&self, needle: &str, timeout: Duration) -> String {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(l) = self.lines().into_iter().find(|l| l.contains(needle)) {
                return l;
            }
            assert!(
                Instant::now() < deadline,
                "no stderr line containing {needle:?} within {timeout:?}; got {:?}",
                self.lines()
            );
            std::thread::sleep(Duration::from_millis(2));
        }
    }
}

/// A directory of its own under the system temp dir, removed when dropped.
pub struct ScratchDir {
    pub path: PathBuf,
}

impl ScratchDir {
    pub fn new(tag: &str) -> Self {
        static NEXT: AtomicUsize = AtomicUsize::new(0);
        let n = NEXT.fetch_add(1, Ordering::Relaxed);
        let path = std::env::temp_dir().join(format!("deeptrack-{tag}-{}-{n}", std::process::id()));
        let _ = std::fs::remove_dir_all(&path);
        std::fs::create_dir_all(&path).expect("the temp dir is writable");
        Self { path }
    }

    pub fn join(&self, name: &str) -> PathBuf {
        self.path.join(name)
    }
}

impl Drop for ScratchDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.path);
    }
}

/// Writes the deterministic untrained weights (`Params::init(grid, seed)`)
/// for `grid` to `path`: a real weight file whose outputs mean nothing.
pub fn write_untrained_weights(
    path: &std::path::Path,
    grid: &common::geometry::GridSpec,
    seed: u64,
) {
    let params = network::model::Params::init(grid, seed);
    let meta = network::weight_file::WeightFileMeta {
        iteration: 0,
        loss: 0.0,
        seed,
        positive_weight: 1.0,
        target_occupied: network::loss::TargetOccupied::Official,
        grid: *grid,
        note: "untrained (Params::init), written by a test".into(),
    };
    network::weight_file::save(path, &params, &meta).expect("the weights save");
}
