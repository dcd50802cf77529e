//! `[navigation]`: the filter's own model of the loop (autopilot configuration, separate from the
//! plant's truth in `[sensors]` and the vehicle file's `[thruster_dynamics]`).

use serde::{Deserialize, Serialize};

use crate::validation;

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NavConfig {
    /// Measurement standard deviations the filter assumes.
    pub position_m: f64,
    pub velocity_m_s: f64,
    pub heading_rad: f64,
    pub yaw_rate_rad_s: f64,
    /// The thrusters as the filter models them (first-order lag, dead band, rate limit).
    pub thruster_time_constant_s: f64,
    pub thruster_dead_band: f64,
    pub thruster_rate_limit_per_s: f64,
    /// Expected time from sampling to arrival (the service maps the plant's clock from arrival
    /// times, which cannot tell the plant's clock offset from the latency).
    pub latency_s: f64,
    /// The controller acts on the state predicted this far beyond the control instant (the
    /// thrust it commands now builds up over about the thruster time constant). Absent: the
    /// thruster time constant.
    pub control_lead_s: Option<f64>,
    /// Process noise: white acceleration on `[u, v, r]` (m/s^2, m/s^2, rad/s^2), standard
    /// deviation over one second.
    pub acceleration_noise: [f64; 3],
    /// Random walk of the disturbance acceleration estimate (unmodelled forces, model error).
    pub disturbance_noise: [f64; 3],
    /// Random walk of the water current estimate (north, east), m/s over one second.
    pub current_noise: f64,
    /// Standard deviation of the current at start (m/s; its estimate starts at zero).
    pub current_initial_m_s: f64,
    /// A measurement whose innovation exceeds this many standard deviations on any component is
    /// an outlier (refused and counted); 0 turns the gate off.
    pub gate_sigma: f64,
    /// Each refusal multiplies the covariance by this (>= 1): the process noise since the last
    /// fusion was too small, so the gate widens until a sustained model error is fused.
    pub inflation_factor: f64,
    /// The process noise so inflated relaxes back to the configured one with this time
    /// constant (0: at once).
    pub inflation_decay_s: f64,
    /// This many outliers in a row on one stream re-anchor the states it carries on it (a real
    /// jump, e.g. a USBL fix after drifting, or a model error the inflation did not catch).
    pub outliers_to_reset: u32,
    /// How far back a measurement may arrive and still be fused in sequence.
    pub history_s: f64,
    /// Heading (ATTITUDE or AUV_STATE) older than this at a control instant: failsafe.
    pub heading_timeout_s: f64,
    /// Position older than this: dead reckoning ...
    pub position_timeout_s: f64,
    /// ... for at most this long, then failsafe.
    pub dead_reckon_s: f64,
    /// Largest step of the plant's clock accepted as continuous; beyond it (either way) the
    /// plant is taken to have rebooted or jumped and the filter starts again.
    pub max_time_jump_s: f64,
    /// A heading tracking error beyond this at a control instant means the law is diverging
    /// (the vehicle is starting to spin): failsafe, zero thrust until disarmed. Off when absent.
    pub max_heading_error_rad: Option<f64>,
    /// Likewise for the yaw-rate error (estimated against the reference's): it grows first
    /// when a law starts to spin the vehicle. Off when absent.
    pub max_yaw_rate_error_rad_s: Option<f64>,
}

impl Default for NavConfig {
    fn default() -> Self {
        NavConfig {
            position_m: 0.05,
            velocity_m_s: 0.02,
            heading_rad: 0.01,
            yaw_rate_rad_s: 0.005,
            thruster_time_constant_s: 0.0,
            thruster_dead_band: 0.0,
            thruster_rate_limit_per_s: 0.0,
            latency_s: 0.0,
            control_lead_s: None,
            acceleration_noise: [0.05, 0.05, 0.1],
            disturbance_noise: [0.02, 0.02, 0.05],
            current_noise: 0.0002,
            current_initial_m_s: 0.1,
            gate_sigma: 6.0,
            inflation_factor: 4.0,
            inflation_decay_s: 30.0,
            outliers_to_reset: 5,
            history_s: 1.0,
            heading_timeout_s: 0.5,
            position_timeout_s: 1.0,
            dead_reckon_s: 2.0,
            max_time_jump_s: 10.0,
            max_heading_error_rad: None,
            max_yaw_rate_error_rad_s: None,
        }
    }
}

impl NavConfig {
    /// How far ahead of the control instant the controller looks.
    pub fn lead_s(&self) -> f64 {
        self.control_lead_s.unwrap_or(self.thruster_time_constant_s)
    }

    /// Checks every value; the message names the key, the value and the rule.
    pub fn validate(&self, prefix: &str) -> Result<(), String> {
        use validation::{non_negative, positive, Rule};
        let key = |name: &str| format!("{prefix}.{name}");
        let rules: [(&str, f64, Rule); 16] = [
            ("position_m", self.position_m, positive),
            ("velocity_m_s", self.velocity_m_s, positive),
            ("heading_rad", self.heading_rad, positive),
            ("yaw_rate_rad_s", self.yaw_rate_rad_s, positive),
            ("history_s", self.history_s, positive),
            ("heading_timeout_s", self.heading_timeout_s, positive),
            ("position_timeout_s", self.position_timeout_s, positive),
            ("max_time_jump_s", self.max_time_jump_s, positive),
            (
                "thruster_time_constant_s",
                self.thruster_time_constant_s,
                non_negative,
            ),
            (
                "thruster_rate_limit_per_s",
                self.thruster_rate_limit_per_s,
                non_negative,
            ),
            ("gate_sigma", self.gate_sigma, non_negative),
            ("dead_reckon_s", self.dead_reckon_s, non_negative),
            ("latency_s", self.latency_s, non_negative),
            ("current_noise", self.current_noise, non_negative),
            (
                "current_initial_m_s",
                self.current_initial_m_s,
                non_negative,
            ),
            ("inflation_decay_s", self.inflation_decay_s, non_negative),
        ];
        for (name, value, rule) in rules {
            rule(&key(name), value)?;
        }
        let optional: [(&str, Option<f64>, Rule); 3] = [
            (
                "max_heading_error_rad",
                self.max_heading_error_rad,
                positive,
            ),
            (
                "max_yaw_rate_error_rad_s",
                self.max_yaw_rate_error_rad_s,
                positive,
            ),
            ("control_lead_s", self.control_lead_s, non_negative),
        ];
        for (name, value, rule) in optional {
            if let Some(value) = value {
                rule(&key(name), value)?;
            }
        }
        let inflation = self.inflation_factor;
        validation::check(
            &key("inflation_factor"),
            inflation,
            inflation >= 1.0,
            "must be >= 1",
        )?;
        let dead_band = self.thruster_dead_band;
        let ok = (0.0..1.0).contains(&dead_band);
        validation::check(
            &key("thruster_dead_band"),
            dead_band,
            ok,
            "must be in [0, 1)",
        )?;
        for (axis, value) in self.acceleration_noise.iter().enumerate() {
            positive(&key(&format!("acceleration_noise[{axis}]")), *value)?;
        }
        for (axis, value) in self.disturbance_noise.iter().enumerate() {
            non_negative(&key(&format!("disturbance_noise[{axis}]")), *value)?;
        }
        Ok(())
    }
}
