//! ArduSub's pilot-input path, from MANUAL_CONTROL to the thrusters, and its inverse.
//!
//! In ArduSub (MANUAL mode, no roll, pitch or throttle input) a MANUAL_CONTROL axis value
//! `a` in [-1000, 1000] becomes a thruster demand in three steps:
//!
//! 1. `ArduSub/joystick.cpp`, `transform_manual_control_to_rc_override`: an RC override of
//!    `pwm = 1500 + a * 0.4 * gain` microseconds (integer, constrained to 1100..1900), `gain` being
//!    the pilot gain (`JS_GAIN_DEFAULT` at boot, 0.5 by default; the joystick's gain buttons
//!    change it, and the service never presses them);
//! 2. `ArduSub/mode_manual.cpp`, `ModeManual::run`: `forward`, `lateral` and `yaw` inputs of
//!    `norm_input() = (pwm - 1500) / 400` (the yaw one scaled by `ACRO_YAW_P / 4.5`, 1 with the
//!    default), so an input is `a * gain / 1000` up to the 1100..1900 limit;
//! 3. `libraries/AP_Motors/AP_Motors6DOF.cpp`, `output_armed_stabilizing_vectored`: each
//!    horizontal motor's thrust `clamp(forward * F + lateral * L + yaw * Y, -1, 1)` with the
//!    Vectored frame's factors ([`VECTORED_FACTORS`], from `setup_motors`), times its
//!    `MOT_n_DIRECTION`.
//!
//! The service inverts this per axis: `a = 1000 * (W / W_full) / gain`, where `W` is the
//! controller's surge force, sway force or yaw moment and `W_full` what the frame delivers with
//! that input alone at 1 ([`FullScale`], for each sign: asymmetric thrusters push harder forward
//! than in reverse). `W_full` comes from the vehicle file through the same factors, or from the
//! configuration.

use auvpilot_core::allocation::Allocation;
use auvpilot_core::thrust_curve::ThrustCurve;
use auvpilot_core::validation::{self, ValidationError};
use auvpilot_core::vehicle::{ActuatorSpec, ThrusterSpec, VehicleSpec};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// (forward, lateral, yaw) factor of each horizontal motor of ArduSub's Vectored frame
/// (`AP_Motors6DOF::setup_motors`, `SUB_FRAME_VECTORED`, motors 1-4: front right, front left,
/// rear right, rear left). Motors 5 and 6 are vertical and take no horizontal input.
pub const VECTORED_FACTORS: [[f64; 3]; 4] = [
    [-1.0, 1.0, 1.0],
    [-1.0, -1.0, -1.0],
    [1.0, 1.0, -1.0],
    [1.0, -1.0, 1.0],
];

/// RC trim and range ArduSub's pilot channels use (`joystick.cpp`, `RC_Channel::norm_input`).
const PWM_TRIM_US: f64 = 1500.0;
const PWM_RANGE_US: f64 = 400.0;

/// `joystick.cpp`: the RC override of one MANUAL_CONTROL axis, in whole microseconds.
pub fn joystick_pwm_us(axis: i16, gain: f64) -> i32 {
    // C++ converts the float to int16_t by truncation before constrain_int16.
    let pwm = (f64::from(axis) * 0.4 * gain + PWM_TRIM_US).trunc() as i32;
    pwm.clamp(1100, 1900)
}

/// `RC_Channel::norm_input` of a pilot channel (min 1100, trim 1500, max 1900).
pub fn norm_input(pwm_us: i32) -> f64 {
    ((f64::from(pwm_us) - PWM_TRIM_US) / PWM_RANGE_US).clamp(-1.0, 1.0)
}

/// `output_armed_stabilizing_vectored` for horizontal inputs only: each motor's thrust demand
/// in [-1, 1] before its direction.
pub fn vectored_motor_outputs(forward: f64, lateral: f64, yaw: f64) -> [f64; 4] {
    VECTORED_FACTORS.map(|[f, l, y]| (forward * f + lateral * l + yaw * y).clamp(-1.0, 1.0))
}

/// Which thruster of the vehicle file each Vectored motor drives, and with which sign (the
/// mounting, which `MOT_n_DIRECTION` absorbs on a real vehicle).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VectoredWiring {
    pub thruster: [usize; 4],
    pub sign: [f64; 4],
}

impl VectoredWiring {
    /// Matches the four motors to the vehicle's four horizontal thrusters by direction and yaw
    /// sense; refuses a layout that is not a Vectored frame.
    pub fn for_vehicle(vehicle: &VehicleSpec) -> Result<Self, String> {
        let thrusters: &[ThrusterSpec] = match &vehicle.actuator {
            ActuatorSpec::Thrusters { thrusters } => thrusters,
            ActuatorSpec::Wrench { .. } => {
                return Err(format!(
                    "vehicle {}: a wrench actuator, not ArduSub's Vectored frame of four thrusters",
                    vehicle.name
                ))
            }
        };
        if thrusters.len() != 4 {
            return Err(format!(
                "vehicle {}: {} thrusters, ArduSub's Vectored frame has 4 horizontal ones",
                vehicle.name,
                thrusters.len()
            ));
        }
        let mut wiring = VectoredWiring {
            thruster: [0; 4],
            sign: [1.0; 4],
        };
        let mut used = [false; 4];
        for (motor, [forward, lateral, yaw]) in VECTORED_FACTORS.iter().enumerate() {
            let best = thrusters
                .iter()
                .enumerate()
                .filter(|(index, _)| !used[*index])
                .map(|(index, thruster)| {
                    let (sin, cos) = thruster.angle_deg.to_radians().sin_cos();
                    let moment = thruster.x_m * sin - thruster.y_m * cos;
                    (index, forward * cos + lateral * sin, moment)
                })
                // Turning the vehicle the way the yaw factor says (the same direction at the
                // opposite corner turns it the other way).
                .filter(|(_, score, moment)| (moment * score.signum()).signum() == yaw.signum())
                .max_by(|a, b| a.1.abs().total_cmp(&b.1.abs()));
            // Aligned with the factor's direction within 35 degrees (|score| = sqrt 2 cos).
            let matched = best.filter(|(_, score, _)| score.abs() > 1.15);
            let Some((index, score, _)) = matched else {
                return Err(format!(
                    "vehicle {}: no thruster matches ArduSub Vectored motor {} (forward {forward}, \
                     lateral {lateral}, yaw {yaw})",
                    vehicle.name,
                    motor + 1
                ));
            };
            used[index] = true;
            wiring.thruster[motor] = index;
            wiring.sign[motor] = score.signum();
        }
        Ok(wiring)
    }

    /// The vehicle's thruster commands for the motors' outputs.
    pub fn thruster_commands(&self, motor_outputs: &[f64; 4]) -> [f32; 4] {
        let mut commands = [0.0f32; 4];
        for motor in 0..4 {
            commands[self.thruster[motor]] = (self.sign[motor] * motor_outputs[motor]) as f32;
        }
        commands
    }
}

/// What the frame delivers on each axis with that MANUAL_CONTROL input alone at full scale
/// (motor input 1), for a positive and a negative demand.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FullScale {
    /// [positive, negative] surge force, N.
    pub surge_n: [f64; 2],
    pub sway_n: [f64; 2],
    /// [positive, negative] yaw moment, N m.
    pub yaw_nm: [f64; 2],
}

impl FullScale {
    /// Through ArduSub's Vectored mixing and the vehicle's thrusters.
    pub fn for_vehicle(vehicle: &VehicleSpec) -> Result<Self, String> {
        let wiring = VectoredWiring::for_vehicle(vehicle)?;
        let allocation = Allocation::from_spec(&vehicle.actuator)
            .map_err(|error| format!("vehicle {}: {error}", vehicle.name))?;
        let axis = |index: usize, sign: f64| {
            let mut input = [0.0; 3];
            input[index] = sign;
            let outputs = vectored_motor_outputs(input[0], input[1], input[2]);
            let wrench = allocation.wrench_from_commands(&wiring.thruster_commands(&outputs));
            (wrench[index] * sign).max(0.0)
        };
        let scale = FullScale {
            surge_n: [axis(0, 1.0), axis(0, -1.0)],
            sway_n: [axis(1, 1.0), axis(1, -1.0)],
            yaw_nm: [axis(2, 1.0), axis(2, -1.0)],
        };
        scale.validate("full_scale")?;
        Ok(scale)
    }

    /// Every full-scale force and moment, [positive, negative] side, must be > 0.
    pub fn validate(&self, prefix: &str) -> Result<(), ValidationError> {
        for (name, pair) in [
            ("surge_n", self.surge_n),
            ("sway_n", self.sway_n),
            ("yaw_nm", self.yaw_nm),
        ] {
            for (side, value) in pair.into_iter().enumerate() {
                validation::positive(&format!("{prefix}.{name}[{side}]"), value)?;
            }
        }
        Ok(())
    }

    fn of(&self, axis: usize, demand: f64) -> f64 {
        let pair = [self.surge_n, self.sway_n, self.yaw_nm][axis];
        if demand >= 0.0 {
            pair[0]
        } else {
            pair[1]
        }
    }
}

/// The service's side of the mapping: the controller's wrench to MANUAL_CONTROL x, y, r.
#[derive(Debug, Clone, PartialEq)]
pub struct JoystickMap {
    pub gain: f64,
    pub full_scale: FullScale,
    /// The motors' thrust curve (the vehicle file's `[thrust_curve]`, linear when absent):
    /// an axis' share of its full scale is a thrust, the motor input the curve's inverse.
    pub curve: ThrustCurve,
}

impl JoystickMap {
    /// `[x, y, r]` in [-1000, 1000] for `wrench` = (surge N, sway N, yaw N m); a non-finite
    /// demand is neutral.
    pub fn inputs(&self, wrench: &Vector3<f64>) -> [i16; 3] {
        // Each axis' share of its full scale: the inputs were thrust linear in them.
        let mut shares = [0.0; 3];
        for (axis, share) in shares.iter_mut().enumerate() {
            let demand = wrench[axis];
            if demand.is_finite() {
                *share = demand / self.full_scale.of(axis, demand);
            }
        }
        let motor_inputs = self.through_curve(shares);
        motor_inputs.map(|motor_input| {
            (1000.0 * motor_input / self.gain)
                .round()
                .clamp(-1000.0, 1000.0) as i16
        })
    }

    /// The inputs whose Vectored mixing gives each motor the output its share of thrust needs:
    /// the shares mixed into per-motor thrusts, each through the curve's inverse, and back to
    /// inputs by least squares (the factor columns are orthogonal, each of norm 2: `F^T o / 4`).
    /// Per motor, not per axis: with a convex curve two axes' thrusts do not add up in the
    /// outputs. Linear: the shares themselves.
    fn through_curve(&self, shares: [f64; 3]) -> [f64; 3] {
        if self.curve == ThrustCurve::Linear {
            return shares;
        }
        let outputs = vectored_motor_outputs(shares[0], shares[1], shares[2])
            // One microsecond of the 400 us half range is the output's step.
            .map(|thrust| self.curve.output_for(thrust, 1.0 / PWM_RANGE_US));
        let mut inputs = [0.0; 3];
        for (factors, output) in VECTORED_FACTORS.iter().zip(outputs) {
            for (input, factor) in inputs.iter_mut().zip(factors) {
                *input += factor * output / 4.0;
            }
        }
        inputs
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bluerov2() -> VehicleSpec {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/sim/vehicles/bluerov2.toml");
        VehicleSpec::from_file(std::path::Path::new(path)).unwrap()
    }

    #[test]
    fn the_bluerov2_file_is_wired_as_arudsubs_vectored_frame() {
        let wiring = VectoredWiring::for_vehicle(&bluerov2()).unwrap();
        // Motor 1 front right pushes back and right: the file's front_starboard points
        // forward-left, so it is driven reversed; the rear ones point as the factors say.
        assert_eq!(wiring.thruster, [0, 1, 2, 3]);
        assert_eq!(wiring.sign, [-1.0, -1.0, 1.0, 1.0]);
    }

    #[test]
    fn inputs_through_ardusubs_path_give_back_the_wrench_on_each_axis() {
        let vehicle = bluerov2();
        let scale = FullScale::for_vehicle(&vehicle).unwrap();
        let wiring = VectoredWiring::for_vehicle(&vehicle).unwrap();
        let allocation = Allocation::from_spec(&vehicle.actuator).unwrap();
        // Four thrusters at 45 degrees, 40 N forward / 30 N reverse each.
        assert!((scale.surge_n[0] - 4.0 * 40.0 * 0.5f64.sqrt()).abs() < 1e-9);
        assert!((scale.surge_n[1] - 4.0 * 30.0 * 0.5f64.sqrt()).abs() < 1e-9);
        for gain in [0.5, 1.0] {
            let map = JoystickMap {
                gain,
                full_scale: scale,
                curve: ThrustCurve::Linear,
            };
            for (axis, demand) in [(0, 30.0), (0, -25.0), (1, 20.0), (2, -3.0), (2, 4.0)] {
                let mut wrench = Vector3::zeros();
                wrench[axis] = demand;
                let [x, y, r] = map.inputs(&wrench);
                let norm = |a: i16| norm_input(joystick_pwm_us(a, gain));
                let outputs = vectored_motor_outputs(norm(x), norm(y), norm(r));
                let applied = allocation.wrench_from_commands(&wiring.thruster_commands(&outputs));
                // One microsecond of 400 is the resolution of the path.
                let resolution = scale.of(axis, demand) / 400.0;
                assert!(
                    (applied[axis] - demand).abs() <= resolution,
                    "gain {gain} axis {axis}: {demand} -> {applied}"
                );
            }
        }
    }

    #[test]
    fn gain_limits_and_neutral() {
        let scale = FullScale::for_vehicle(&bluerov2()).unwrap();
        let map = JoystickMap {
            gain: 0.5,
            full_scale: scale,
            curve: ThrustCurve::Linear,
        };
        assert_eq!(
            map.inputs(&Vector3::new(1e6, -1e6, f64::NAN)),
            [1000, -1000, 0]
        );
        assert_eq!(joystick_pwm_us(1000, 0.5), 1700);
        assert_eq!(joystick_pwm_us(-1000, 1.0), 1100);
        assert_eq!(norm_input(1700), 0.5);
    }

    #[test]
    fn a_wrench_actuator_is_no_vectored_frame() {
        let mut vehicle = bluerov2();
        vehicle.actuator = ActuatorSpec::Wrench {
            max_surge_force_n: 1.0,
            max_sway_force_n: 1.0,
            max_yaw_moment_nm: 1.0,
        };
        let error = VectoredWiring::for_vehicle(&vehicle).unwrap_err();
        assert!(error.contains("not ArduSub's Vectored frame"), "{error}");
    }
}
