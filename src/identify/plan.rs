//! The excitation plan (`auvpilot identify --plan`): steps per axis, then combined steps, as
//! MANUAL_CONTROL inputs (x surge, y sway, r yaw, -1000..1000) on a schedule, each step
//! followed by a rest, sized so the vehicle stays inside the area it is given.
//!
//! Steps of both signs and several amplitudes excite the linear and the quadratic damping and
//! the thrust curve with its dead band; the rests between them show the decay (inertia against
//! damping) with no thrust at all.

use std::fmt::Write as _;

use serde::{Deserialize, Serialize};

use auvpilot_core::vehicle::VehicleSpec;

/// One step: inputs held for `duration_s` from `start_s`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Segment {
    pub start_s: f64,
    pub duration_s: f64,
    pub x: i16,
    pub y: i16,
    pub r: i16,
}

/// The schedule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Plan {
    pub joystick_gain: f64,
    pub segment: Vec<Segment>,
}

/// Limits a plan keeps to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanLimits {
    /// Largest input as a fraction of full stick (before the joystick gain).
    pub max_input: f64,
    /// The vehicle stays within this distance of its start (m), by the base model's speeds.
    pub area_radius_m: f64,
    pub joystick_gain: f64,
}

/// Relative amplitudes and nominal durations of one axis's steps (both signs, small to large).
const STEPS: [(f64, f64); 7] = [
    (0.3, 8.0),
    (-0.6, 6.0),
    (0.6, 5.0),
    (-0.3, 6.0),
    (1.0, 4.0),
    (-1.0, 4.0),
    (0.45, 6.0),
];
const REST_S: f64 = 4.0;

/// Steady speed of an axis under `force` by the base vehicle's damping `d u + d2 u^2 = force`.
fn steady_speed(linear: f64, quadratic: f64, force: f64) -> f64 {
    if quadratic > 0.0 {
        (-linear + (linear * linear + 4.0 * quadratic * force).sqrt()) / (2.0 * quadratic)
    } else {
        force / linear.max(1e-6)
    }
}

/// The plan for `base` within `limits`.
pub fn plan(base: &VehicleSpec, limits: &PlanLimits) -> Result<Plan, String> {
    if !(limits.max_input > 0.0 && limits.max_input <= 1.0) {
        return Err(format!("--max-input {}: must be in (0, 1]", limits.max_input));
    }
    if !(limits.area_radius_m > 0.0) {
        return Err(format!("--area-m {}: must be > 0", limits.area_radius_m));
    }
    let allocation = auvpilot_core::allocation::Allocation::from_spec(&base.actuator)
        .map_err(|error| format!("base vehicle: {error}"))?;
    let full = allocation.axis_limits();
    let h = &base.hydrodynamics;
    let damping = [(-h.x_u, -h.x_uu), (-h.y_v, -h.y_vv)];
    let mut segments = Vec::new();
    let mut t = 5.0;
    for axis in 0..3 {
        for (relative, nominal_s) in STEPS {
            let input = relative * limits.max_input;
            let duration_s = if axis < 2 {
                let force = input.abs() * limits.joystick_gain * full[axis];
                let speed = steady_speed(damping[axis].0, damping[axis].1, force);
                // Out and back over the axis's steps: each step may use half the radius.
                nominal_s.min(0.5 * limits.area_radius_m / speed.max(1e-6)).max(1.0)
            } else {
                nominal_s
            };
            let value = (input * 1000.0).round() as i16;
            let mut inputs = [0i16; 3];
            inputs[axis] = value;
            segments.push(Segment { start_s: t, duration_s, x: inputs[0], y: inputs[1], r: inputs[2] });
            t += duration_s + REST_S;
        }
    }
    // Combined: surge and sway with yaw, for the coupling (Coriolis and Munk) terms.
    for (x, y, r) in [(0.4, 0.0, 0.25), (0.6, 0.0, -0.4), (0.0, 0.4, 0.25), (0.0, -0.6, -0.4)] {
        let scale = |value: f64| (value * limits.max_input / 0.7 * 1000.0).round().clamp(-1000.0, 1000.0) as i16;
        segments.push(Segment { start_s: t, duration_s: 8.0, x: scale(x), y: scale(y), r: scale(r) });
        t += 8.0 + REST_S;
    }
    Ok(Plan { joystick_gain: limits.joystick_gain, segment: segments })
}

impl Plan {
    /// MANUAL_CONTROL (x, y, r) at `time_s` from the plan's start.
    pub fn inputs_at(&self, time_s: f64) -> [i16; 3] {
        self.segment
            .iter()
            .find(|s| time_s >= s.start_s && time_s < s.start_s + s.duration_s)
            .map_or([0; 3], |s| [s.x, s.y, s.r])
    }

    /// When the last step ends, plus a rest.
    pub fn duration_s(&self) -> f64 {
        self.segment.last().map_or(0.0, |s| s.start_s + s.duration_s + REST_S + 2.0)
    }

    /// The plan as TOML, with a comment saying how to fly it.
    pub fn to_toml(&self) -> Result<String, String> {
        let mut text = String::new();
        let _ = writeln!(
            text,
            "# Excitation plan of `auvpilot identify --plan`: MANUAL_CONTROL x (surge), y (sway), r (yaw)\n\
             # in -1000..1000, z = 500, sent at 20 Hz from start_s for duration_s, neutral in between,\n\
             # with ArduSub armed in MANUAL at JS gain {}. {:.0} s in all. Record it with the tlog.",
            self.joystick_gain,
            self.duration_s()
        );
        text.push_str(&toml::to_string(self).map_err(|error| format!("plan: {error}"))?);
        Ok(text)
    }
}
