//! Flying ArduSub in depth hold (ALT_HOLD, mode 2), the mode pilots fly these vehicles in.
//!
//! What ALT_HOLD does with MANUAL_CONTROL (ArduSub's `mode_althold.cpp` and `Attitude.cpp`):
//! - x and y are forward and lateral thrust exactly as in MANUAL (`run_post`:
//!   `channel_forward->norm_input()`), so the wrench mapping of [`super::mixing`] holds;
//! - z is a climb-rate demand (`control_depth`: `get_pilot_desired_climb_rate` of the throttle
//!   channel's 0..1000 input, nothing within THR_DZ of mid stick, PILOT_SPEED_UP / _DN beyond),
//!   and the depth is held where the demand stops;
//! - r is a yaw-rate demand (`run_pre`: `pwm_to_angle_dz_trim` with the yaw channel's dead
//!   zone, `get_pilot_desired_yaw_rate`), the heading held 250 ms after it returns to zero.
//!
//! So the service drives the climb stick toward the mission's depth (z of the item being flown,
//! `depth_m` when it has none) and lets it go neutral within `depth_tolerance_m`, where
//! ArduSub's own depth controller holds; and the yaw stick carries a yaw-rate demand from the
//! heading law `r = r_ref + k (psi_ref - psi)` instead of a yaw moment. ArduSub's current
//! source also takes a depth target in ALT_HOLD (SET_POSITION_TARGET_GLOBAL_INT with z not
//! ignored, `GCS_MAVLink_Sub.cpp`); the climb stick is used here because every ArduSub with
//! ALT_HOLD takes it, and it keeps SYSID_MYGCS's one message the only command.

use auvpilot_core::maths::wrap_angle_rad;
use auvpilot_core::validation::{self, ValidationError};
use serde::{Deserialize, Serialize};

use super::SubMode;

/// `vehicle_link.ardusub.mode`: the ArduSub mode the service flies in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LinkMode {
    /// MANUAL (19): x, y, r are thrust; z neutral, the vehicle floats up on its buoyancy.
    #[default]
    Manual,
    /// ALT_HOLD (2): ArduSub holds depth; z drives it to the mission's depth, r is a yaw rate.
    DepthHold,
}

impl LinkMode {
    pub fn sub_mode(self) -> SubMode {
        match self {
            LinkMode::Manual => SubMode::Manual,
            LinkMode::DepthHold => SubMode::AltHold,
        }
    }
}

/// How the service flies depth hold (`[vehicle_link.ardusub]`, read with the rest).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DepthHoldConfig {
    /// The depth (m, positive down) of a mission item that gives none (z = 0 or NaN).
    pub depth_m: f64,
    /// Within this of the target depth the climb stick is neutral: ArduSub holds.
    pub depth_tolerance_m: f64,
    /// Climb rate asked per metre of depth error (1/s), up to `max_climb_m_s`.
    pub depth_gain_per_s: f64,
    pub max_climb_m_s: f64,
    /// ArduSub's THR_DZ (of the 0..1000 throttle input) and PILOT_SPEED_UP (m/s; PILOT_SPEED_DN
    /// 0 uses it both ways).
    pub throttle_dead_zone: f64,
    pub pilot_speed_m_s: f64,
    /// ALT_HOLD's yaw rate per microsecond of the yaw channel beyond its dead zone (rad/s) and
    /// that dead zone (us, RC4_DZ times the gain), as ArduSub 4.5.0 SITL flew them.
    pub yaw_rate_per_us_rad_s: f64,
    pub yaw_dead_zone_us: f64,
    /// The heading law's gain (1/s): rate demand per radian of heading error.
    pub heading_gain_per_s: f64,
}

impl Default for DepthHoldConfig {
    fn default() -> Self {
        DepthHoldConfig {
            depth_m: 1.0,
            depth_tolerance_m: 0.03,
            depth_gain_per_s: 0.5,
            max_climb_m_s: 0.3,
            throttle_dead_zone: 100.0,
            pilot_speed_m_s: 5.0,
            yaw_rate_per_us_rad_s: 0.0074,
            yaw_dead_zone_us: 20.0,
            heading_gain_per_s: 1.0,
        }
    }
}

impl DepthHoldConfig {
    pub fn validate(&self, prefix: &str) -> Result<(), ValidationError> {
        let key = |name: &str| format!("{prefix}.{name}");
        for (name, value) in [
            ("depth_tolerance_m", self.depth_tolerance_m),
            ("depth_gain_per_s", self.depth_gain_per_s),
            ("max_climb_m_s", self.max_climb_m_s),
            ("pilot_speed_m_s", self.pilot_speed_m_s),
            ("yaw_rate_per_us_rad_s", self.yaw_rate_per_us_rad_s),
            ("heading_gain_per_s", self.heading_gain_per_s),
        ] {
            validation::positive(&key(name), value)?;
        }
        validation::check(
            &key("depth_m"),
            self.depth_m,
            self.depth_m.is_finite() && self.depth_m >= 0.0,
            "must be >= 0 (m, positive down)",
        )?;
        validation::check(
            &key("throttle_dead_zone"),
            self.throttle_dead_zone,
            (0.0..=400.0).contains(&self.throttle_dead_zone),
            "must be in [0, 400] (ArduSub's THR_DZ range)",
        )?;
        validation::check(
            &key("yaw_dead_zone_us"),
            self.yaw_dead_zone_us,
            (0.0..200.0).contains(&self.yaw_dead_zone_us),
            "must be in [0, 200) us",
        )?;
        Ok(())
    }

    /// MANUAL_CONTROL z (0..1000) for a climb rate `climb_m_s` (positive up) at joystick gain
    /// `gain`: the inverse of `joystick.cpp` (RC3 = 1500 + 0.8 gain (z - 500), so the throttle
    /// input is 500 + gain (z - 500)) and `get_pilot_desired_climb_rate`.
    pub fn climb_input(&self, climb_m_s: f64, gain: f64) -> i16 {
        if climb_m_s == 0.0 || !climb_m_s.is_finite() {
            return 500;
        }
        let dead_zone = self.throttle_dead_zone;
        let beyond = (climb_m_s.abs() / self.pilot_speed_m_s).min(1.0) * (500.0 - dead_zone);
        // Two past the dead zone's edge, so the smallest demand still moves after ArduSub's
        // truncation to whole microseconds.
        let input_offset = climb_m_s.signum() * (dead_zone + 2.0 + beyond);
        (500.0 + input_offset / gain).round().clamp(0.0, 1000.0) as i16
    }

    /// z for the vehicle at `depth_m` going to `target_m`: neutral within the tolerance.
    pub fn depth_input(&self, depth_m: f64, target_m: f64, gain: f64) -> i16 {
        let error_m = depth_m - target_m;
        if error_m.abs() <= self.depth_tolerance_m || !error_m.is_finite() {
            return 500;
        }
        let climb_m_s =
            (self.depth_gain_per_s * error_m).clamp(-self.max_climb_m_s, self.max_climb_m_s);
        self.climb_input(climb_m_s, gain)
    }

    /// MANUAL_CONTROL r for a yaw rate (rad/s, clockwise positive): past the dead zone by the
    /// rate's share, `0.4 gain` microseconds per unit of r (`joystick.cpp`).
    pub fn yaw_rate_input(&self, rate_rad_s: f64, gain: f64) -> i16 {
        if rate_rad_s == 0.0 || !rate_rad_s.is_finite() {
            return 0;
        }
        // One microsecond past the dead zone, for ArduSub's truncation.
        let offset_us = self.yaw_dead_zone_us + 1.0 + rate_rad_s.abs() / self.yaw_rate_per_us_rad_s;
        (rate_rad_s.signum() * offset_us / (0.4 * gain))
            .round()
            .clamp(-1000.0, 1000.0) as i16
    }

    /// The heading law: the reference's yaw rate plus the gain times the heading error.
    pub fn yaw_rate_demand(
        &self,
        heading_ref_rad: f64,
        yaw_rate_ref_rad_s: f64,
        heading_rad: f64,
    ) -> f64 {
        yaw_rate_ref_rad_s + self.heading_gain_per_s * wrap_angle_rad(heading_ref_rad - heading_rad)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_climb_stick_inverts_ardusubs_climb_rate() {
        let config = DepthHoldConfig::default();
        // Neutral, and just past THR_DZ both ways at gain 0.5 (throttle input 602 / 398).
        assert_eq!(config.climb_input(0.0, 0.5), 500);
        assert_eq!(config.climb_input(1e-6, 0.5), 704);
        assert_eq!(config.climb_input(-1e-6, 0.5), 296);
        // 0.3 m/s up at gain 0.5: 602 + 0.06 * 400 = 626 -> z = 752.
        assert_eq!(config.climb_input(0.3, 0.5), 752);
        // Through ArduSub's rate (beyond the dead zone: 5 m/s * (input - 600) / 400).
        let input = 500.0 + 0.5 * (f64::from(config.climb_input(-0.2, 0.5)) - 500.0);
        let rate = 5.0 * (input - 400.0) / 400.0;
        assert!((rate + 0.2).abs() < 0.03, "{rate}");
        // Deeper than the target: climb; within the tolerance: neutral.
        assert!(config.depth_input(2.5, 2.0, 0.5) > 500);
        assert!(config.depth_input(1.0, 2.0, 0.5) < 500);
        assert_eq!(config.depth_input(2.02, 2.0, 0.5), 500);
    }

    #[test]
    fn the_yaw_stick_carries_a_rate_past_the_dead_zone() {
        let config = DepthHoldConfig::default();
        assert_eq!(config.yaw_rate_input(0.0, 0.5), 0);
        // 0.44 rad/s: 21 + 59.5 us, at 0.2 us per unit: r = 402 (the recording: r = 400).
        assert_eq!(config.yaw_rate_input(0.44, 0.5), 402);
        assert_eq!(config.yaw_rate_input(-0.44, 0.5), -402);
        let demand = config.yaw_rate_demand(0.1, 0.05, -0.1);
        assert!((demand - 0.25).abs() < 1e-12);
        // Across the wrap the short way round.
        let demand = config.yaw_rate_demand(3.1, 0.0, -3.1);
        assert!(demand < 0.0 && demand > -0.1, "{demand}");
        let bad = DepthHoldConfig {
            throttle_dead_zone: 500.0,
            ..Default::default()
        };
        assert_eq!(
            bad.validate("v").unwrap_err().to_string(),
            "v.throttle_dead_zone = 500: must be in [0, 400] (ArduSub's THR_DZ range)"
        );
    }
}
