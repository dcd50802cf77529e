//! Streaming accumulators for the report: Table-1 error metrics, chattering (total variation and
//! the high/low-frequency rms ratio), quiet-window means, peaks and saturation. Constant memory,
//! no allocation per step.

use nalgebra::{Matrix3, Vector3};

/// A second-order Butterworth section (bilinear transform), per axis. A low-pass and a
/// high-pass at the same cut-off split each wrench component into its content below and above
/// it (`x - lowpass(x)` would not do: the low-pass's phase lag leaks slow content into it).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Biquad {
    b: [f64; 3],
    a: [f64; 2],
    state: [Vector3<f64>; 2],
}

impl Biquad {
    fn butterworth(cutoff_hz: f64, dt_s: f64, high_pass: bool) -> Self {
        let k = (std::f64::consts::PI * cutoff_hz * dt_s).tan();
        let norm = 1.0 / (1.0 + std::f64::consts::SQRT_2 * k + k * k);
        let b = if high_pass {
            [norm, -2.0 * norm, norm]
        } else {
            let b0 = k * k * norm;
            [b0, 2.0 * b0, b0]
        };
        Biquad {
            b,
            a: [
                2.0 * (k * k - 1.0) * norm,
                (1.0 - std::f64::consts::SQRT_2 * k + k * k) * norm,
            ],
            state: [Vector3::zeros(); 2],
        }
    }

    /// Transposed direct form II.
    #[inline]
    fn filter(&mut self, input: &Vector3<f64>) -> Vector3<f64> {
        let output = input * self.b[0] + self.state[0];
        self.state[0] = input * self.b[1] - output * self.a[0] + self.state[1];
        self.state[1] = input * self.b[2] - output * self.a[1];
        output
    }

    /// Starts from steady state at a constant input `value`, so that the first samples carry
    /// no artificial step.
    fn prime(&mut self, value: &Vector3<f64>) {
        let dc_gain = (self.b[0] + self.b[1] + self.b[2]) / (1.0 + self.a[0] + self.a[1]);
        let output = value * dc_gain;
        self.state[1] = value * self.b[2] - output * self.a[1];
        self.state[0] = value * self.b[1] - output * self.a[0] + self.state[1];
    }
}

/// Everything the report needs, accumulated step by step.
#[derive(Debug, Clone)]
pub struct MetricsAccumulator {
    metric_start_s: f64,
    quiet_window_s: [f64; 2],
    /// Table-1 sums per axis (x, y, psi): `sum e^2`, `sum |e|`, `max |e|`. Kept as vectors
    /// rather than one struct per axis so that each update is one vector operation.
    sum_squares: Vector3<f64>,
    sum_abs: Vector3<f64>,
    max_abs: Vector3<f64>,
    /// `E^T E` of the N x 3 error matrix, for its largest singular value. Only the upper
    /// triangle is accumulated (the matrix is symmetric); `summary` mirrors it.
    gram: Matrix3<f64>,
    samples: u64,
    previous_wrench: Option<Vector3<f64>>,
    total_variation: Vector3<f64>,
    first_metric_time_s: Option<f64>,
    last_time_s: f64,
    low_pass: Biquad,
    high_pass: Biquad,
    filters_primed: bool,
    low_sum_squares: Vector3<f64>,
    high_sum_squares: Vector3<f64>,
    quiet_sum_wrench: Vector3<f64>,
    quiet_sum_gain: Vector3<f64>,
    quiet_samples: u64,
    max_abs_wrench: Vector3<f64>,
    saturated_steps: u64,
    steps: u64,
}

/// Table-1 numbers of one axis.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AxisMetrics {
    pub norm: f64,
    pub mean: f64,
    pub max: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CombinedMetrics {
    /// Frobenius norm of the error matrix.
    pub norm: f64,
    /// Average of the three axis means.
    pub mean: f64,
    /// Largest singular value of the error matrix.
    pub sigma_max: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Metrics {
    pub x: AxisMetrics,
    pub y: AxisMetrics,
    pub psi: AxisMetrics,
    pub combined: CombinedMetrics,
}

/// What the accumulator reports at the end.
#[derive(Debug, Clone, PartialEq)]
pub struct Summary {
    pub metrics: Metrics,
    pub chattering_tv_per_s: [f64; 3],
    pub chattering_hf_ratio: [f64; 3],
    pub quiet_mean_wrench: [f64; 3],
    pub quiet_mean_gain: [f64; 3],
    pub max_abs_wrench: [f64; 3],
    pub saturated_fraction: f64,
    /// Steps inside the metric window and the quiet window (0: the run did not reach it).
    pub metric_samples: u64,
    pub quiet_samples: u64,
    /// State time of the last step seen.
    pub last_time_s: f64,
}

impl MetricsAccumulator {
    pub fn new(dt_s: f64, metric_start_s: f64, quiet_window_s: [f64; 2]) -> Self {
        MetricsAccumulator {
            metric_start_s,
            quiet_window_s,
            sum_squares: Vector3::zeros(),
            sum_abs: Vector3::zeros(),
            max_abs: Vector3::zeros(),
            gram: Matrix3::zeros(),
            samples: 0,
            previous_wrench: None,
            total_variation: Vector3::zeros(),
            first_metric_time_s: None,
            last_time_s: 0.0,
            low_pass: Biquad::butterworth(1.0, dt_s, false),
            high_pass: Biquad::butterworth(1.0, dt_s, true),
            filters_primed: false,
            low_sum_squares: Vector3::zeros(),
            high_sum_squares: Vector3::zeros(),
            quiet_sum_wrench: Vector3::zeros(),
            quiet_sum_gain: Vector3::zeros(),
            quiet_samples: 0,
            max_abs_wrench: Vector3::zeros(),
            saturated_steps: 0,
            steps: 0,
        }
    }

    /// One control step: the true tracking error, the wrench asked for, the adaptive gains.
    #[inline]
    pub fn record(
        &mut self,
        time_s: f64,
        error: &Vector3<f64>,
        wrench: &Vector3<f64>,
        gain: &Vector3<f64>,
        saturated: bool,
    ) {
        self.steps += 1;
        if saturated {
            self.saturated_steps += 1;
        }
        self.max_abs_wrench = self.max_abs_wrench.sup(&wrench.abs());
        if time_s >= self.quiet_window_s[0] && time_s <= self.quiet_window_s[1] {
            self.quiet_sum_wrench += wrench;
            self.quiet_sum_gain += gain;
            self.quiet_samples += 1;
        }
        if time_s < self.metric_start_s {
            return;
        }
        self.samples += 1;
        let abs_error = error.abs();
        self.sum_squares += error.component_mul(error);
        self.sum_abs += abs_error;
        self.max_abs = self.max_abs.sup(&abs_error);
        let g = &mut self.gram;
        let (ex, ey, epsi) = (error[0], error[1], error[2]);
        g[(0, 0)] += ex * ex;
        g[(0, 1)] += ex * ey;
        g[(0, 2)] += ex * epsi;
        g[(1, 1)] += ey * ey;
        g[(1, 2)] += ey * epsi;
        g[(2, 2)] += epsi * epsi;
        if let Some(previous) = self.previous_wrench {
            self.total_variation += (wrench - previous).abs();
        }
        self.previous_wrench = Some(*wrench);
        if self.first_metric_time_s.is_none() {
            self.first_metric_time_s = Some(time_s);
        }
        self.last_time_s = time_s;
        if !self.filters_primed {
            self.low_pass.prime(wrench);
            self.high_pass.prime(wrench);
            self.filters_primed = true;
        }
        let low = self.low_pass.filter(wrench);
        let high = self.high_pass.filter(wrench);
        self.low_sum_squares += low.component_mul(&low);
        self.high_sum_squares += high.component_mul(&high);
    }

    pub fn summary(&self) -> Summary {
        let n = self.samples.max(1) as f64;
        let axis = |index: usize| AxisMetrics {
            norm: self.sum_squares[index].sqrt(),
            mean: self.sum_abs[index] / n,
            max: self.max_abs[index],
        };
        let (x, y, psi) = (axis(0), axis(1), axis(2));
        let frobenius = self.sum_squares.iter().sum::<f64>().sqrt();
        let mut gram = self.gram;
        gram.fill_lower_triangle_with_upper_triangle();
        let sigma_max = gram
            .symmetric_eigenvalues()
            .iter()
            .cloned()
            .fold(0.0f64, f64::max)
            .sqrt();
        let span_s = self
            .first_metric_time_s
            .map(|first| self.last_time_s - first)
            .unwrap_or(0.0);
        let per_second = |value: f64| if span_s > 0.0 { value / span_s } else { 0.0 };
        let ratio = |axis: usize| {
            let low = self.low_sum_squares[axis];
            if low > 0.0 {
                (self.high_sum_squares[axis] / low).sqrt()
            } else {
                0.0
            }
        };
        let quiet = self.quiet_samples.max(1) as f64;
        Summary {
            metrics: Metrics {
                x,
                y,
                psi,
                combined: CombinedMetrics {
                    norm: frobenius,
                    mean: (x.mean + y.mean + psi.mean) / 3.0,
                    sigma_max,
                },
            },
            chattering_tv_per_s: [0, 1, 2].map(|a| per_second(self.total_variation[a])),
            chattering_hf_ratio: [0, 1, 2].map(ratio),
            quiet_mean_wrench: [0, 1, 2].map(|a| self.quiet_sum_wrench[a] / quiet),
            quiet_mean_gain: [0, 1, 2].map(|a| self.quiet_sum_gain[a] / quiet),
            max_abs_wrench: [0, 1, 2].map(|a| self.max_abs_wrench[a]),
            saturated_fraction: self.saturated_steps as f64 / self.steps.max(1) as f64,
            metric_samples: self.samples,
            quiet_samples: self.quiet_samples,
            last_time_s: self.last_time_s,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_one_semantics_on_known_errors() {
        let mut accumulator = MetricsAccumulator::new(0.001, 1.0, [0.0, 0.5]);
        // Before metric start: counted for the quiet window and peaks only.
        accumulator.record(
            0.5,
            &Vector3::new(9.0, 9.0, 9.0),
            &Vector3::new(-4.0, 0.0, 0.0),
            &Vector3::new(2.0, 2.0, 2.0),
            true,
        );
        accumulator.record(
            1.0,
            &Vector3::new(3.0, 0.0, 0.0),
            &Vector3::new(1.0, 0.0, 0.0),
            &Vector3::zeros(),
            false,
        );
        accumulator.record(
            2.0,
            &Vector3::new(-4.0, 0.0, 1.0),
            &Vector3::new(3.0, -1.0, 0.0),
            &Vector3::zeros(),
            false,
        );
        let summary = accumulator.summary();
        assert_eq!(summary.metrics.x.norm, 5.0);
        assert_eq!(summary.metrics.x.mean, 3.5);
        assert_eq!(summary.metrics.x.max, 4.0);
        assert_eq!(summary.metrics.psi.max, 1.0);
        assert!((summary.metrics.combined.norm - 26f64.sqrt()).abs() < 1e-12);
        assert_eq!(summary.chattering_tv_per_s, [2.0, 1.0, 0.0]);
        assert_eq!(summary.quiet_mean_wrench, [-4.0, 0.0, 0.0]);
        assert_eq!(summary.quiet_mean_gain, [2.0, 2.0, 2.0]);
        assert_eq!(summary.max_abs_wrench, [4.0, 1.0, 0.0]);
        assert!((summary.saturated_fraction - 1.0 / 3.0).abs() < 1e-12);
        // sigma_max of [[3,0,0],[-4,0,1]]: sqrt of the largest eigenvalue of E^T E.
        let gram = Matrix3::<f64>::new(25.0, 0.0, -4.0, 0.0, 0.0, 0.0, -4.0, 0.0, 1.0);
        let expected = gram.symmetric_eigenvalues().max().sqrt();
        assert!((summary.metrics.combined.sigma_max - expected).abs() < 1e-12);
    }

    #[test]
    fn high_frequency_ratio_separates_a_fast_wobble() {
        let dt = 0.001;
        let mut slow = MetricsAccumulator::new(dt, 0.0, [0.0, 1.0]);
        let mut fast = MetricsAccumulator::new(dt, 0.0, [0.0, 1.0]);
        for n in 0..20000 {
            let t = n as f64 * dt;
            let base = 10.0 * (0.2 * t).sin() + 20.0;
            slow.record(
                t,
                &Vector3::zeros(),
                &Vector3::repeat(base),
                &Vector3::zeros(),
                false,
            );
            let wobble = if n % 2 == 0 { 5.0 } else { -5.0 };
            fast.record(
                t,
                &Vector3::zeros(),
                &Vector3::repeat(base + wobble),
                &Vector3::zeros(),
                false,
            );
        }
        assert!(slow.summary().chattering_hf_ratio[0] < 0.01);
        assert!(fast.summary().chattering_hf_ratio[0] > 0.1);
    }
}
