//! The JSON one process prints for another program to read: the filter's
//! run summary, the filter's and the trainer's `bench --json`, and
//! `deeptrack loadtest --json`. Each is one struct, written by serializing
//! it and read by deserializing it, so a key that is missing, renamed or
//! unknown is an error naming the key, never a silent zero.
//!
//! The bytes are those the hand-written and `serde_json::json!` outputs
//! printed before the structs existed: [`FilterSummary`] keeps its fields
//! in declaration order (the order the summary always had); the bench and
//! load-test outputs were always maps with sorted keys, and their writers
//! still print them through a [`serde_json::Value`], whose maps sort keys
//! ([`sorted_keys_json`]).

use serde::de::{self, MapAccess, Visitor};
use serde::ser::SerializeMap;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::msg::{RtGrant, SCAN_REJECTION_REASONS, ScanRejection};

/// In JSON an [`RtGrant`] is its [`name`](RtGrant::name).
impl Serialize for RtGrant {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_str(self.name())
    }
}

impl<'de> Deserialize<'de> for RtGrant {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let name = String::deserialize(deserializer)?;
        RtGrant::from_name(&name).ok_or_else(|| {
            de::Error::custom(format_args!(
                "unknown real-time grant `{name}`, expected one of {}",
                RtGrant::ALL.map(RtGrant::name).join(", ")
            ))
        })
    }
}

/// Latency percentiles in microseconds, one decimal, as summaries print them.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LatencyUs {
    pub p50: f64,
    pub p99: f64,
    pub p999: f64,
    pub max: f64,
}

impl From<&runtime::latency::Percentiles> for LatencyUs {
    /// Rounded to 0.1 µs, the histogram's resolution (the summary printed
    /// `{:.1}` before it was a struct; the histogram's values already are
    /// tenths, so this changes no value it gives).
    fn from(p: &runtime::latency::Percentiles) -> Self {
        let tenth = |x: f64| (x * 10.0).round() / 10.0;
        Self {
            p50: tenth(p.p50),
            p99: tenth(p.p99),
            p999: tenth(p.p999),
            max: tenth(p.max),
        }
    }
}

/// Scans rejected per [`ScanRejection`] reason, by counter index. In JSON an
/// object with every reason's [`name`](ScanRejection::name) as a key, in
/// counter order; reading one requires every reason and refuses others.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RejectionCounts(pub [u64; SCAN_REJECTION_REASONS]);

impl RejectionCounts {
    /// The count of `reason`.
    pub fn get(&self, reason: ScanRejection) -> u64 {
        self.0[reason.index()]
    }

    /// Scans rejected for any reason.
    pub fn total(&self) -> u64 {
        self.0.iter().sum()
    }
}

impl Serialize for RejectionCounts {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        let mut map = serializer.serialize_map(Some(SCAN_REJECTION_REASONS))?;
        for reason in ScanRejection::ALL {
            map.serialize_entry(reason.name(), &self.get(reason))?;
        }
        map.end()
    }
}

impl<'de> Deserialize<'de> for RejectionCounts {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct Counts;
        impl<'de> Visitor<'de> for Counts {
            type Value = RejectionCounts;

            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("an object with a count for every scan rejection reason")
            }

            fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Self::Value, A::Error> {
                let mut counts: [Option<u64>; SCAN_REJECTION_REASONS] =
                    [None; SCAN_REJECTION_REASONS];
                while let Some(key) = map.next_key::<String>()? {
                    let Some(reason) = ScanRejection::ALL.into_iter().find(|r| r.name() == key)
                    else {
                        return Err(de::Error::custom(format_args!(
                            "unknown scan rejection reason `{key}`, expected one of {}",
                            ScanRejection::ALL.map(ScanRejection::name).join(", ")
                        )));
                    };
                    if counts[reason.index()].replace(map.next_value()?).is_some() {
                        return Err(de::Error::duplicate_field(reason.name()));
                    }
                }
                let mut out = [0; SCAN_REJECTION_REASONS];
                for reason in ScanRejection::ALL {
                    out[reason.index()] = counts[reason.index()]
                        .ok_or_else(|| de::Error::missing_field(reason.name()))?;
                }
                Ok(RejectionCounts(out))
            }
        }
        deserializer.deserialize_map(Counts)
    }
}

/// The filter's run summary: the last line `filter_process` prints on
/// stdout when it stops (and in its "filter: stopped: …" log line). The
/// load test and the integration tests read it.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FilterSummary {
    /// Scans answered.
    pub steps: u64,
    /// Answers sent later than the budget after their scan's stamp
    /// (`filter_process::deadline`): `misses_late_input + misses_slow_step`.
    pub misses: u64,
    /// Misses whose scan was already older than the budget when the
    /// filter received it: the input was late (publisher, transport, or
    /// queued behind earlier scans), not the step.
    pub misses_late_input: u64,
    /// Misses whose scan arrived within the budget: the step, send and
    /// notify took the answer over it.
    pub misses_slow_step: u64,
    /// Scans missing between answered ones (`seq` jumps).
    pub gaps: u64,
    /// Belief resets (reset flag, new episode, `seq` going back or jumping
    /// far, an outage beyond `--max-gap-steps`, a pose jump).
    pub resets: u64,
    /// Empty steps run for missed scans before the next one (`--gap-fill`).
    pub gap_steps: u64,
    /// Resets on an outage beyond `--max-gap-steps` (also in `resets`).
    pub gap_resets: u64,
    /// Time the step thread spent warming the core up before expected scans
    /// (`--wait hybrid`), µs: its CPU cost (absent: none).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub warm_up_us: u64,
    /// Scans rejected for any reason: the sum of `rejections`.
    pub bad_scans: u64,
    pub rejections: RejectionCounts,
    /// Answered scans whose stamp was outside the sane window of the
    /// filter's clock, so their deadline could not be judged.
    pub stamps_flagged: u64,
    /// Log lines the process dropped rather than block on stderr.
    pub log_lines_dropped: u64,
    /// Weight snapshots that failed validation.
    pub rejected_snapshots: u64,
    /// The weights version the filter ended on (0 = the weights it started with).
    pub weights_version: u64,
    /// Whether the step thread was pinned to the `--core` asked for.
    pub pinned: RtGrant,
    /// Whether the step thread ran at the SCHED_FIFO priority asked for.
    pub sched_fifo: RtGrant,
    /// The kernel path the step ran (`portable`, `avx2`, `avx512`).
    pub simd: String,
    /// Step compute (decode + network) of every answered scan.
    pub step_us: LatencyUs,
    /// Scan stamp to the answer sent and notified, of every answered scan
    /// with a sane stamp.
    pub e2e_us: LatencyUs,
}

fn is_zero(n: &u64) -> bool {
    *n == 0
}

/// `filter_process bench --json`: whole-step timings on synthetic scans.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FilterBench {
    /// The core the benchmark ran pinned to (`null`: not pinned).
    #[serde(deserialize_with = "required")]
    pub core: Option<usize>,
    /// `WIDTHxHEIGHT` cells.
    pub grid: String,
    pub max_us: f64,
    pub mean_us: f64,
    pub p50_us: f64,
    pub p999_us: f64,
    pub p99_us: f64,
    /// Forecast steps timed with each step (0 = none).
    pub predict_ahead: u32,
    /// With `--gap-steps`: scans missed before every timed one, run as
    /// empty steps within it (absent: none).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub gap_steps: u64,
    /// With `--rate-hz`: the steps were paced like a scanner at this rate
    /// (the thread sleeps between them); absent: back to back.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rate_hz: Option<f64>,
    /// The kernel path that ran.
    pub simd: String,
    /// Timed steps (after the warm-up).
    pub steps: u64,
    /// With `--warm-up-us`: each scan was waited for as `--wait hybrid`
    /// waits, warming the core up this many µs before it was due (absent:
    /// a plain sleep, or back to back).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub warm_up_us: Option<u64>,
    /// Where the weights came from.
    pub weights: String,
    /// With `--ego-motion`: the same steps with a moving scanner (the
    /// fields above are then the stationary ones, the warp's identity path).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ego_motion: Option<EgoMotionBench>,
}

/// The steps of a [`FilterBench`] timed again with a pose per scan that
/// moves the scanner, so that every step resamples the belief.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EgoMotionBench {
    pub max_us: f64,
    pub mean_us: f64,
    pub p50_us: f64,
    pub p999_us: f64,
    pub p99_us: f64,
    /// The synthetic scanner's speed forward, m/s.
    pub speed_m_s: f64,
    /// Its turn rate, rad/s (counter-clockwise).
    pub turn_rad_s: f64,
    /// The scan rate the motion per scan assumes, Hz.
    pub rate_hz: f64,
}

/// What timing training iterations measured
/// (`trainer_process::bench::bench_iterations`); the fields in the order
/// the `bench_iter` example has always printed them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainingIterations {
    /// Median wall time of one iteration, milliseconds.
    pub iteration_ms_median: f64,
    /// Fastest iteration, milliseconds.
    pub iteration_ms_min: f64,
    /// Sequences per iteration.
    pub batch: usize,
    /// Steps per sequence.
    pub seq_len: usize,
    /// `iteration_ms_median / batch`.
    pub per_sequence_ms: f64,
    /// Threads sharing the batch.
    pub threads: usize,
    /// Median CPU time of the calling thread per iteration, milliseconds:
    /// what the iteration costs when the core is not shared (wall time on
    /// a shared machine also counts other processes' time slices). With
    /// several threads, the calling thread's share only.
    pub iteration_cpu_ms_median: f64,
    /// Bytes of activations the backward pass stores for one sequence
    /// (`seq_len` steps; the workspace is reused across the batch).
    pub activation_bytes_per_sequence: usize,
    /// The kernel path that ran (`portable`, `avx2`, `avx512`).
    pub simd: String,
}

/// `trainer_process bench --json`: the training iterations' timings and the
/// simulator's sequence generation, in one flat object. Every key is
/// required; an unknown one is not refused (serde cannot refuse them beside
/// a flattened struct).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainerBench {
    #[serde(flatten)]
    pub training: TrainingIterations,
    /// Timed iterations (after one warm-up iteration).
    pub iterations: usize,
    /// Median time the simulator takes for one `seq_len`-step sequence, milliseconds.
    pub sim_sequence_ms_median: f64,
}

/// `deeptrack loadtest --json`: one object `{"rows": […]}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoadtestReport {
    pub rows: Vec<LoadtestRow>,
}

/// One load-test row: a fresh pipeline driven at one scan rate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoadtestRow {
    /// Answers per second at the subscriber, first to last.
    pub achieved_hz: f64,
    /// Answers the subscriber received.
    pub answered: u64,
    /// Scans published and never answered.
    pub dropped: u64,
    /// The `seq` of the scan whose answer took longest end to end.
    pub e2e_max_seq: u64,
    /// Scan stamp to the answer's arrival at the load test's subscriber.
    pub e2e_us: LatencyUs,
    /// SCHED_FIFO priority of the filter's step thread (0 = none).
    pub fifo_priority: i32,
    /// The filter's CPU use, percent of one core.
    pub filter_cpu_percent: f64,
    /// Filter RSS at the end, KiB.
    pub filter_rss_end_kb: u64,
    /// Largest sampled filter RSS, KiB.
    pub filter_rss_kb: u64,
    /// Filter RSS at the first sample after the first answer, KiB.
    pub filter_rss_start_kb: u64,
    /// Places where the answered `seq` jumped.
    pub gaps: u64,
    /// Whether every answer arrived in `seq` order.
    pub in_order: bool,
    /// Why the row does not measure the pipeline, one sentence each: the
    /// machine could not keep the asked rate (achieved far below it, scans
    /// dropped, scans queued past the budget before the filter got them).
    /// Empty for a valid row.
    pub invalid_reasons: Vec<String>,
    /// The filter's deadline misses ([`FilterSummary::misses`]).
    pub misses: u64,
    /// [`FilterSummary::misses_late_input`].
    pub misses_late_input: u64,
    /// [`FilterSummary::misses_slow_step`].
    pub misses_slow_step: u64,
    /// Whether the filter's step thread was pinned ([`FilterSummary::pinned`]).
    pub pinned: RtGrant,
    /// Scans per second asked for (`null`: as fast as possible).
    #[serde(deserialize_with = "required")]
    pub rate_hz: Option<f64>,
    /// Whether the filter's step thread got SCHED_FIFO ([`FilterSummary::sched_fifo`]).
    pub sched_fifo: RtGrant,
    /// Step compute, from the filter's summary ([`FilterSummary::step_us`]).
    pub step_us: LatencyUs,
    /// Scans published.
    pub steps: u64,
    /// Whether the live trainer ran on the other core.
    pub trainer: bool,
    /// Whether the row measures the pipeline: `invalid_reasons` is empty.
    /// An invalid row's latencies measure a machine that fell behind.
    pub valid: bool,
    /// How the filter waited for scans (`block`, `spin`).
    pub wait: String,
    /// The weights version the filter ended on.
    pub weights_version: u64,
}

/// An `Option` field whose key must be present (`null` for `None`): serde
/// reads a missing `Option` as `None` unless the field has its own
/// deserializer.
fn required<'de, D: Deserializer<'de>, T: Deserialize<'de>>(d: D) -> Result<Option<T>, D::Error> {
    Option::deserialize(d)
}

/// `value` as one line of JSON with every object's keys sorted, the form
/// the bench and load-test outputs have always had (they were built as
/// [`serde_json::Value`]s, whose maps sort their keys).
pub fn sorted_keys_json<T: Serialize>(value: &T) -> Result<String, serde_json::Error> {
    Ok(serde_json::to_value(value)?.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn summary() -> FilterSummary {
        let mut rejections = RejectionCounts::default();
        rejections.0[ScanRejection::AngleIncrement.index()] = 3;
        rejections.0[ScanRejection::BeamCount.index()] = 1;
        FilterSummary {
            steps: 3000,
            misses: 2,
            misses_late_input: 1,
            misses_slow_step: 1,
            gaps: 1,
            resets: 1,
            gap_steps: 1,
            gap_resets: 0,
            warm_up_us: 0,
            bad_scans: rejections.total(),
            rejections,
            stamps_flagged: 5,
            log_lines_dropped: 0,
            rejected_snapshots: 1,
            weights_version: 7,
            pinned: RtGrant::Granted,
            sched_fifo: RtGrant::Refused,
            simd: "avx2".into(),
            step_us: LatencyUs {
                p50: 300.5,
                p99: 400.0,
                p999: 450.0,
                max: 500.0,
            },
            e2e_us: LatencyUs {
                p50: 320.1,
                p99: 420.0,
                p999: 470.3,
                max: 0.1,
            },
        }
    }

    /// The summary's bytes as the hand-written `format!` printed them:
    /// keys in this order, percentiles with one decimal.
    #[test]
    fn the_filter_summary_keeps_its_bytes_and_round_trips() {
        let s = summary();
        let line = serde_json::to_string(&s).unwrap();
        assert_eq!(
            line,
            "{\"steps\":3000,\"misses\":2,\"misses_late_input\":1,\"misses_slow_step\":1,\"gaps\":1,\"resets\":1,\"gap_steps\":1,\"gap_resets\":0,\"bad_scans\":4,\"rejections\":{\"beam_count\":1,\"angle_min\":0,\"angle_increment\":3,\"arc_too_wide\":0,\"range_limits\":0,\"range_count\":0,\"internal\":0},\"stamps_flagged\":5,\"log_lines_dropped\":0,\"rejected_snapshots\":1,\"weights_version\":7,\"pinned\":\"granted\",\"sched_fifo\":\"refused\",\"simd\":\"avx2\",\"step_us\":{\"p50\":300.5,\"p99\":400.0,\"p999\":450.0,\"max\":500.0},\"e2e_us\":{\"p50\":320.1,\"p99\":420.0,\"p999\":470.3,\"max\":0.1}}"
        );
        assert_eq!(serde_json::from_str::<FilterSummary>(&line).unwrap(), s);
    }

    /// Deletes `"key":value` (the first at any depth) from a JSON line.
    fn without(line: &str, key: &str) -> String {
        let mut v: serde_json::Value = serde_json::from_str(line).unwrap();
        fn remove(v: &mut serde_json::Value, key: &str) -> bool {
            let Some(map) = v.as_object_mut() else {
                return false;
            };
            map.remove(key).is_some() || map.values_mut().any(|child| remove(child, key))
        }
        assert!(remove(&mut v, key), "{key} is in {line}");
        v.to_string()
    }

    #[test]
    fn a_filter_summary_missing_a_key_is_rejected_naming_it() {
        let line = serde_json::to_string(&summary()).unwrap();
        for key in [
            "misses",
            "misses_late_input",
            "misses_slow_step",
            "pinned",
            "sched_fifo",
            "weights_version",
            "range_count",
            "p999",
        ] {
            let e = serde_json::from_str::<FilterSummary>(&without(&line, key))
                .unwrap_err()
                .to_string();
            assert!(e.contains(&format!("missing field `{key}`")), "{key}: {e}");
        }
        let renamed = line.replace("\"misses\"", "\"deadline_misses\"");
        let e = serde_json::from_str::<FilterSummary>(&renamed)
            .unwrap_err()
            .to_string();
        assert!(e.contains("unknown field `deadline_misses`"), "{e}");
        let e = serde_json::from_str::<FilterSummary>(&line.replace("arc_too_wide", "arc"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("unknown scan rejection reason `arc`"), "{e}");
        let e = serde_json::from_str::<FilterSummary>(&line.replace("\"refused\"", "\"denied\""))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains(
                "unknown real-time grant `denied`, expected one of not_asked, granted, refused"
            ),
            "{e}"
        );
    }

    #[test]
    fn latency_from_percentiles_keeps_tenths() {
        let p = runtime::latency::Percentiles {
            p50: 0.3,
            p99: 12.3,
            p999: 99_999_999.9,
            max: 400.0,
            count: 4,
        };
        let l = LatencyUs::from(&p);
        assert_eq!(
            (l.p50, l.p99, l.p999, l.max),
            (0.3, 12.3, 99_999_999.9, 400.0)
        );
        assert_eq!(
            serde_json::to_string(&l).unwrap(),
            "{\"p50\":0.3,\"p99\":12.3,\"p999\":99999999.9,\"max\":400.0}"
        );
    }

    #[test]
    fn the_filter_bench_keeps_sorted_keys_and_round_trips() {
        let b = FilterBench {
            core: None,
            grid: "50x50".into(),
            max_us: 388.1,
            mean_us: 299.32498,
            p50_us: 292.1,
            p999_us: 388.1,
            p99_us: 368.3,
            predict_ahead: 0,
            gap_steps: 0,
            rate_hz: None,
            warm_up_us: None,
            simd: "avx512".into(),
            steps: 100,
            weights: "the shipped default weights (iteration 1000, loss 0.0347)".into(),
            ego_motion: None,
        };
        let line = sorted_keys_json(&b).unwrap();
        assert_eq!(
            line,
            "{\"core\":null,\"grid\":\"50x50\",\"max_us\":388.1,\"mean_us\":299.32498,\"p50_us\":292.1,\"p999_us\":388.1,\"p99_us\":368.3,\"predict_ahead\":0,\"simd\":\"avx512\",\"steps\":100,\"weights\":\"the shipped default weights (iteration 1000, loss 0.0347)\"}"
        );
        assert_eq!(serde_json::from_str::<FilterBench>(&line).unwrap(), b);
        let e = serde_json::from_str::<FilterBench>(&line.replace("\"mean_us\":299.32498,", ""))
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing field `mean_us`"), "{e}");
        let e = serde_json::from_str::<FilterBench>(&line.replace("\"core\":null,", ""))
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing field `core`"), "{e}");
        // With --ego-motion the moving timings come as one more key, sorted too.
        let moving = FilterBench {
            ego_motion: Some(EgoMotionBench {
                max_us: 420.0,
                mean_us: 320.5,
                p50_us: 318.0,
                p999_us: 410.0,
                p99_us: 400.0,
                speed_m_s: 1.0,
                turn_rad_s: 0.5,
                rate_hz: 10.0,
            }),
            ..b.clone()
        };
        let line = sorted_keys_json(&moving).unwrap();
        assert!(
            line.contains(
                "\"core\":null,\"ego_motion\":{\"max_us\":420.0,\"mean_us\":320.5,\"p50_us\":318.0,"
            ),
            "{line}"
        );
        assert_eq!(serde_json::from_str::<FilterBench>(&line).unwrap(), moving);
        let e = serde_json::from_str::<FilterBench>(&line.replace("\"rate_hz\":10.0,", ""))
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing field `rate_hz`"), "{e}");
        // With --gap-steps the missed scans per timed one come as one more key.
        let gaps = FilterBench {
            gap_steps: 2,
            ..b.clone()
        };
        let line = sorted_keys_json(&gaps).unwrap();
        assert!(line.contains("\"gap_steps\":2,\"grid\""), "{line}");
        assert_eq!(serde_json::from_str::<FilterBench>(&line).unwrap(), gaps);
        // With --rate-hz the pacing comes as one more key.
        let paced = FilterBench {
            rate_hz: Some(100.0),
            ..b.clone()
        };
        let line = sorted_keys_json(&paced).unwrap();
        assert!(
            line.contains("\"p99_us\":368.3,\"predict_ahead\":0,\"rate_hz\":100.0,\"simd\""),
            "{line}"
        );
        assert_eq!(serde_json::from_str::<FilterBench>(&line).unwrap(), paced);
        // With --warm-up-us the hybrid wait's window comes as one more key.
        let hybrid = FilterBench {
            rate_hz: Some(100.0),
            warm_up_us: Some(1500),
            ..b
        };
        let line = sorted_keys_json(&hybrid).unwrap();
        assert!(
            line.contains("\"steps\":100,\"warm_up_us\":1500,\"weights\""),
            "{line}"
        );
        assert_eq!(serde_json::from_str::<FilterBench>(&line).unwrap(), hybrid);
    }

    #[test]
    fn the_trainer_bench_keeps_sorted_keys_and_round_trips() {
        let b = TrainerBench {
            training: TrainingIterations {
                iteration_ms_median: 5.560124,
                iteration_ms_min: 5.560124,
                batch: 1,
                seq_len: 5,
                per_sequence_ms: 5.560124,
                threads: 1,
                iteration_cpu_ms_median: 5.557280999999998,
                activation_bytes_per_sequence: 1_710_720,
                simd: "avx512".into(),
            },
            iterations: 1,
            sim_sequence_ms_median: 0.014345,
        };
        let line = sorted_keys_json(&b).unwrap();
        assert_eq!(
            line,
            "{\"activation_bytes_per_sequence\":1710720,\"batch\":1,\"iteration_cpu_ms_median\":5.557280999999998,\"iteration_ms_median\":5.560124,\"iteration_ms_min\":5.560124,\"iterations\":1,\"per_sequence_ms\":5.560124,\"seq_len\":5,\"sim_sequence_ms_median\":0.014345,\"simd\":\"avx512\",\"threads\":1}"
        );
        assert_eq!(serde_json::from_str::<TrainerBench>(&line).unwrap(), b);
        let e = serde_json::from_str::<TrainerBench>(&line.replace("\"iterations\":1,", ""))
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing field `iterations`"), "{e}");
        let e = serde_json::from_str::<TrainerBench>(&line.replace("\"batch\":1,", ""))
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing field `batch`"), "{e}");
        let e = serde_json::from_str::<TrainerBench>(&line.replace("\"threads\"", "\"thread\""))
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing field `threads`"), "{e}");
    }

    #[test]
    fn the_loadtest_report_keeps_sorted_keys_and_round_trips() {
        let row = LoadtestRow {
            achieved_hz: 100.0188917501263,
            answered: 100,
            dropped: 0,
            e2e_max_seq: 0,
            e2e_us: LatencyUs {
                p50: 396.5,
                p99: 516.7,
                p999: 565.9,
                max: 565.9,
            },
            fifo_priority: 50,
            filter_cpu_percent: 3.948864081900957,
            filter_rss_end_kb: 37348,
            filter_rss_kb: 37348,
            filter_rss_start_kb: 37348,
            gaps: 0,
            in_order: true,
            invalid_reasons: Vec::new(),
            misses: 0,
            misses_late_input: 0,
            misses_slow_step: 0,
            pinned: RtGrant::Granted,
            rate_hz: Some(100.0),
            sched_fifo: RtGrant::Granted,
            step_us: LatencyUs {
                p50: 301.9,
                p99: 374.5,
                p999: 382.5,
                max: 382.5,
            },
            steps: 100,
            trainer: false,
            valid: true,
            wait: "block".into(),
            weights_version: 0,
        };
        let unpaced = LoadtestRow {
            rate_hz: None,
            dropped: 12,
            invalid_reasons: vec!["12 of 100 scans dropped".into()],
            valid: false,
            ..row.clone()
        };
        let report = LoadtestReport {
            rows: vec![row, unpaced],
        };
        let line = sorted_keys_json(&report).unwrap();
        let first = "{\"achieved_hz\":100.0188917501263,\"answered\":100,\"dropped\":0,\"e2e_max_seq\":0,\"e2e_us\":{\"max\":565.9,\"p50\":396.5,\"p99\":516.7,\"p999\":565.9},\"fifo_priority\":50,\"filter_cpu_percent\":3.948864081900957,\"filter_rss_end_kb\":37348,\"filter_rss_kb\":37348,\"filter_rss_start_kb\":37348,\"gaps\":0,\"in_order\":true,\"invalid_reasons\":[],\"misses\":0,\"misses_late_input\":0,\"misses_slow_step\":0,\"pinned\":\"granted\",\"rate_hz\":100.0,\"sched_fifo\":\"granted\",\"step_us\":{\"max\":382.5,\"p50\":301.9,\"p99\":374.5,\"p999\":382.5},\"steps\":100,\"trainer\":false,\"valid\":true,\"wait\":\"block\",\"weights_version\":0}";
        assert!(line.starts_with(&format!("{{\"rows\":[{first},")), "{line}");
        assert!(line.contains("\"rate_hz\":null"), "{line}");
        assert!(
            line.contains("\"invalid_reasons\":[\"12 of 100 scans dropped\"]"),
            "{line}"
        );
        assert_eq!(
            serde_json::from_str::<LoadtestReport>(&line).unwrap(),
            report
        );
        let e = serde_json::from_str::<LoadtestReport>(&line.replacen("\"dropped\":0,", "", 1))
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing field `dropped`"), "{e}");
        let e = serde_json::from_str::<LoadtestReport>(&line.replace("\"rate_hz\":null,", ""))
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing field `rate_hz`"), "{e}");
    }
}
