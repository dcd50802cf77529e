//! One-dimensional motion profiles with bounded acceleration: the progress `s(t)` along a path
//! primitive (metres along a line or an arc, radians of a turn in place), with analytic first and
//! second derivatives.

/// Progress, rate and acceleration along a primitive at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Progress {
    pub position: f64,
    pub rate: f64,
    pub acceleration: f64,
}

/// A trapezoidal (or triangular) speed profile from `start_rate` to `end_rate` over `length`,
/// cruising at `peak_rate`, with `|acceleration| <= max_acceleration`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrapezoidProfile {
    pub length: f64,
    start_rate: f64,
    peak_rate: f64,
    end_rate: f64,
    max_acceleration: f64,
    accelerate_s: f64,
    cruise_s: f64,
    decelerate_s: f64,
}

impl TrapezoidProfile {
    /// Callers guarantee `length >= 0`, `0 <= start_rate, end_rate <= cruise_rate`, and
    /// `cruise_rate, max_acceleration > 0`. If the length is too short to reach `end_rate`, the
    /// end rate is lowered (or raised) to what the acceleration allows.
    pub fn new(
        length: f64,
        cruise_rate: f64,
        max_acceleration: f64,
        start_rate: f64,
        end_rate: f64,
    ) -> Self {
        let a = max_acceleration;
        let v0 = start_rate.min(cruise_rate);
        // The end rate reachable from the start rate within the length.
        let reachable_max = (v0 * v0 + 2.0 * a * length).sqrt();
        let reachable_min = (v0 * v0 - 2.0 * a * length).max(0.0).sqrt();
        let v2 = end_rate
            .min(cruise_rate)
            .clamp(reachable_min, reachable_max);
        let accelerate_distance = |peak: f64| (peak * peak - v0 * v0) / (2.0 * a);
        let decelerate_distance = |peak: f64| (peak * peak - v2 * v2) / (2.0 * a);
        let mut peak = cruise_rate;
        if accelerate_distance(peak) + decelerate_distance(peak) > length {
            // Triangular: the peak where both ramps just meet.
            peak = ((2.0 * a * length + v0 * v0 + v2 * v2) / 2.0)
                .sqrt()
                .max(v0.max(v2));
        }
        let accelerate_s = (peak - v0).max(0.0) / a;
        let decelerate_s = (peak - v2).max(0.0) / a;
        let cruise_distance =
            (length - accelerate_distance(peak) - decelerate_distance(peak)).max(0.0);
        let cruise_s = if peak > 0.0 {
            cruise_distance / peak
        } else {
            0.0
        };
        TrapezoidProfile {
            length,
            start_rate: v0,
            peak_rate: peak,
            end_rate: v2,
            max_acceleration: a,
            accelerate_s,
            cruise_s,
            decelerate_s,
        }
    }

    pub fn duration_s(&self) -> f64 {
        self.accelerate_s + self.cruise_s + self.decelerate_s
    }

    pub fn end_rate(&self) -> f64 {
        self.end_rate
    }

    /// The profile at `time_s` since its start (clamped to the end).
    pub fn sample(&self, time_s: f64) -> Progress {
        let a = self.max_acceleration;
        let t = time_s.max(0.0);
        if t < self.accelerate_s {
            return Progress {
                position: self.start_rate * t + 0.5 * a * t * t,
                rate: self.start_rate + a * t,
                acceleration: a,
            };
        }
        let after_accelerate =
            self.start_rate * self.accelerate_s + 0.5 * a * self.accelerate_s.powi(2);
        let t = t - self.accelerate_s;
        if t < self.cruise_s {
            return Progress {
                position: after_accelerate + self.peak_rate * t,
                rate: self.peak_rate,
                acceleration: 0.0,
            };
        }
        let after_cruise = after_accelerate + self.peak_rate * self.cruise_s;
        let t = (t - self.cruise_s).min(self.decelerate_s);
        if t < self.decelerate_s {
            return Progress {
                position: after_cruise + self.peak_rate * t - 0.5 * a * t * t,
                rate: self.peak_rate - a * t,
                acceleration: -a,
            };
        }
        Progress {
            position: self.length,
            rate: self.end_rate,
            acceleration: 0.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check_consistency(profile: &TrapezoidProfile) {
        // Rate is the derivative of position and acceleration that of rate (central differences).
        let h = 1e-5;
        let mut t = 0.01;
        while t < profile.duration_s() - 0.01 {
            let before = profile.sample(t - h);
            let after = profile.sample(t + h);
            let here = profile.sample(t);
            assert!(((after.position - before.position) / (2.0 * h) - here.rate).abs() < 1e-6);
            assert!(here.acceleration.abs() <= profile.max_acceleration + 1e-12);
            t += 0.0371;
        }
        let end = profile.sample(profile.duration_s());
        assert!((end.position - profile.length).abs() < 1e-9, "{end:?}");
    }

    #[test]
    fn trapezoid_and_triangle_reach_the_end() {
        check_consistency(&TrapezoidProfile::new(50.0, 1.0, 0.2, 0.0, 0.0));
        check_consistency(&TrapezoidProfile::new(1.0, 1.0, 0.2, 0.0, 0.0));
        check_consistency(&TrapezoidProfile::new(20.0, 1.0, 0.2, 1.0, 1.0));
        check_consistency(&TrapezoidProfile::new(20.0, 1.0, 0.2, 0.0, 1.0));
    }

    #[test]
    fn at_speed_profile_is_uniform() {
        let profile = TrapezoidProfile::new(100.0, 1.0, 0.2, 1.0, 1.0);
        assert_eq!(profile.duration_s(), 100.0);
        let p = profile.sample(37.0);
        assert_eq!((p.position, p.rate, p.acceleration), (37.0, 1.0, 0.0));
    }
}
