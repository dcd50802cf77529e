//! State-to-setpoint latency: a fixed-size histogram (constant memory however long the service
//! runs), read out as percentiles.

use std::time::Duration;

use serde::Serialize;

/// Bucket edges: 100 ns steps below 100 us, 10 us steps below 10 ms, 1 ms steps below 1 s.
const FINE_NS: u64 = 100;
const FINE_END_NS: u64 = 100_000;
const MID_NS: u64 = 10_000;
const MID_END_NS: u64 = 10_000_000;
const COARSE_NS: u64 = 1_000_000;
const COARSE_END_NS: u64 = 1_000_000_000;
const FINE_BUCKETS: usize = (FINE_END_NS / FINE_NS) as usize;
const MID_BUCKETS: usize = ((MID_END_NS - FINE_END_NS) / MID_NS) as usize;
const COARSE_BUCKETS: usize = ((COARSE_END_NS - MID_END_NS) / COARSE_NS) as usize;
const BUCKETS: usize = FINE_BUCKETS + MID_BUCKETS + COARSE_BUCKETS + 1;

#[derive(Debug, Clone)]
pub struct LatencyHistogram {
    counts: Vec<u64>,
    count: u64,
    max_ns: u64,
    sum_ns: u128,
}

/// Percentiles of a histogram, in microseconds (each the upper edge of its bucket).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct LatencySummary {
    pub count: u64,
    pub p50_us: f64,
    pub p99_us: f64,
    pub max_us: f64,
    pub mean_us: f64,
}

impl std::fmt::Display for LatencySummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "state-to-setpoint latency over {} steps: p50 {:.1} us, p99 {:.1} us, max {:.1} us, mean {:.1} us",
            self.count, self.p50_us, self.p99_us, self.max_us, self.mean_us
        )
    }
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        Self::new()
    }
}

impl LatencyHistogram {
    pub fn new() -> Self {
        LatencyHistogram {
            counts: vec![0; BUCKETS],
            count: 0,
            max_ns: 0,
            sum_ns: 0,
        }
    }

    fn bucket(ns: u64) -> usize {
        if ns < FINE_END_NS {
            (ns / FINE_NS) as usize
        } else if ns < MID_END_NS {
            FINE_BUCKETS + ((ns - FINE_END_NS) / MID_NS) as usize
        } else if ns < COARSE_END_NS {
            FINE_BUCKETS + MID_BUCKETS + ((ns - MID_END_NS) / COARSE_NS) as usize
        } else {
            BUCKETS - 1
        }
    }

    fn upper_edge_ns(bucket: usize) -> u64 {
        if bucket < FINE_BUCKETS {
            (bucket as u64 + 1) * FINE_NS
        } else if bucket < FINE_BUCKETS + MID_BUCKETS {
            FINE_END_NS + ((bucket - FINE_BUCKETS) as u64 + 1) * MID_NS
        } else if bucket < BUCKETS - 1 {
            MID_END_NS + ((bucket - FINE_BUCKETS - MID_BUCKETS) as u64 + 1) * COARSE_NS
        } else {
            u64::MAX
        }
    }

    pub fn record(&mut self, latency: Duration) {
        let ns = u64::try_from(latency.as_nanos()).unwrap_or(u64::MAX);
        self.counts[Self::bucket(ns)] += 1;
        self.count += 1;
        self.max_ns = self.max_ns.max(ns);
        self.sum_ns += u128::from(ns);
    }

    pub fn count(&self) -> u64 {
        self.count
    }

    /// The `q`-quantile (0..=1): the upper edge of the bucket that holds it, capped at the
    /// largest value recorded.
    pub fn quantile(&self, q: f64) -> Duration {
        if self.count == 0 {
            return Duration::ZERO;
        }
        let rank = ((q.clamp(0.0, 1.0) * self.count as f64).ceil() as u64).max(1);
        let mut seen = 0;
        for (bucket, count) in self.counts.iter().enumerate() {
            seen += count;
            if seen >= rank {
                return Duration::from_nanos(Self::upper_edge_ns(bucket).min(self.max_ns));
            }
        }
        Duration::from_nanos(self.max_ns)
    }

    pub fn summary(&self) -> LatencySummary {
        let us = |d: Duration| d.as_secs_f64() * 1e6;
        LatencySummary {
            count: self.count,
            p50_us: us(self.quantile(0.5)),
            p99_us: us(self.quantile(0.99)),
            max_us: self.max_ns as f64 / 1e3,
            mean_us: if self.count > 0 {
                self.sum_ns as f64 / self.count as f64 / 1e3
            } else {
                0.0
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_land_in_the_right_bucket() {
        let mut histogram = LatencyHistogram::new();
        for micros in 1..=100u64 {
            histogram.record(Duration::from_micros(micros * 10));
        }
        let summary = histogram.summary();
        assert_eq!(summary.count, 100);
        // 50th value: 500 us, reported as the upper edge of its 10 us bucket.
        assert!((summary.p50_us - 510.0).abs() < 1e-6, "{summary}");
        assert!((summary.p99_us - 1000.0).abs() < 1e-6, "{summary}");
        assert_eq!(summary.max_us, 1000.0);
        assert!((summary.mean_us - 505.0).abs() < 1e-9);
        histogram.record(Duration::from_secs(5));
        assert_eq!(histogram.quantile(1.0), Duration::from_secs(5));
        assert_eq!(LatencyHistogram::new().quantile(0.5), Duration::ZERO);
    }

    #[test]
    fn fine_buckets_resolve_microseconds() {
        let mut histogram = LatencyHistogram::new();
        for _ in 0..99 {
            histogram.record(Duration::from_nanos(7_250));
        }
        histogram.record(Duration::from_micros(80));
        // The upper edge of the 7.2-7.3 us bucket.
        assert_eq!(histogram.quantile(0.5), Duration::from_nanos(7_300));
        assert_eq!(histogram.quantile(0.99), Duration::from_nanos(7_300));
        assert_eq!(histogram.quantile(0.999), Duration::from_micros(80));
    }
}
