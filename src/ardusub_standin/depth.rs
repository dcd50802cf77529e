//! The stand-in's vertical axis and ALT_HOLD, which the 3-DOF plant does not have: a heave
//! model with buoyancy, ArduSub's depth hold on the climb stick, and its heading hold on the yaw
//! stick. The constants are fitted to the recorded ArduSub 4.5.0 SITL flights
//! (`tests/data/ardusub/README.md`):
//!
//! - MANUAL, z = 500: the vehicle rose at 0.095 m/s and floated at about 0.12 m; z = 200
//!   (throttle -0.3 at gain 0.5) took it down at 0.354 m/s. With quadratic drag `c w |w|` and
//!   the thrust `T out |out|` of ArduSub's SITL thrusters (no thrust within +-25 us of 1500) that
//!   is `B / c = 0.095^2` and `(0.09 T - B) / c = 0.354^2`;
//! - ALT_HOLD: yaw rates of 0.143, 0.292 and 0.440 rad/s at r = 200, 300, 400 (RC 1540, 1560,
//!   1580 us at gain 0.5): 0.0074 rad/s per microsecond beyond a dead zone of 20 us.
//!
//! ArduSub's own logic, read from its source: `mode_althold.cpp` (`control_depth`: the climb
//! stick is a climb-rate demand through `Attitude.cpp`'s `get_pilot_desired_climb_rate`, THR_DZ
//! 100 either side of mid stick, PILOT_SPEED_UP 500 cm/s; the position controller holds where
//! the target stops; `run_pre`: the yaw stick through `pwm_to_angle_dz_trim` is a yaw-rate demand,
//! and 250 ms after it returns to the dead zone the heading is held).

use auvpilot_core::maths::wrap_angle_rad;

/// Heave: mass with added mass (kg), buoyancy (N, up), quadratic drag (N s^2/m^2), both vertical
/// thrusters at full output (N).
const HEAVE_MASS_KG: f64 = 20.0;
const BUOYANCY_N: f64 = 0.45;
const HEAVE_DRAG_N_S2_M2: f64 = 50.0;
const VERTICAL_THRUST_N: f64 = 74.6;
/// Where the floating vehicle's depth sensor reads (the recorded 0.12-0.15 m).
pub const SURFACE_DEPTH_M: f64 = 0.12;
/// ArduSub's SITL thrusters give no thrust within 25 us of 1500 (of 400).
const THRUSTER_DEAD_BAND: f64 = 25.0 / 400.0;

/// Normalised thrust of a motor output in [-1, 1]: `out |out|`, none in the dead band.
pub fn sitl_thrust(output: f64) -> f64 {
    let output = output.clamp(-1.0, 1.0);
    if output.abs() <= THRUSTER_DEAD_BAND {
        0.0
    } else {
        output * output.abs()
    }
}

/// The vehicle's depth and vertical speed (both positive down).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Heave {
    pub depth_m: f64,
    pub down_m_s: f64,
}

impl Default for Heave {
    fn default() -> Self {
        Heave {
            depth_m: SURFACE_DEPTH_M,
            down_m_s: 0.0,
        }
    }
}

impl Heave {
    /// One step of `dt_s` with ArduSub's throttle `throttle_up` in [-1, 1] (positive climbs; the
    /// vertical motors push down at `-throttle_up`).
    pub fn step(&mut self, dt_s: f64, throttle_up: f64) {
        let drag_n = HEAVE_DRAG_N_S2_M2 * self.down_m_s * self.down_m_s.abs();
        let down_n = VERTICAL_THRUST_N * sitl_thrust(-throttle_up) - BUOYANCY_N - drag_n;
        self.down_m_s += down_n / HEAVE_MASS_KG * dt_s;
        self.depth_m += self.down_m_s * dt_s;
        if self.depth_m <= SURFACE_DEPTH_M && self.down_m_s < 0.0 {
            // Floating: buoyancy holds it at the surface.
            self.depth_m = SURFACE_DEPTH_M;
            self.down_m_s = 0.0;
        }
    }
}

/// THR_DZ (of the 0..1000 throttle input) and PILOT_SPEED_UP / _DN (m/s), ArduSub's defaults.
const THROTTLE_DEAD_ZONE: f64 = 100.0;
const PILOT_SPEED_M_S: f64 = 5.0;
/// The stand-in's depth controller (ArduSub's position controller in spirit): depth error to
/// vertical speed (1/s), speed error to throttle (P, I).
const DEPTH_P_PER_S: f64 = 1.0;
const SPEED_P: f64 = 2.0;
const SPEED_I_PER_S: f64 = 2.0;
const MAX_SPEED_M_S: f64 = 1.0;

/// `Attitude.cpp`, `get_pilot_desired_climb_rate`: the throttle channel's input in 0..1000
/// (`(pwm - 1100) / 800`) to a climb rate (m/s, positive up), zero within THR_DZ of mid stick.
pub fn pilot_climb_rate_m_s(throttle_pwm_us: i16) -> f64 {
    let control_in = ((f64::from(throttle_pwm_us) - 1100.0) / 800.0 * 1000.0).clamp(0.0, 1000.0);
    let top = 500.0 + THROTTLE_DEAD_ZONE;
    let bottom = 500.0 - THROTTLE_DEAD_ZONE;
    if control_in > top {
        PILOT_SPEED_M_S * (control_in - top) / (1000.0 - top)
    } else if control_in < bottom {
        PILOT_SPEED_M_S * (control_in - bottom) / bottom
    } else {
        0.0
    }
}

/// ALT_HOLD's depth hold: the target moves at the pilot's climb rate and stays where the stick
/// leaves it; the throttle drives the vehicle onto it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthHold {
    pub target_m: f64,
    integral: f64,
}

impl DepthHold {
    /// Entering ALT_HOLD: hold where the vehicle is.
    pub fn new(heave: &Heave) -> Self {
        DepthHold {
            target_m: heave.depth_m,
            integral: 0.0,
        }
    }

    /// The throttle (positive up) for one step, with the pilot's climb rate `climb_m_s`.
    pub fn throttle(&mut self, climb_m_s: f64, heave: &Heave, dt_s: f64) -> f64 {
        self.target_m = (self.target_m - climb_m_s * dt_s).max(SURFACE_DEPTH_M);
        let wanted_down_m_s = (DEPTH_P_PER_S * (self.target_m - heave.depth_m) - climb_m_s)
            .clamp(-MAX_SPEED_M_S, MAX_SPEED_M_S);
        let error = wanted_down_m_s - heave.down_m_s;
        self.integral = (self.integral + SPEED_I_PER_S * error * dt_s).clamp(-1.0, 1.0);
        -(SPEED_P * error + self.integral).clamp(-1.0, 1.0)
    }
}

/// Yaw rate per microsecond of the yaw channel beyond its dead zone (rad/s / us), and the dead
/// zone (us), as ALT_HOLD flew them in the recording.
const YAW_RATE_PER_US_RAD_S: f64 = 0.0074;
const YAW_DEAD_ZONE_US: f64 = 20.0;
/// ArduSub holds the heading this long after the yaw stick returns (`run_pre`, 250 ms).
const YAW_SETTLE_S: f64 = 0.25;
/// The stand-in's attitude controller: heading error to rate (1/s), rate error to yaw input.
const HEADING_P_PER_S: f64 = 4.5;
const RATE_P: f64 = 1.0;
const RATE_I_PER_S: f64 = 4.0;

/// ALT_HOLD's yaw-rate demand (rad/s, positive clockwise) of the yaw channel's RC override.
pub fn yaw_rate_demand_rad_s(yaw_pwm_us: i16) -> f64 {
    let offset_us = f64::from(yaw_pwm_us) - 1500.0;
    let beyond_us = (offset_us.abs() - YAW_DEAD_ZONE_US).max(0.0);
    offset_us.signum() * beyond_us * YAW_RATE_PER_US_RAD_S
}

/// ALT_HOLD's heading: a rate demand while the stick asks for one, the heading held after.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct HeadingHold {
    held_rad: Option<f64>,
    last_demand_s: f64,
    integral: f64,
}

impl HeadingHold {
    /// The yaw input in [-1, 1] for one step at `time_s`.
    pub fn yaw_input(
        &mut self,
        demand_rad_s: f64,
        yaw_rad: f64,
        yaw_rate_rad_s: f64,
        time_s: f64,
        dt_s: f64,
    ) -> f64 {
        let target_rate = if demand_rad_s != 0.0 || time_s < self.last_demand_s + YAW_SETTLE_S {
            if demand_rad_s != 0.0 {
                self.last_demand_s = time_s;
            }
            self.held_rad = None;
            demand_rad_s
        } else {
            let held = *self.held_rad.get_or_insert(yaw_rad);
            HEADING_P_PER_S * wrap_angle_rad(held - yaw_rad)
        };
        let error = target_rate - yaw_rate_rad_s;
        self.integral = (self.integral + RATE_I_PER_S * error * dt_s).clamp(-0.5, 0.5);
        (RATE_P * error + self.integral).clamp(-1.0, 1.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settle(throttle_up: f64) -> Heave {
        let mut heave = Heave {
            depth_m: 5.0,
            down_m_s: 0.0,
        };
        for _ in 0..10_000 {
            heave.step(0.001, throttle_up);
        }
        heave
    }

    #[test]
    fn heave_rises_and_sinks_at_the_recorded_speeds() {
        // Neutral: rises at 0.095 m/s; throttle -0.3 (z = 200 at gain 0.5): down at 0.354.
        assert!(
            (settle(0.0).down_m_s + 0.095).abs() < 0.002,
            "{:?}",
            settle(0.0)
        );
        assert!(
            (settle(-0.3).down_m_s - 0.354).abs() < 0.003,
            "{:?}",
            settle(-0.3)
        );
        // Within the thrusters' dead band nothing pushes: it rises as at neutral.
        assert!((settle(-0.06).down_m_s + 0.095).abs() < 0.002);
        let mut floating = Heave::default();
        floating.step(0.001, 0.0);
        assert_eq!(floating.depth_m, SURFACE_DEPTH_M);
    }

    #[test]
    fn depth_hold_goes_to_the_stick_s_depth_and_stays() {
        let mut heave = Heave::default();
        let mut hold = DepthHold::new(&heave);
        // z = 200 at gain 0.5: RC 1380, below the dead zone: down at 0.625 m/s asked.
        assert!((pilot_climb_rate_m_s(1380) + 0.625).abs() < 1e-9);
        assert_eq!(pilot_climb_rate_m_s(1500), 0.0);
        assert_eq!(pilot_climb_rate_m_s(1560), 0.0);
        for step in 0..60_000 {
            let climb = if step < 8_000 { -0.625 } else { 0.0 };
            let throttle = hold.throttle(climb, &heave, 0.001);
            heave.step(0.001, throttle);
        }
        assert!(
            (heave.depth_m - hold.target_m).abs() < 0.01,
            "{heave:?} {hold:?}"
        );
        assert!(hold.target_m > 5.0, "{hold:?}");
    }

    #[test]
    fn the_yaw_stick_is_a_rate_with_a_dead_zone() {
        assert_eq!(yaw_rate_demand_rad_s(1515), 0.0);
        assert!((yaw_rate_demand_rad_s(1580) - 0.444).abs() < 1e-9);
        assert!((yaw_rate_demand_rad_s(1460) + 0.148).abs() < 1e-9);
        let mut hold = HeadingHold::default();
        // Holding: a heading error turns back; a demand is followed.
        assert!(hold.yaw_input(0.0, 0.0, 0.0, 1.0, 0.001) == 0.0);
        assert!(hold.yaw_input(0.0, -0.1, 0.0, 1.001, 0.001) > 0.0);
        assert!(hold.yaw_input(-0.3, 0.0, 0.0, 2.0, 0.001) < 0.0);
    }
}
