//! State-to-setpoint latency: an HDR histogram (constant memory however long the service runs,
//! three significant digits from 1 ns to a minute), read out as percentiles.

use std::time::Duration;

use hdrhistogram::Histogram;
use serde::Serialize;

/// The largest latency told apart from larger ones; longer ones count as this.
const HIGHEST_NS: u64 = 60_000_000_000;
/// Each recorded value is kept to within 0.1 %.
const SIGNIFICANT_DIGITS: u8 = 3;

#[derive(Debug, Clone)]
pub struct LatencyHistogram {
    histogram: Histogram<u64>,
}

/// Percentiles of a histogram, in microseconds (each to the histogram's three digits).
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
        let histogram = Histogram::new_with_max(HIGHEST_NS, SIGNIFICANT_DIGITS)
            .expect("constant bounds within hdrhistogram's range");
        LatencyHistogram { histogram }
    }

    pub fn record(&mut self, latency: Duration) {
        let ns = u64::try_from(latency.as_nanos()).unwrap_or(u64::MAX);
        self.histogram.saturating_record(ns);
    }

    pub fn count(&self) -> u64 {
        self.histogram.len()
    }

    /// The `q`-quantile (0..=1), to the histogram's resolution.
    pub fn quantile(&self, q: f64) -> Duration {
        Duration::from_nanos(self.histogram.value_at_quantile(q.clamp(0.0, 1.0)))
    }

    pub fn summary(&self) -> LatencySummary {
        let us = |ns: u64| ns as f64 / 1e3;
        LatencySummary {
            count: self.count(),
            p50_us: us(self.histogram.value_at_quantile(0.5)),
            p99_us: us(self.histogram.value_at_quantile(0.99)),
            max_us: us(self.histogram.max()),
            mean_us: self.histogram.mean() / 1e3,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Within the histogram's 0.1 % of `expected_us`.
    fn close(value_us: f64, expected_us: f64) -> bool {
        (value_us - expected_us).abs() <= expected_us * 1e-3
    }

    #[test]
    fn percentiles_are_within_a_tenth_of_a_percent() {
        let mut histogram = LatencyHistogram::new();
        for micros in 1..=100u64 {
            histogram.record(Duration::from_micros(micros * 10));
        }
        let summary = histogram.summary();
        assert_eq!(summary.count, 100);
        // The 50th of 10, 20, ..., 1000 us is 500 us; the 99th 990 us.
        assert!(close(summary.p50_us, 500.0), "{summary}");
        assert!(close(summary.p99_us, 990.0), "{summary}");
        assert!(close(summary.max_us, 1000.0), "{summary}");
        assert!(close(summary.mean_us, 505.0), "{summary}");
        histogram.record(Duration::from_secs(5));
        assert!(close(histogram.quantile(1.0).as_secs_f64(), 5.0));
        assert_eq!(LatencyHistogram::new().quantile(0.5), Duration::ZERO);
        assert_eq!(LatencyHistogram::new().summary().count, 0);
    }

    #[test]
    fn microseconds_are_resolved_and_hours_saturate() {
        let mut histogram = LatencyHistogram::new();
        for _ in 0..99 {
            histogram.record(Duration::from_nanos(7_250));
        }
        histogram.record(Duration::from_micros(80));
        assert!(close(histogram.quantile(0.5).as_nanos() as f64, 7_250.0));
        assert!(close(histogram.quantile(0.99).as_nanos() as f64, 7_250.0));
        assert!(close(histogram.quantile(0.999).as_nanos() as f64, 80_000.0));
        // Beyond the top: counted at the top, not dropped, no panic.
        histogram.record(Duration::from_secs(3_600));
        histogram.record(Duration::MAX);
        assert_eq!(histogram.count(), 102);
        assert!(close(histogram.quantile(1.0).as_secs_f64(), 60.0));
    }
}
