//! ArduSub's pilot-input path as the stand-in runs it: MANUAL_CONTROL in, one normalised thrust
//! per horizontal motor out. Written for the stand-in from ArduSub's source, on purpose apart
//! from the service's inverse of it (`crate::ardusub::mixing`): the stand-in is the oracle the
//! service's mapping is flown against, so a wrong gain, range or factor there shows up as a
//! vehicle that flies wrong instead of cancelling out. Nothing here is imported from the
//! service, and the test at the bottom keeps it that way.
//!
//! The arithmetic follows the firmware's types: the joystick scale is a C `float`, the RC
//! override an `int16_t` (the conversion truncates), the normalised inputs `float`.

use auvpilot_sim::VehicleSpec;

/// ArduSub's flight modes and their numbers (`ArduSub/mode.h`, `Mode::Number`).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, strum::EnumString, strum::IntoStaticStr, strum::FromRepr,
)]
#[strum(ascii_case_insensitive)]
#[repr(u32)]
pub enum FlightMode {
    #[strum(serialize = "STABILIZE")]
    Stabilize = 0,
    #[strum(serialize = "ACRO")]
    Acro = 1,
    #[strum(serialize = "ALT_HOLD")]
    AltHold = 2,
    #[strum(serialize = "AUTO")]
    Auto = 3,
    #[strum(serialize = "GUIDED")]
    Guided = 4,
    #[strum(serialize = "CIRCLE")]
    Circle = 7,
    #[strum(serialize = "SURFACE")]
    Surface = 9,
    #[strum(serialize = "POSHOLD")]
    PosHold = 16,
    #[strum(serialize = "MANUAL")]
    Manual = 19,
}

impl FlightMode {
    pub fn from_number(number: u32) -> Option<Self> {
        Self::from_repr(number)
    }

    pub fn from_name(name: &str) -> Option<Self> {
        name.parse().ok()
    }

    pub fn name(self) -> &'static str {
        self.into()
    }

    /// `GCS_MAVLink_Sub.cpp` sets MAV_MODE_FLAG_GUIDED_ENABLED in these.
    pub fn is_guided(self) -> bool {
        matches!(
            self,
            FlightMode::Auto | FlightMode::Guided | FlightMode::Circle | FlightMode::PosHold
        )
    }
}

/// The RC channels of the pilot's sticks (ArduSub's defaults RCn_MIN/TRIM/MAX).
const RC_MIN_US: i16 = 1100;
const RC_TRIM_US: i16 = 1500;
const RC_MAX_US: i16 = 1900;
/// ACRO_YAW_P's default (`ArduSub/config.h`); MANUAL scales the yaw input by the parameter over
/// it, 1 unless the parameter is changed.
const ACRO_YAW_P_DEFAULT: f32 = 4.5;

/// The RC overrides `joystick.cpp`, `Sub::transform_manual_control_to_rc_override`, makes of
/// one MANUAL_CONTROL, for the channels MANUAL flies the horizontal plane with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RcOverride {
    /// Channel 5 (index 4): forward.
    pub forward_us: i16,
    /// Channel 6 (index 5): lateral.
    pub lateral_us: i16,
    /// Channel 4 (index 3): yaw.
    pub yaw_us: i16,
}

impl RcOverride {
    /// Sticks `x`, `y`, `r` in -1000..1000 at pilot gain `gain` (no trim, input hold or
    /// roll-pitch toggle: the service presses no buttons). The scale is `0.4 * gain` held in a
    /// float; each override is `axis * scale + 1500` converted to int16 and kept in 1100..1900.
    pub fn from_sticks(x: i16, y: i16, r: i16, gain: f32) -> Self {
        let stick_scale = (0.4f64 * f64::from(gain)) as f32;
        let channel = |stick: i16| {
            let pwm = f32::from(stick) * stick_scale + f32::from(RC_TRIM_US);
            // float -> int16_t truncates toward zero.
            (pwm.trunc() as i16).clamp(RC_MIN_US, RC_MAX_US)
        };
        RcOverride {
            forward_us: channel(x),
            lateral_us: channel(y),
            yaw_us: channel(r),
        }
    }
}

/// `joystick.cpp`: the throttle channel's RC override of MANUAL_CONTROL z (0..1000, 500 mid):
/// `(z - 500) * 0.8 * gain + 1500`, truncated to int16 and kept in 1100..1900 (z = 200 at gain
/// 0.5 gave RC3 = 1380 in the recorded SITL flight).
pub fn throttle_from_stick(z: i16, gain: f32) -> i16 {
    let scale = (0.8f64 * f64::from(gain)) as f32;
    let pwm = (f32::from(z) - 500.0) * scale + f32::from(RC_TRIM_US);
    (pwm.trunc() as i16).clamp(RC_MIN_US, RC_MAX_US)
}

/// `RC_Channel::norm_input`: the channel's offset from trim over the half range on its side,
/// in -1..1.
pub fn normalised(pwm_us: i16) -> f32 {
    let offset = f32::from(pwm_us - RC_TRIM_US);
    let half_range = if pwm_us < RC_TRIM_US {
        f32::from(RC_TRIM_US - RC_MIN_US)
    } else {
        f32::from(RC_MAX_US - RC_TRIM_US)
    };
    (offset / half_range).clamp(-1.0, 1.0)
}

/// What `mode_manual.cpp`, `ModeManual::run`, hands the motors library for the horizontal
/// plane: each channel's normalised input, yaw times ACRO_YAW_P over its default.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ManualDemand {
    pub forward: f32,
    pub lateral: f32,
    pub yaw: f32,
}

impl ManualDemand {
    pub fn from_rc(rc: &RcOverride, acro_yaw_p: f32) -> Self {
        ManualDemand {
            forward: normalised(rc.forward_us),
            lateral: normalised(rc.lateral_us),
            yaw: normalised(rc.yaw_us) * acro_yaw_p / ACRO_YAW_P_DEFAULT,
        }
    }
}

/// One horizontal motor of `AP_Motors6DOF::setup_motors`, `SUB_FRAME_VECTORED`.
#[derive(Debug, Clone, Copy)]
struct VectoredMotor {
    yaw_factor: f32,
    forward_factor: f32,
    lateral_factor: f32,
    /// `forward_coupling_direction` of `output_armed_stabilizing_vectored`.
    coupling_direction: i8,
    /// Where it sits: +1 front / starboard, -1 rear / port (BlueROV2 frame: 1 front right,
    /// 2 front left, 3 rear right, 4 rear left).
    front: i8,
    starboard: i8,
}

const VECTORED_MOTORS: [VectoredMotor; 4] = [
    VectoredMotor {
        yaw_factor: 1.0,
        forward_factor: -1.0,
        lateral_factor: 1.0,
        coupling_direction: -1,
        front: 1,
        starboard: 1,
    },
    VectoredMotor {
        yaw_factor: -1.0,
        forward_factor: -1.0,
        lateral_factor: -1.0,
        coupling_direction: -1,
        front: 1,
        starboard: -1,
    },
    VectoredMotor {
        yaw_factor: -1.0,
        forward_factor: 1.0,
        lateral_factor: 1.0,
        coupling_direction: 1,
        front: -1,
        starboard: 1,
    },
    VectoredMotor {
        yaw_factor: 1.0,
        forward_factor: 1.0,
        lateral_factor: -1.0,
        coupling_direction: 1,
        front: -1,
        starboard: -1,
    },
];

/// `AP_Motors6DOF::output_armed_stabilizing_vectored` for motors 1-4 with no roll, pitch or
/// throttle (MANUAL_CONTROL z = 500 is neutral; the vertical motors 5 and 6 move nothing in the
/// plane): per motor `clamp(direction * (yaw * Y + forward' * F + lateral * L), -1, 1)`, where
/// `forward'` is the forward input limited by the forward/vertical decoupling
/// (`1 - MOT_FV_CPLNG_K * |throttle|`, so no limit at zero throttle) on the motors behind the
/// direction of travel. `directions` are MOT_1..4_DIRECTION.
pub fn vectored_outputs(demand: &ManualDemand, directions: &[f32; 4]) -> [f32; 4] {
    let throttle = 0.0f32;
    let coupling_factor = 1.0f32;
    let coupling_limit = (1.0 - coupling_factor * throttle.abs()).max(0.0);
    let mut outputs = [0.0f32; 4];
    for (index, motor) in VECTORED_MOTORS.iter().enumerate() {
        let mut forward = demand.forward;
        let trailing = (demand.forward < 0.0) == (motor.coupling_direction < 0);
        if forward != 0.0 && trailing {
            forward = forward.clamp(-coupling_limit, coupling_limit);
        }
        let rotation = demand.yaw * motor.yaw_factor;
        let linear = forward * motor.forward_factor + demand.lateral * motor.lateral_factor;
        outputs[index] = (directions[index] * (rotation + linear)).clamp(-1.0, 1.0);
    }
    outputs
}

/// How the vehicle file's thrusters are ArduSub's motors 1-4: by where each sits (front or rear,
/// starboard or port) and, as MOT_n_DIRECTION, whether its positive thrust points the way the
/// motor's forward and lateral factors push.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotorWiring {
    /// The vehicle file's thruster index of motors 1-4.
    pub thruster_of_motor: [usize; 4],
    /// MOT_1..4_DIRECTION.
    pub directions: [f32; 4],
}

impl MotorWiring {
    pub fn for_vehicle(vehicle: &VehicleSpec) -> Result<Self, String> {
        let auvpilot_core::vehicle::ActuatorSpec::Thrusters { thrusters } = &vehicle.actuator
        else {
            return Err(format!(
                "vehicle {}: the ArduSub stand-in needs the four thrusters of a Vectored frame",
                vehicle.name
            ));
        };
        if thrusters.len() != 4 {
            return Err(format!(
                "vehicle {}: {} thrusters, a Vectored frame has 4 horizontal ones",
                vehicle.name,
                thrusters.len()
            ));
        }
        let mut wiring = MotorWiring {
            thruster_of_motor: [0; 4],
            directions: [1.0; 4],
        };
        for (motor, layout) in VECTORED_MOTORS.iter().enumerate() {
            let at_corner: Vec<usize> = (0..4)
                .filter(|&index| {
                    let thruster = &thrusters[index];
                    thruster.x_m.signum() == f64::from(layout.front)
                        && thruster.y_m.signum() == f64::from(layout.starboard)
                })
                .collect();
            let [index] = at_corner[..] else {
                return Err(format!(
                    "vehicle {}: {} thrusters at motor {}'s corner (front {}, starboard {})",
                    vehicle.name,
                    at_corner.len(),
                    motor + 1,
                    layout.front,
                    layout.starboard
                ));
            };
            let thruster = &thrusters[index];
            let (sin, cos) = thruster.angle_deg.to_radians().sin_cos();
            // Alignment of the thrust axis with the motor's push (sqrt 2 when parallel).
            let along =
                cos * f64::from(layout.forward_factor) + sin * f64::from(layout.lateral_factor);
            if along.abs() < 1.0 {
                return Err(format!(
                    "vehicle {}: thruster {} points at {} deg, not along motor {}'s diagonal",
                    vehicle.name,
                    thruster.name,
                    thruster.angle_deg,
                    motor + 1
                ));
            }
            wiring.thruster_of_motor[motor] = index;
            wiring.directions[motor] = along.signum() as f32;
        }
        Ok(wiring)
    }

    /// The plant's commands (vehicle-file order) for motor outputs 1-4 (direction applied).
    pub fn plant_commands(&self, outputs: &[f32; 4]) -> [f32; 4] {
        let mut commands = [0.0f32; 4];
        for (motor, output) in outputs.iter().enumerate() {
            commands[self.thruster_of_motor[motor]] = *output;
        }
        commands
    }
}

/// The whole path, MANUAL_CONTROL to the plant's thruster commands, as ArduSub in MANUAL.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PilotPath {
    pub gain: f32,
    pub acro_yaw_p: f32,
    pub wiring: MotorWiring,
}

impl PilotPath {
    pub fn new(vehicle: &VehicleSpec, gain: f64) -> Result<Self, String> {
        Ok(PilotPath {
            gain: gain as f32,
            acro_yaw_p: ACRO_YAW_P_DEFAULT,
            wiring: MotorWiring::for_vehicle(vehicle)?,
        })
    }

    pub fn plant_commands(&self, x: i16, y: i16, r: i16) -> [f32; 4] {
        let rc = RcOverride::from_sticks(x, y, r, self.gain);
        self.commands_for(&ManualDemand::from_rc(&rc, self.acro_yaw_p))
    }

    /// The plant's commands for horizontal demands (MANUAL's, or ALT_HOLD's with the yaw its
    /// attitude controller asks for).
    pub fn commands_for(&self, demand: &ManualDemand) -> [f32; 4] {
        let outputs = vectored_outputs(demand, &self.wiring.directions);
        self.wiring.plant_commands(&outputs)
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
    fn the_stand_in_imports_nothing_of_the_service_s_ardusub_module() {
        // The oracle must not share code with what it checks.
        let needle = concat!("crate", "::", "ardusub");
        for (file, text) in [
            ("mod.rs", include_str!("mod.rs")),
            ("pilot_path.rs", include_str!("pilot_path.rs")),
        ] {
            for (line, content) in text.lines().enumerate() {
                if content.trim_start().starts_with("//") {
                    continue;
                }
                let uses_service = content
                    .match_indices(needle)
                    .any(|(at, _)| !content[at + needle.len()..].starts_with("_standin"));
                assert!(!uses_service, "{file}:{}: {content}", line + 1);
            }
        }
    }

    #[test]
    fn rc_overrides_as_joystick_cpp_makes_them() {
        // Gain 0.5: 0.2 us per stick unit; the float truncates toward zero.
        let rc = RcOverride::from_sticks(1000, -1000, 333, 0.5);
        assert_eq!(
            (rc.forward_us, rc.lateral_us, rc.yaw_us),
            (1700, 1300, 1566)
        );
        let rc = RcOverride::from_sticks(-333, 7, -1, 0.5);
        // -333 * 0.2 + 1500 = 1433.4 -> 1433; 1501.4 -> 1501; 1499.8 -> 1499.
        assert_eq!(
            (rc.forward_us, rc.lateral_us, rc.yaw_us),
            (1433, 1501, 1499)
        );
        // Gain 1: full stick is the channel's end; never beyond it.
        let rc = RcOverride::from_sticks(1000, -1000, i16::MAX, 1.0);
        assert_eq!(
            (rc.forward_us, rc.lateral_us, rc.yaw_us),
            (1900, 1100, 1900)
        );
        assert_eq!(normalised(1700), 0.5);
        assert_eq!(normalised(1100), -1.0);
        assert_eq!(normalised(1500), 0.0);
    }

    #[test]
    fn the_bluerov2_file_is_wired_by_corner_with_the_front_motors_reversed() {
        let wiring = MotorWiring::for_vehicle(&bluerov2()).unwrap();
        // front_starboard, front_port, rear_starboard, rear_port are motors 1-4; the front ones
        // point forward, against the backward push of motors 1 and 2.
        assert_eq!(wiring.thruster_of_motor, [0, 1, 2, 3]);
        assert_eq!(wiring.directions, [-1.0, -1.0, 1.0, 1.0]);
        let mut swapped = bluerov2();
        if let auvpilot_core::vehicle::ActuatorSpec::Thrusters { thrusters } = &mut swapped.actuator
        {
            thrusters[0].y_m = -thrusters[0].y_m;
        }
        let error = MotorWiring::for_vehicle(&swapped).unwrap_err();
        assert!(error.contains("0 thrusters at motor 1's corner"), "{error}");
    }

    #[test]
    fn each_stick_moves_the_vehicle_its_own_way() {
        let path = PilotPath::new(&bluerov2(), 0.5).unwrap();
        // Half forward stick at gain 0.5: every motor at a quarter, all pushing forward.
        assert_eq!(path.plant_commands(500, 0, 0), [0.25; 4]);
        // Full right stick: the diagonal pairs push right.
        assert_eq!(path.plant_commands(0, 1000, 0), [-0.5, 0.5, 0.5, -0.5]);
        // Yaw clockwise from above: motors 1 and 4 against 2 and 3, by the yaw factors.
        assert_eq!(path.plant_commands(0, 0, 1000), [-0.5, 0.5, -0.5, 0.5]);
        // Saturation is per motor, after the sum.
        assert_eq!(
            PilotPath::new(&bluerov2(), 1.0)
                .unwrap()
                .plant_commands(1000, 1000, 0),
            [0.0, 1.0, 1.0, 0.0]
        );
    }
}
