//! Thruster dynamics as a vehicle file describes them (`[thruster_dynamics]`, next to
//! `[actuator]`): a dead band, a first-order lag and a rate limit per actuator channel. The plant
//! applies them (the simulator's `ThrusterDynamics`); the navigation filter models them.

use serde::{Deserialize, Serialize};

/// `[thruster_dynamics]` of a vehicle file: the same figures for every channel.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ThrusterDynamicsSpec {
    /// First-order time constant (0: thrust follows the command at once).
    pub time_constant_s: f64,
    /// Commands below this magnitude (fraction of full command) give no thrust.
    pub dead_band: f64,
    /// Largest change of the normalised thrust per second (0: unlimited).
    pub rate_limit_per_s: f64,
}

impl Default for ThrusterDynamicsSpec {
    fn default() -> Self {
        ThrusterDynamicsSpec {
            time_constant_s: 0.0,
            dead_band: 0.0,
            rate_limit_per_s: 0.0,
        }
    }
}

impl ThrusterDynamicsSpec {
    /// Checks every value; the message names `prefix.key` and the value.
    pub fn validate(&self, prefix: &str) -> Result<(), String> {
        for (key, value, ok) in [
            (
                "time_constant_s",
                self.time_constant_s,
                self.time_constant_s >= 0.0,
            ),
            (
                "dead_band",
                self.dead_band,
                (0.0..1.0).contains(&self.dead_band),
            ),
            (
                "rate_limit_per_s",
                self.rate_limit_per_s,
                self.rate_limit_per_s >= 0.0,
            ),
        ] {
            if !(value.is_finite() && ok) {
                let rule = if key == "dead_band" {
                    "in [0, 1)"
                } else {
                    ">= 0"
                };
                return Err(format!("{prefix}.{key} = {value}: must be {rule}"));
            }
        }
        Ok(())
    }
}

/// `c` with its magnitude below `dead_band` set to zero.
#[inline]
pub fn apply_dead_band(command: f64, dead_band: f64) -> f64 {
    if command.abs() < dead_band {
        0.0
    } else {
        command
    }
}
