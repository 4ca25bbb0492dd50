//! Running pipelines found by their instance name alone.
//!
//! A launched pipeline (`deeptrack demo`) runs under an iceoryx2 prefix of
//! its own, so that it can remove every shared-memory file it made when it
//! stops (and those of a killed one, by pid), without touching anybody
//! else's. That private prefix would hide it from every other process, so
//! the launcher *registers* the instance: one small file,
//! `<tmp>/deeptrack-instances/<instance>`, saying which process runs it and
//! under which prefix. [`crate::ipc::IpcConfig`] built from the command line
//! without `--iox2-prefix` looks the instance up there, so `deeptrack view
//! --instance NAME` (and `topic`, `record`, `replay`, …) join the running
//! pipeline.
//!
//! An entry counts only while its process runs: the pid is checked in
//! `/proc` together with the process's start time (so a recycled pid is not
//! mistaken for the launcher), and the entry of a killed launcher is
//! ignored and replaced. Claiming is atomic (a complete file hard-linked
//! into place, which fails if the name is taken), so two launchers starting
//! on one instance at once cannot both win.

use std::io::ErrorKind;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// What the registry says about one running instance.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Registration {
    /// The instance name.
    pub instance: String,
    /// The process that runs it (the launcher).
    pub pid: u32,
    /// Its start time in clock ticks since boot (`/proc/<pid>/stat` field
    /// 22): tells the launcher from a later process that got its pid.
    pub start_time: u64,
    /// The iceoryx2 prefix its processes use.
    pub prefix: String,
}

/// Why an instance cannot be claimed.
#[derive(Debug, Error)]
pub enum ClaimError {
    /// Another live process runs the instance.
    #[error(
        "Unable to start the instance {:?} since it is running: pid {} started it (prefix {}); stop it or pick another --instance",
        .0.instance, .0.pid, .0.prefix
    )]
    Running(Registration),
    /// The name cannot be a file name in the registry.
    #[error(
        "Unable to register the instance {0:?} since an instance name must be non-empty, without '/', and not start with '.'"
    )]
    BadName(String),
    /// The registry directory or file cannot be written.
    #[error("Unable to register the instance in {} since {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// The registry directory: `<tmp>/deeptrack-instances`.
pub fn registry_dir() -> PathBuf {
    std::env::temp_dir().join("deeptrack-instances")
}

/// The start time of a live (not zombie) process, `None` if it is gone.
pub fn process_start_time(pid: u32) -> Option<u64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name (field 2) is in parentheses and may contain spaces.
    let (_, rest) = stat.rsplit_once(") ")?;
    let mut fields = rest.split_whitespace();
    if fields.next()? == "Z" {
        return None;
    }
    // `rest` starts at field 3 (state); field 22 is the start time.
    fields.nth(18)?.parse().ok()
}

impl Registration {
    /// Whether the process that registered is still the one running.
    pub fn alive(&self) -> bool {
        process_start_time(self.pid) == Some(self.start_time)
    }
}

fn entry_path(dir: &Path, instance: &str) -> Option<PathBuf> {
    let ok = !instance.is_empty() && !instance.contains(['/', '\0']) && !instance.starts_with('.');
    ok.then(|| dir.join(instance))
}

fn read_entry(path: &Path) -> Option<Registration> {
    let bytes = std::fs::read(path).ok()?;
    serde_json::from_slice(&bytes).ok()
}

/// The live registration of `instance` in `dir`, if any.
pub fn lookup_in(dir: &Path, instance: &str) -> Option<Registration> {
    read_entry(&entry_path(dir, instance)?).filter(Registration::alive)
}

/// The live registration of `instance`, if any.
pub fn lookup(instance: &str) -> Option<Registration> {
    lookup_in(&registry_dir(), instance)
}

/// Every live registration in `dir`, by instance name.
pub fn running_in(dir: &Path) -> Vec<Registration> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut found: Vec<Registration> = entries
        .flatten()
        .filter_map(|e| read_entry(&e.path()))
        .filter(Registration::alive)
        .collect();
    found.sort_by(|a, b| a.instance.cmp(&b.instance));
    found
}

/// Every live registration, by instance name.
pub fn running() -> Vec<Registration> {
    running_in(&registry_dir())
}

/// Removes the entries in `dir` whose process is gone (killed launchers
/// never remove their own); returns how many went. Best effort.
pub fn remove_dead_in(dir: &Path) -> usize {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return 0;
    };
    entries
        .flatten()
        .filter(|e| read_entry(&e.path()).is_some_and(|r| !r.alive()))
        .filter(|e| std::fs::remove_file(e.path()).is_ok())
        .count()
}

/// [`remove_dead_in`] the registry directory.
pub fn remove_dead() -> usize {
    remove_dead_in(&registry_dir())
}

/// This process's hold on an instance name; removes its entry when dropped.
#[derive(Debug)]
pub struct Claim {
    path: PathBuf,
    registration: Registration,
}

impl Claim {
    pub fn registration(&self) -> &Registration {
        &self.registration
    }
}

impl Drop for Claim {
    fn drop(&mut self) {
        // Only our own entry: never one that replaced it.
        if read_entry(&self.path).as_ref() == Some(&self.registration) {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

/// Registers this process as running `instance` under `prefix` in `dir`;
/// refuses while another live process holds the name. A dead holder's
/// entry is replaced.
pub fn claim_in(dir: &Path, instance: &str, prefix: &str) -> Result<Claim, ClaimError> {
    let path = entry_path(dir, instance).ok_or_else(|| ClaimError::BadName(instance.into()))?;
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| ClaimError::Io { path, source }
    };
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let pid = std::process::id();
    let registration = Registration {
        instance: instance.into(),
        pid,
        start_time: process_start_time(pid).unwrap_or(0),
        prefix: prefix.into(),
    };
    let json = serde_json::to_vec(&registration).expect("a registration serialises");
    let staged = dir.join(format!(".{instance}.{pid}.tmp"));
    std::fs::write(&staged, &json).map_err(io(&staged))?;
    let linked = loop {
        match std::fs::hard_link(&staged, &path) {
            Ok(()) => break Ok(()),
            Err(e) if e.kind() == ErrorKind::AlreadyExists => match read_entry(&path) {
                Some(holder) if holder.alive() => break Err(ClaimError::Running(holder)),
                // A dead holder's entry (or a torn one): replace it.
                _ => {
                    if let Err(e) = std::fs::remove_file(&path)
                        && e.kind() != ErrorKind::NotFound
                    {
                        break Err(io(&path)(e));
                    }
                }
            },
            Err(e) => break Err(io(&path)(e)),
        }
    };
    let _ = std::fs::remove_file(&staged);
    linked.map(|()| Claim { path, registration })
}

/// [`claim_in`] the registry directory.
pub fn claim(instance: &str, prefix: &str) -> Result<Claim, ClaimError> {
    claim_in(&registry_dir(), instance, prefix)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_live_claim_is_found_and_refuses_a_second_and_a_dead_one_is_replaced() {
        let dir =
            std::env::temp_dir().join(format!("deeptrack-registry-test-{}", std::process::id()));
        let claim = claim_in(&dir, "robot", "p_").unwrap();
        assert_eq!(
            lookup_in(&dir, "robot").as_ref(),
            Some(claim.registration())
        );
        assert_eq!(running_in(&dir), vec![claim.registration().clone()]);
        let e = claim_in(&dir, "robot", "q_").unwrap_err();
        let text = e.to_string();
        assert!(
            matches!(&e, ClaimError::Running(r) if r.pid == std::process::id())
                && text.contains(&format!("pid {}", std::process::id()))
                && text.contains("p_"),
            "{text}"
        );
        drop(claim);
        assert_eq!(lookup_in(&dir, "robot"), None);

        // The entry of a process that has exited (a killed launcher).
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let dead = child.id();
        child.wait().unwrap();
        let stale = Registration {
            instance: "robot".into(),
            pid: dead,
            start_time: 1,
            prefix: "old_".into(),
        };
        std::fs::write(dir.join("robot"), serde_json::to_vec(&stale).unwrap()).unwrap();
        assert_eq!(lookup_in(&dir, "robot"), None);
        assert!(running_in(&dir).is_empty());
        let claim = claim_in(&dir, "robot", "new_").unwrap();
        std::fs::write(dir.join("gone"), serde_json::to_vec(&stale).unwrap()).unwrap();
        assert_eq!(remove_dead_in(&dir), 1);
        assert!(!dir.join("gone").exists() && dir.join("robot").exists());
        assert_eq!(lookup_in(&dir, "robot").unwrap().prefix, "new_");
        drop(claim);
        assert!(matches!(
            claim_in(&dir, "a/b", "p_"),
            Err(ClaimError::BadName(_))
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
