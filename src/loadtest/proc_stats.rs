//! A process's resident memory and CPU time, read from `/proc` (Linux).

use std::path::PathBuf;

use thiserror::Error;

/// Errors of reading `/proc/<pid>/…`.
#[derive(Debug, Error)]
pub enum ProcStatsError {
    /// The file could not be read (the process has exited, or no `/proc`).
    #[error("Unable to read {path} since {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    /// The file did not have the expected layout.
    #[error("Unable to parse {path} since {what}")]
    Parse { path: PathBuf, what: &'static str },
}

/// `VmRSS` of `pid`, KiB.
pub fn rss_kb(pid: u32) -> Result<u64, ProcStatsError> {
    let path = PathBuf::from(format!("/proc/{pid}/status"));
    let text = read(&path)?;
    parse_rss_kb(&text).ok_or(ProcStatsError::Parse {
        path,
        what: "it has no VmRSS line",
    })
}

/// User + system CPU time of `pid` (all its threads), seconds.
pub fn cpu_seconds(pid: u32) -> Result<f64, ProcStatsError> {
    let path = PathBuf::from(format!("/proc/{pid}/stat"));
    let text = read(&path)?;
    let ticks = parse_cpu_ticks(&text).ok_or(ProcStatsError::Parse {
        path,
        what: "its utime/stime fields are missing",
    })?;
    // SAFETY: sysconf has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) }.max(1);
    Ok(ticks as f64 / hz as f64)
}

fn read(path: &std::path::Path) -> Result<String, ProcStatsError> {
    std::fs::read_to_string(path).map_err(|source| ProcStatsError::Read {
        path: path.to_path_buf(),
        source,
    })
}

/// The `VmRSS:   1234 kB` line of `/proc/<pid>/status`.
fn parse_rss_kb(status: &str) -> Option<u64> {
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|rest| rest.split_whitespace().next())
        .and_then(|n| n.parse().ok())
}

/// utime + stime (fields 14 and 15) of `/proc/<pid>/stat`. The command name
/// (field 2) is in parentheses and may hold spaces, so fields are counted
/// after its closing parenthesis.
fn parse_cpu_ticks(stat: &str) -> Option<u64> {
    let after_name = &stat[stat.rfind(')')? + 1..];
    let mut fields = after_name.split_whitespace().skip(11); // fields 3..=13
    let utime: u64 = fields.next()?.parse().ok()?;
    let stime: u64 = fields.next()?.parse().ok()?;
    Some(utime + stime)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rss_is_read_from_the_status_layout() {
        let status = "Name:\tfilter_process\nVmPeak:\t  99 kB\nVmRSS:\t   20480 kB\nThreads:\t3\n";
        assert_eq!(parse_rss_kb(status), Some(20480));
        assert_eq!(parse_rss_kb("Name: x\n"), None);
    }

    #[test]
    fn cpu_ticks_skip_a_command_name_with_spaces_and_parentheses() {
        // pid (comm) state ppid pgrp session tty tpgid flags minflt cminflt majflt cmajflt utime stime …
        let stat = "4242 (my (odd) proc) S 1 2 3 4 5 6 7 8 9 10 150 25 0 0 20 0";
        assert_eq!(parse_cpu_ticks(stat), Some(175));
        assert_eq!(parse_cpu_ticks("4242 (x) S 1 2"), None);
    }

    #[test]
    fn this_process_has_rss_and_cpu_time() {
        let pid = std::process::id();
        assert!(rss_kb(pid).unwrap() > 0);
        assert!(cpu_seconds(pid).unwrap() >= 0.0);
        let e = rss_kb(u32::MAX).unwrap_err().to_string();
        assert!(e.contains("Unable to read /proc/4294967295/status"), "{e}");
    }
}
