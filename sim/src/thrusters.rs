//! Thruster dynamics: what the water gets of a command. Each actuator channel (a thruster, or one
//! axis of an ideal wrench actuator) passes its normalised command through
//!
//! 1. a dead band: `|c| < dead_band` gives no thrust (an ESC's neutral band, about +-25 us of the
//!    1100-1900 us range for a T200, i.e. 3 % of the command range);
//! 2. a first-order lag `T f_dot = c - f` (no published figure for the T200; simulators use
//!    0.05-0.1 s), discretised exactly over the plant step;
//! 3. a rate limit `|f_dot| <= rate_limit_per_s` (0: none).
//!
//! The link carries the command; the plant applies `f`. Absent, the actuator is ideal (the
//! paper's assumption) and the simulator takes the commands as they come, bit for bit.

use auvpilot_core::allocation::MAX_THRUSTERS;
pub use auvpilot_core::thrusters::{apply_dead_band, ThrusterDynamicsSpec};

/// The channels' thrust state during a run.
#[derive(Debug, Clone, PartialEq)]
pub struct ThrusterDynamics {
    spec: ThrusterDynamicsSpec,
    /// Normalised thrust each channel delivers now.
    thrust: [f64; MAX_THRUSTERS],
    /// `1 - exp(-dt / T)` for the plant step (1 when there is no lag).
    lag_gain: f64,
    /// Largest change per step (infinite when unlimited).
    max_step_change: f64,
}

impl ThrusterDynamics {
    pub fn new(spec: ThrusterDynamicsSpec, dt_s: f64) -> Self {
        let lag_gain = if spec.time_constant_s > 0.0 {
            1.0 - (-dt_s / spec.time_constant_s).exp()
        } else {
            1.0
        };
        let max_step_change = if spec.rate_limit_per_s > 0.0 {
            spec.rate_limit_per_s * dt_s
        } else {
            f64::INFINITY
        };
        ThrusterDynamics {
            spec,
            thrust: [0.0; MAX_THRUSTERS],
            lag_gain,
            max_step_change,
        }
    }

    pub fn spec(&self) -> &ThrusterDynamicsSpec {
        &self.spec
    }

    /// The normalised thrust of each channel now.
    pub fn thrust(&self) -> &[f64; MAX_THRUSTERS] {
        &self.thrust
    }

    /// Advances one plant step towards `commands` and returns the thrust to apply over it
    /// (as normalised commands, for the allocation's `wrench_from_commands`).
    pub fn step(&mut self, commands: &[f32], out: &mut [f32; MAX_THRUSTERS]) {
        for (index, thrust) in self.thrust.iter_mut().enumerate() {
            let command = commands
                .get(index)
                .map(|c| f64::from(*c))
                .filter(|c| c.is_finite())
                .unwrap_or(0.0)
                .clamp(-1.0, 1.0);
            let target = apply_dead_band(command, self.spec.dead_band);
            let change = (self.lag_gain * (target - *thrust))
                .clamp(-self.max_step_change, self.max_step_change);
            *thrust += change;
            out[index] = *thrust as f32;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lag_reaches_63_percent_after_one_time_constant() {
        let spec = ThrusterDynamicsSpec {
            time_constant_s: 0.1,
            ..Default::default()
        };
        let mut dynamics = ThrusterDynamics::new(spec, 0.001);
        let mut out = [0.0f32; MAX_THRUSTERS];
        for _ in 0..100 {
            dynamics.step(&[1.0], &mut out);
        }
        assert!((dynamics.thrust()[0] - (1.0 - (-1.0f64).exp())).abs() < 1e-9);
    }

    #[test]
    fn dead_band_and_rate_limit() {
        let spec = ThrusterDynamicsSpec {
            time_constant_s: 0.0,
            dead_band: 0.03,
            rate_limit_per_s: 2.0,
        };
        let mut dynamics = ThrusterDynamics::new(spec, 0.01);
        let mut out = [0.0f32; MAX_THRUSTERS];
        dynamics.step(&[0.02, 1.0, f32::NAN], &mut out);
        assert_eq!(dynamics.thrust()[0], 0.0);
        assert!((dynamics.thrust()[1] - 0.02).abs() < 1e-12);
        assert_eq!(dynamics.thrust()[2], 0.0);
        assert!(ThrusterDynamicsSpec {
            dead_band: 1.5,
            ..spec
        }
        .validate("thruster_dynamics")
        .unwrap_err()
        .contains("thruster_dynamics.dead_band = 1.5"));
    }
}
