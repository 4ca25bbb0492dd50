//! Clean shutdown on SIGINT/SIGTERM, one mechanism for every process.
//!
//! iceoryx2's own signal handling is disabled on every node
//! (`common::ipc::IpcConfig::node`): it installs its handler lazily and its
//! "last signal" is consumed by whichever thread asks first, which does not
//! fit a process with a step thread and a monitor thread. Instead the
//! handlers set one flag that every loop reads with a relaxed atomic load —
//! no syscall on the hot path.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// A cloneable "stop now" flag, set by SIGINT/SIGTERM or by [`Shutdown::request`].
#[derive(Debug, Clone, Default)]
pub struct Shutdown {
    flag: Arc<AtomicBool>,
}

impl Shutdown {
    /// Installs SIGINT and SIGTERM handlers that set the flag.
    pub fn install() -> std::io::Result<Self> {
        let s = Self::default();
        for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
            signal_hook::flag::register(sig, Arc::clone(&s.flag))?;
        }
        Ok(s)
    }

    /// True once a stop was requested.
    #[inline]
    pub fn requested(&self) -> bool {
        self.flag.load(Ordering::Relaxed)
    }

    /// Requests a stop from inside the process (e.g. `--steps` reached, a fatal error).
    pub fn request(&self) {
        self.flag.store(true, Ordering::Relaxed);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sigterm_sets_the_flag() {
        let s = Shutdown::install().unwrap();
        assert!(!s.requested());
        // SAFETY: raising a signal whose handler was just installed.
        unsafe { libc::raise(libc::SIGTERM) };
        assert!(s.requested());
    }
}
