//! Real-time setup of the calling thread: pin to a core, try SCHED_FIFO and
//! mlockall. Each process that runs a hot loop (the filter's step thread,
//! the trainer, the benchmarks) calls [`prepare_current_thread`] once; what
//! the system refuses is reported once and the process carries on, because
//! a deployment without the privilege still works, only with worse tails.

/// What [`prepare_current_thread`] managed to do.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RtReport {
    /// The core the thread is pinned to, if pinning worked.
    pub pinned_core: Option<usize>,
    /// SCHED_FIFO priority, if granted.
    pub fifo_priority: Option<i32>,
    /// Whether all current and future pages are locked in memory.
    pub memory_locked: bool,
    /// One line per refusal, for the caller to log once.
    pub refusals: Vec<String>,
}

/// Options for [`prepare_current_thread`].
#[derive(Debug, Clone, Copy, Default)]
pub struct RtRequest {
    /// Core to pin to (`None` = leave the affinity alone).
    pub core: Option<usize>,
    /// SCHED_FIFO priority to ask for (`None` = stay SCHED_OTHER).
    pub fifo_priority: Option<i32>,
    /// Lock all pages (mlockall) so the loop never page-faults.
    pub lock_memory: bool,
}

/// The kernel's real-time throttling: `(runtime_us, period_us)` from
/// `/proc/sys/kernel/sched_rt_runtime_us` and `sched_rt_period_us`, or `None`
/// when it is off (runtime −1) or cannot be read. With it on, SCHED_FIFO
/// threads that never sleep are stalled for `period − runtime` every period.
pub fn rt_throttling() -> Option<(i64, i64)> {
    let read = |name: &str| -> Option<i64> {
        std::fs::read_to_string(format!("/proc/sys/kernel/{name}"))
            .ok()?
            .trim()
            .parse()
            .ok()
    };
    let runtime = read("sched_rt_runtime_us")?;
    let period = read("sched_rt_period_us")?;
    (runtime >= 0 && runtime < period).then_some((runtime, period))
}

/// Applies `req` to the calling thread.
pub fn prepare_current_thread(req: RtRequest) -> RtReport {
    let mut report = RtReport {
        pinned_core: None,
        fifo_priority: None,
        memory_locked: false,
        refusals: Vec::new(),
    };
    if let Some(core) = req.core {
        let ids = core_affinity::get_core_ids().unwrap_or_default();
        match ids.iter().find(|c| c.id == core) {
            Some(id) if core_affinity::set_for_current(*id) => report.pinned_core = Some(core),
            Some(_) => report.refusals.push(format!(
                "Unable to pin to core {core} since the system refused"
            )),
            None => report.refusals.push(format!(
                "Unable to pin to core {core} since this machine has cores {:?}",
                core_ids()
            )),
        }
    }
    if let Some(prio) = req.fifo_priority {
        let param = libc::sched_param {
            sched_priority: prio,
        };
        // SAFETY: plain syscall on the calling thread with a valid parameter struct.
        let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
        if rc == 0 {
            report.fifo_priority = Some(prio);
        } else {
            report.refusals.push(format!(
                "Unable to use SCHED_FIFO priority {prio} since {}",
                std::io::Error::last_os_error()
            ));
        }
    }
    if req.lock_memory {
        // SAFETY: plain syscall without pointers.
        let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
        if rc == 0 {
            report.memory_locked = true;
        } else {
            report.refusals.push(format!(
                "Unable to lock memory (mlockall) since {}",
                std::io::Error::last_os_error()
            ));
        }
    }
    report
}

/// Makes mappings created from now on locked as their pages are touched
/// instead of all at once when mapped (`mlockall(MCL_FUTURE | MCL_ONFAULT)`;
/// what is mapped already stays locked and resident). Called by a hot loop
/// once its own buffers and ports exist: what it maps later is another
/// process's shared memory — a scanner publisher's data segment, mapped on
/// the first scan it sends, is 4.4 MB, and prefaulting that took the step
/// that received the first scan 3 ms here and 12 ms on CI, over the 10 ms
/// budget. Touched on fault, a scan costs a minor fault per new page instead
/// (the pages are resident already: the publisher wrote them).
///
/// Fails where `MCL_ONFAULT` is unknown (Linux before 4.4); future mappings
/// then stay prefaulted.
pub fn lock_later_mappings_on_fault() -> std::io::Result<()> {
    // SAFETY: plain syscall without pointers. MCL_FUTURE without MCL_CURRENT
    // leaves the existing mappings' locks as they are.
    let rc = unsafe { libc::mlockall(libc::MCL_FUTURE | libc::MCL_ONFAULT) };
    match rc {
        0 => Ok(()),
        _ => Err(std::io::Error::last_os_error()),
    }
}

/// The ids of the cores this process may be pinned to (its affinity
/// mask's), ascending; what a `--core` is checked against before a process
/// starts.
pub fn core_ids() -> Vec<usize> {
    let mut ids: Vec<usize> = core_affinity::get_core_ids()
        .unwrap_or_default()
        .iter()
        .map(|c| c.id)
        .collect();
    ids.sort_unstable();
    ids
}

/// Number of cores this process may run on.
pub fn core_count() -> usize {
    core_affinity::get_core_ids().map_or(1, |v| v.len().max(1))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pinning_to_a_missing_core_is_refused_not_fatal() {
        let r = std::thread::spawn(|| {
            prepare_current_thread(RtRequest {
                core: Some(10_000),
                ..Default::default()
            })
        })
        .join()
        .unwrap();
        assert_eq!(r.pinned_core, None);
        assert!(r.refusals[0].contains("core 10000"), "{:?}", r.refusals);
    }

    #[test]
    fn pinning_to_core_zero_works() {
        let r = std::thread::spawn(|| {
            prepare_current_thread(RtRequest {
                core: Some(0),
                ..Default::default()
            })
        })
        .join()
        .unwrap();
        assert_eq!(r.pinned_core, Some(0), "{:?}", r.refusals);
    }

    #[test]
    fn rt_throttling_reports_what_proc_says() {
        let read = |n: &str| std::fs::read_to_string(format!("/proc/sys/kernel/{n}")).ok();
        match (read("sched_rt_runtime_us"), read("sched_rt_period_us")) {
            (Some(r), Some(p)) => {
                let (r, p): (i64, i64) = (r.trim().parse().unwrap(), p.trim().parse().unwrap());
                let expected = (r >= 0 && r < p).then_some((r, p));
                assert_eq!(rt_throttling(), expected);
            }
            _ => assert_eq!(rt_throttling(), None),
        }
    }

    /// The child half of the test below: locks memory the way the filter's
    /// step thread does (`on_fault` after setup, or not), maps 8 MiB and
    /// prints how many of its pages are resident before anything touches
    /// them.
    fn resident_pages_of_a_fresh_mapping(on_fault: bool) -> String {
        let locked = prepare_current_thread(RtRequest {
            lock_memory: true,
            ..Default::default()
        });
        if !locked.memory_locked {
            return format!("refused {:?}", locked.refusals);
        }
        if on_fault && let Err(e) = lock_later_mappings_on_fault() {
            return format!("refused {e}");
        }
        const LEN: usize = 8 << 20;
        let page = 4096;
        // SAFETY: an anonymous private mapping checked for failure, and a
        // residency vector of one byte per page as mincore requires.
        let resident = unsafe {
            let map = libc::mmap(
                std::ptr::null_mut(),
                LEN,
                libc::PROT_READ | libc::PROT_WRITE,
                libc::MAP_PRIVATE | libc::MAP_ANONYMOUS,
                -1,
                0,
            );
            assert_ne!(map, libc::MAP_FAILED);
            let mut vec = vec![0u8; LEN / page];
            assert_eq!(libc::mincore(map, LEN, vec.as_mut_ptr()), 0);
            vec.iter().filter(|&&b| b & 1 == 1).count()
        };
        format!("resident {resident} of {}", LEN / page)
    }

    /// mlockall is process-wide, so each case runs in a child process (this
    /// test binary, running only this test, told the case by an env var).
    #[test]
    fn later_mappings_are_prefaulted_unless_locked_on_fault() {
        const CASE: &str = "DEEPTRACK_RT_TEST_CASE";
        if let Ok(case) = std::env::var(CASE) {
            println!(
                "@{}@",
                resident_pages_of_a_fresh_mapping(case == "on_fault")
            );
            return;
        }
        let run = |case: &str| {
            let out = std::process::Command::new(std::env::current_exe().unwrap())
                .args([
                    "--exact",
                    "rt::tests::later_mappings_are_prefaulted_unless_locked_on_fault",
                    "--nocapture",
                    "--test-threads",
                    "1",
                ])
                .env(CASE, case)
                .output()
                .unwrap();
            let text = String::from_utf8_lossy(&out.stdout).to_string();
            assert!(out.status.success(), "{text}");
            text.split('@').nth(1).unwrap_or_default().to_string()
        };
        let (prefaulted, on_fault) = (run("prefault"), run("on_fault"));
        if prefaulted.starts_with("refused") {
            // No privilege to lock memory here: the filter runs without it too.
            eprintln!("memory locking refused, nothing to compare: {prefaulted}");
            return;
        }
        assert_eq!(prefaulted, "resident 2048 of 2048", "MCL_FUTURE prefaults");
        assert_eq!(on_fault, "resident 0 of 2048", "MCL_ONFAULT does not");
    }
}
