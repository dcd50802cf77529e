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
/// The steps aim to stay within this fraction of the radius (the coast after each step and
/// the combined turns take some of the rest).
const AREA_MARGIN: f64 = 0.7;

/// Steady speed of an axis under `force` by the base vehicle's damping `d u + d2 u^2 = force`.
fn steady_speed(linear: f64, quadratic: f64, force: f64) -> f64 {
    if quadratic > 0.0 {
        (-linear + (linear * linear + 4.0 * quadratic * force).sqrt()) / (2.0 * quadratic)
    } else {
        force / linear.max(1e-6)
    }
}

/// The plan for `base` within `limits`: steps sized by the base model's steady speeds, then
/// flown on the base model (the simulator, through ArduSub's mixing) and the surge and sway
/// steps shortened until the flight stays within the area (thruster asymmetry and the
/// coupling terms move the vehicle off the stepped axis too).
pub fn plan(base: &VehicleSpec, limits: &PlanLimits) -> Result<Plan, String> {
    let mut plan = first_plan(base, limits)?;
    for _ in 0..8 {
        let farthest_m = super::synthetic::farthest_m(base, &plan)?;
        if farthest_m <= limits.area_radius_m {
            return Ok(plan);
        }
        plan = shortened(&plan, 0.9 * limits.area_radius_m / farthest_m);
    }
    Err(format!(
        "no plan keeps {} within {} m: give a larger --area-m or a smaller --max-input",
        base.name, limits.area_radius_m
    ))
}

/// `plan` with its surge and sway steps `factor` as long (at least 1 s), re-timed.
fn shortened(plan: &Plan, factor: f64) -> Plan {
    let mut t = plan.segment.first().map_or(0.0, |s| s.start_s);
    let segment = plan
        .segment
        .iter()
        .map(|s| {
            let duration_s = if s.x != 0 || s.y != 0 {
                (s.duration_s * factor).max(1.0)
            } else {
                s.duration_s
            };
            let out = Segment {
                start_s: t,
                duration_s,
                ..*s
            };
            t += duration_s + REST_S;
            out
        })
        .collect();
    Plan {
        joystick_gain: plan.joystick_gain,
        segment,
    }
}

fn first_plan(base: &VehicleSpec, limits: &PlanLimits) -> Result<Plan, String> {
    if !(limits.max_input > 0.0 && limits.max_input <= 1.0) {
        return Err(format!(
            "--max-input {}: must be in (0, 1]",
            limits.max_input
        ));
    }
    if limits.area_radius_m.is_nan() || limits.area_radius_m <= 0.0 {
        return Err(format!("--area-m {}: must be > 0", limits.area_radius_m));
    }
    let allocation = auvpilot_core::allocation::Allocation::from_spec(&base.actuator)
        .map_err(|error| format!("base vehicle: {error}"))?;
    let full = allocation.axis_limits();
    let h = &base.hydrodynamics;
    let damping = [(-h.x_u, -h.x_uu), (-h.y_v, -h.y_vv)];
    let mut segments = Vec::new();
    let mut t = 5.0;
    // Where the steps so far have taken the vehicle (m, along surge and sway: the heading is
    // the start's until the yaw steps).
    let mut position_m = [0.0f64; 2];
    let inertia = base.inertia_diag();
    for axis in 0..3 {
        for (relative, nominal_s) in STEPS {
            let input = relative * limits.max_input;
            let duration_s = if axis < 2 {
                let force = input.abs() * limits.joystick_gain * full[axis];
                let speed = steady_speed(damping[axis].0, damping[axis].1, force).max(1e-6);
                // The coast after the step: about one time constant m / (d + d2 u) at speed.
                let coast_m =
                    speed * REST_S.min(inertia[axis] / (damping[axis].0 + damping[axis].1 * speed));
                let sign = input.signum();
                let radius_m = AREA_MARGIN * limits.area_radius_m;
                let across_m = position_m[1 - axis];
                let along_room_m = (radius_m * radius_m - across_m * across_m).max(0.0).sqrt();
                let room_m = along_room_m - sign * position_m[axis] - coast_m;
                let duration_s = nominal_s.min(room_m / speed).max(1.0);
                position_m[axis] += sign * (speed * duration_s + coast_m);
                duration_s
            } else {
                nominal_s
            };
            let value = (input * 1000.0).round() as i16;
            let mut inputs = [0i16; 3];
            inputs[axis] = value;
            segments.push(Segment {
                start_s: t,
                duration_s,
                x: inputs[0],
                y: inputs[1],
                r: inputs[2],
            });
            t += duration_s + REST_S;
        }
    }
    // Combined: surge and sway with yaw, for the coupling (Coriolis and Munk) terms.
    for (x, y, r) in [
        (0.4, 0.0, 0.25),
        (0.6, 0.0, -0.4),
        (0.0, 0.4, 0.25),
        (0.0, -0.6, -0.4),
    ] {
        let scale = |value: f64| {
            (value * limits.max_input / 0.7 * 1000.0)
                .round()
                .clamp(-1000.0, 1000.0) as i16
        };
        segments.push(Segment {
            start_s: t,
            duration_s: 8.0,
            x: scale(x),
            y: scale(y),
            r: scale(r),
        });
        t += 8.0 + REST_S;
    }
    Ok(Plan {
        joystick_gain: limits.joystick_gain,
        segment: segments,
    })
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
        self.segment
            .last()
            .map_or(0.0, |s| s.start_s + s.duration_s + REST_S + 2.0)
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
