//! The join of `docs/controller.md`: a reference that starts at the vehicle's pose and
//! velocity and blends onto the trajectory over `T_j` with a quintic per axis, so that
//! `e(0) = e_dot(0) = 0` and no start-up spike is asked of the thrusters.

use nalgebra::Vector3;

use super::Reference;
use crate::maths::{rotation, wrap_angle_rad};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Join {
    start_time_s: f64,
    duration_s: f64,
    /// `P(tau) = sum a_i tau^i` per axis, `a_0..a_5`.
    coefficients: [Vector3<f64>; 6],
}

/// Peak `|P_ddot| T^2 / |p0|` of the quintic from an offset `p0` at rest (`10 / sqrt(3)`).
const OFFSET_PEAK_ACCELERATION: f64 = 5.773_502_691_896_258;
/// Peak `|P_dot| T / |p0|` of the same quintic.
const OFFSET_PEAK_RATE: f64 = 1.875;
/// Peak `|P_ddot| T / |v0|` of the quintic that takes a rate offset `v0` back to zero
/// (`|d/ds (1 - 18 s^2 + 32 s^3 - 15 s^4)|` at `s = 0.243`).
const RATE_PEAK_ACCELERATION: f64 = 3.940_233_953;

/// What a join may ask of the vehicle on top of the trajectory it joins.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JoinLimits {
    pub acceleration_m_s2: f64,
    pub yaw_rate_rad_s: f64,
    pub yaw_acceleration_rad_s2: f64,
}

impl JoinLimits {
    /// The shortest join (at least `min_duration_s`) whose offset from `p0`, `v0` stays within
    /// the limits: `|P_ddot| <= c_p |p0| / T^2 + c_v |v0| / T` per plane and yaw, and
    /// `|P_dot| <= |v0| + 1.875 |p0| / T` for the yaw rate, each solved for `T`.
    pub fn shortest_duration_s(
        &self,
        p0: &Vector3<f64>,
        v0: &Vector3<f64>,
        min_duration_s: f64,
    ) -> f64 {
        let for_acceleration = |offset: f64, rate: f64, limit: f64| {
            // limit T^2 - c_v rate T - c_p offset = 0, the positive root.
            let b = RATE_PEAK_ACCELERATION * rate;
            (b + (b * b + 4.0 * limit * OFFSET_PEAK_ACCELERATION * offset).sqrt()) / (2.0 * limit)
        };
        let plane = for_acceleration(p0.xy().norm(), v0.xy().norm(), self.acceleration_m_s2);
        let yaw = for_acceleration(p0[2].abs(), v0[2].abs(), self.yaw_acceleration_rad_s2);
        let spare_yaw_rate = self.yaw_rate_rad_s - v0[2].abs();
        let yaw_rate = if spare_yaw_rate > 0.0 {
            OFFSET_PEAK_RATE * p0[2].abs() / spare_yaw_rate
        } else {
            0.0
        };
        min_duration_s.max(plane).max(yaw).max(yaw_rate)
    }
}

impl Join {
    /// A join from the vehicle's `eta_ned`, `nu_body` onto `target` (the trajectory at
    /// `start_time_s`), lasting `duration_s`.
    pub fn new(
        start_time_s: f64,
        duration_s: f64,
        eta_ned: &Vector3<f64>,
        nu_body: &Vector3<f64>,
        target: &Reference,
    ) -> Self {
        let eta_dot = rotation(eta_ned[2]) * nu_body;
        let (p0, v0) = Self::offsets(eta_ned, &eta_dot, target);
        Self::from_offsets(start_time_s, duration_s, [p0, v0, -target.eta_ddot])
    }

    /// A join from a vehicle at `eta_ned` moving at `eta_dot_ned` onto `target`, as short as
    /// `limits` allow (and at least `min_duration_s`).
    pub fn within_limits(
        start_time_s: f64,
        min_duration_s: f64,
        limits: &JoinLimits,
        eta_ned: &Vector3<f64>,
        eta_dot_ned: &Vector3<f64>,
        target: &Reference,
    ) -> Self {
        let (p0, v0) = Self::offsets(eta_ned, eta_dot_ned, target);
        let duration_s = limits.shortest_duration_s(&p0, &v0, min_duration_s);
        // The reference starts with the path's acceleration (offset 0), not at zero: cancelling
        // a turn's or a speed-up's acceleration over a long join would make the offset swing
        // by `a T^2 / 58` (5 rad for a 0.2 rad/s^2 turn joined over 40 s).
        Self::from_offsets(start_time_s, duration_s, [p0, v0, Vector3::zeros()])
    }

    /// The vehicle's pose and rate less the target's (heading wrapped).
    fn offsets(
        eta_ned: &Vector3<f64>,
        eta_dot_ned: &Vector3<f64>,
        target: &Reference,
    ) -> (Vector3<f64>, Vector3<f64>) {
        let mut p0 = eta_ned - target.eta;
        p0[2] = wrap_angle_rad(p0[2]);
        (p0, eta_dot_ned - target.eta_dot)
    }

    /// The quintic from the offsets `[p0, v0, a0]` (pose, rate, acceleration) to zero over
    /// `duration_s`.
    fn from_offsets(start_time_s: f64, duration_s: f64, initial: [Vector3<f64>; 3]) -> Self {
        let [p0, v0, a0] = initial;
        let t = duration_s;
        let coefficients = [
            p0,
            v0,
            a0 / 2.0,
            (p0 * -20.0 - v0 * (12.0 * t) - a0 * (3.0 * t * t)) / (2.0 * t.powi(3)),
            (p0 * 30.0 + v0 * (16.0 * t) + a0 * (3.0 * t * t)) / (2.0 * t.powi(4)),
            (p0 * -12.0 - v0 * (6.0 * t) - a0 * (t * t)) / (2.0 * t.powi(5)),
        ];
        Join {
            start_time_s,
            duration_s,
            coefficients,
        }
    }

    pub fn end_time_s(&self) -> f64 {
        self.start_time_s + self.duration_s
    }

    pub fn start_time_s(&self) -> f64 {
        self.start_time_s
    }

    pub fn duration_s(&self) -> f64 {
        self.duration_s
    }

    /// The offset `P`, `P_dot`, `P_ddot` at `time_s` (zero after the join).
    pub fn offset(&self, time_s: f64) -> Reference {
        let tau = time_s - self.start_time_s;
        if !(0.0..self.duration_s).contains(&tau) {
            return Reference::hold(Vector3::zeros());
        }
        let a = &self.coefficients;
        let position =
            a[0] + (a[1] + (a[2] + (a[3] + (a[4] + a[5] * tau) * tau) * tau) * tau) * tau;
        let rate = a[1]
            + (a[2] * 2.0 + (a[3] * 3.0 + (a[4] * 4.0 + a[5] * (5.0 * tau)) * tau) * tau) * tau;
        let acceleration =
            a[2] * 2.0 + (a[3] * 6.0 + (a[4] * 12.0 + a[5] * (20.0 * tau)) * tau) * tau;
        Reference {
            eta: position,
            eta_dot: rate,
            eta_ddot: acceleration,
        }
    }

    /// `eta_c(t) + P(t)` and its derivatives.
    pub fn apply(&self, time_s: f64, reference: &Reference) -> Reference {
        let offset = self.offset(time_s);
        Reference {
            eta: reference.eta + offset.eta,
            eta_dot: reference.eta_dot + offset.eta_dot,
            eta_ddot: reference.eta_ddot + offset.eta_ddot,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn join_starts_on_the_vehicle_and_ends_on_the_trajectory() {
        let target = Reference {
            eta: Vector3::new(0.0, 100.0, 0.0),
            eta_dot: Vector3::new(1.0, 0.0, -0.01),
            eta_ddot: Vector3::new(0.0, -0.01, 0.0),
        };
        let eta = Vector3::new(0.0, 110.0, 0.3);
        let nu = Vector3::new(0.2, -0.1, 0.05);
        let join = Join::new(5.0, 20.0, &eta, &nu, &target);
        let start = join.apply(5.0, &target);
        assert!((start.eta - eta).norm() < 1e-12);
        assert!((start.eta_dot - rotation(eta[2]) * nu).norm() < 1e-12);
        assert!(start.eta_ddot.norm() < 1e-12);
        let end = join.offset(25.0 - 1e-9);
        assert!(end.eta.norm() < 1e-6 && end.eta_dot.norm() < 1e-6 && end.eta_ddot.norm() < 1e-5);
        // Rate is the derivative of the offset.
        let h = 1e-6;
        let numeric = (join.offset(12.0 + h).eta - join.offset(12.0 - h).eta) / (2.0 * h);
        assert!((numeric - join.offset(12.0).eta_dot).norm() < 1e-6);
        let numeric = (join.offset(12.0 + h).eta_dot - join.offset(12.0 - h).eta_dot) / (2.0 * h);
        assert!((numeric - join.offset(12.0).eta_ddot).norm() < 1e-6);
    }
}
