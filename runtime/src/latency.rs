//! Latency bookkeeping shared by the filter's status line, the benchmarks,
//! the load test and the latency tests: HDR histograms in microseconds,
//! preallocated so recording never allocates.

use hdrhistogram::Histogram;

/// Percentiles of one histogram, microseconds.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Percentiles {
    pub p50: f64,
    pub p99: f64,
    pub p999: f64,
    pub max: f64,
    pub count: u64,
}

impl std::fmt::Display for Percentiles {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "p50 {:.1} us, p99 {:.1} us, p99.9 {:.1} us, max {:.1} us (n={})",
            self.p50, self.p99, self.p999, self.max, self.count
        )
    }
}

/// A latency histogram from 0.1 µs to 100 s at 3 significant digits, in
/// tenths of a microsecond so sub-microsecond steps still resolve.
#[derive(Debug, Clone)]
pub struct LatencyHistogram {
    hist: Histogram<u64>,
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        Self::new()
    }
}

impl LatencyHistogram {
    pub fn new() -> Self {
        Self {
            hist: Histogram::new_with_bounds(1, 1_000_000_000, 3).expect("static bounds are valid"),
        }
    }

    /// Records one duration in nanoseconds; values beyond 100 s saturate.
    #[inline]
    pub fn record_ns(&mut self, ns: u64) {
        self.hist.saturating_record((ns / 100).max(1));
    }

    pub fn len(&self) -> u64 {
        self.hist.len()
    }

    pub fn is_empty(&self) -> bool {
        self.hist.is_empty()
    }

    pub fn reset(&mut self) {
        self.hist.reset();
    }

    pub fn percentiles(&self) -> Percentiles {
        if self.hist.is_empty() {
            return Percentiles::default();
        }
        let us = |v: u64| v as f64 / 10.0;
        Percentiles {
            p50: us(self.hist.value_at_quantile(0.5)),
            p99: us(self.hist.value_at_quantile(0.99)),
            p999: us(self.hist.value_at_quantile(0.999)),
            max: us(self.hist.max()),
            count: self.hist.len(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_of_a_known_distribution() {
        let mut h = LatencyHistogram::new();
        for i in 1..=1000u64 {
            h.record_ns(i * 1000); // 1..=1000 us
        }
        let p = h.percentiles();
        assert_eq!(p.count, 1000);
        assert!((p.p50 - 500.0).abs() <= 1.0, "{p}");
        assert!((p.p99 - 990.0).abs() <= 1.0, "{p}");
        assert!((p.max - 1000.0).abs() <= 1.0, "{p}");
    }

    #[test]
    fn sub_microsecond_and_huge_values_are_kept() {
        let mut h = LatencyHistogram::new();
        h.record_ns(300);
        h.record_ns(u64::MAX);
        let p = h.percentiles();
        assert_eq!(p.count, 2);
        assert!(p.p50 < 1.0);
        assert!(p.max >= 99e6);
    }
}
