//! The one clock every message stamp uses, and the CPU-time clock the
//! benchmarks measure with.

/// `CLOCK_MONOTONIC` in nanoseconds: comparable between processes on one
/// machine, never jumps with wall-clock changes.
pub fn now_ns() -> u64 {
    clock_ns(libc::CLOCK_MONOTONIC)
}

/// This thread's CPU time in nanoseconds (`CLOCK_THREAD_CPUTIME_ID`): what a
/// benchmark measures so that time the thread spends descheduled on a busy
/// machine is not counted.
pub fn thread_cpu_ns() -> u64 {
    clock_ns(libc::CLOCK_THREAD_CPUTIME_ID)
}

fn clock_ns(clock: libc::clockid_t) -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; both clocks this module
    // passes always exist on Linux.
    unsafe { libc::clock_gettime(clock, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}
