//! Measures this core's single-thread FMA peak, so kernel timings can be put
//! against what is physically reachable.
//!
//! Runs long chains of independent fused multiply-adds on 12 accumulators
//! (enough to cover the FMA latency on any current x86 core) with 256-bit
//! and 512-bit vectors and reports FMAs per nanosecond ("GHz-equivalent":
//! on a core that retires one vector FMA per cycle per pipe this is the
//! clock times the number of pipes) and GFLOP/s (2 FLOP per lane per FMA).
//!
//! Time is this thread's CPU time (`CLOCK_THREAD_CPUTIME_ID`), so the
//! figures stay meaningful on a machine shared with other busy processes.
//!
//! `taskset -c 1 cargo run --release -p common --example fma_peak`

#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

const ITERS: u64 = 200_000_000;

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn ymm_chain(iters: u64, seed: f32) -> f32 {
    let mut acc = [_mm256_set1_ps(seed); 12];
    let a = _mm256_set1_ps(0.999_999);
    let b = _mm256_set1_ps(1e-7);
    for _ in 0..iters {
        for v in acc.iter_mut() {
            *v = _mm256_fmadd_ps(*v, a, b);
        }
    }
    let mut s = _mm256_setzero_ps();
    for v in acc {
        s = _mm256_add_ps(s, v);
    }
    let mut out = [0f32; 8];
    // SAFETY: `out` holds 8 floats.
    unsafe { _mm256_storeu_ps(out.as_mut_ptr(), s) };
    out.iter().sum()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn zmm_chain(iters: u64, seed: f32) -> f32 {
    let mut acc = [_mm512_set1_ps(seed); 12];
    let a = _mm512_set1_ps(0.999_999);
    let b = _mm512_set1_ps(1e-7);
    for _ in 0..iters {
        for v in acc.iter_mut() {
            *v = _mm512_fmadd_ps(*v, a, b);
        }
    }
    let mut s = _mm512_setzero_ps();
    for v in acc {
        s = _mm512_add_ps(s, v);
    }
    _mm512_reduce_add_ps(s)
}

fn report(name: &str, lanes: u64, f: impl Fn(u64) -> f32) {
    f(ITERS / 20); // warm up the clock
    let t = runtime::clock::thread_cpu_ns() as f64;
    let r = f(ITERS);
    let ns = runtime::clock::thread_cpu_ns() as f64 - t;
    let fmas = (ITERS * 12) as f64;
    println!(
        "{name}: {:.2} vector FMA/ns, {:.1} GFLOP/s (checksum {r:.3})",
        fmas / ns,
        fmas * lanes as f64 * 2.0 / ns
    );
}

fn main() {
    #[cfg(target_arch = "x86_64")]
    {
        if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
            // SAFETY: the features were just detected.
            report("ymm (AVX2+FMA)", 8, |n| unsafe { ymm_chain(n, 1.0) });
        }
        if is_x86_feature_detected!("avx512f") {
            // SAFETY: the feature was just detected.
            report("zmm (AVX-512F)", 16, |n| unsafe { zmm_chain(n, 1.0) });
        }
    }
}
