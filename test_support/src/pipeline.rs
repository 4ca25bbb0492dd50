//! Names no other test uses: private pipelines and scratch directories,
//! both removed when dropped.

use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};

use common::ipc::{IpcConfig, remove_shm_files, shm_files};

/// `TAG_PID_N`: unique across the test binaries running at once (the pid)
/// and within one (a counter).
pub fn unique_name(tag: &str) -> String {
    static NEXT: AtomicUsize = AtomicUsize::new(0);
    let n = NEXT.fetch_add(1, Ordering::Relaxed);
    format!("{tag}_{}_{n}", std::process::id())
}

/// A private pipeline: `--instance` and `--iox2-prefix` no other test uses.
/// Dropping it removes `/dev/shm/<prefix>*`.
pub struct Pipeline {
    pub ipc: IpcConfig,
    pub prefix: String,
}

impl Pipeline {
    pub fn new(tag: &str) -> Self {
        let unique = unique_name(tag);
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
        self.args_for(&self.ipc.instance)
    }

    /// The flags that put a process into `instance` on this pipeline's
    /// prefix: one of several instances (robots) that share the prefix,
    /// which alone keeps them apart from other tests.
    pub fn args_for(&self, instance: &str) -> Vec<String> {
        vec![
            "--instance".into(),
            instance.to_string(),
            "--iox2-prefix".into(),
            self.prefix.clone(),
        ]
    }

    /// The configuration of `instance` on this pipeline's prefix ([`Pipeline::args_for`]).
    pub fn ipc_for(&self, instance: &str) -> IpcConfig {
        IpcConfig {
            instance: instance.to_string(),
            prefix: Some(self.prefix.clone()),
        }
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

/// A directory of its own under the system temp dir, removed when dropped.
pub struct ScratchDir {
    pub path: PathBuf,
}

impl ScratchDir {
    pub fn new(tag: &str) -> Self {
        let path = std::env::temp_dir().join(format!("deeptrack-{}", unique_name(tag)));
        let _ = std::fs::remove_dir_all(&path);
        std::fs::create_dir_all(&path).expect("the temp dir is writable");
        Self { path }
    }

    pub fn join(&self, name: &str) -> PathBuf {
        self.path.join(name)
    }

    /// [`ScratchDir::join`] as a command-line argument.
    pub fn arg(&self, name: &str) -> String {
        self.join(name).to_string_lossy().into_owned()
    }
}

impl Drop for ScratchDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.path);
    }
}
