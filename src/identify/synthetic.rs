//! Logs with known truth: the bundled simulator flying an excitation plan as ArduSub would
//! (MANUAL_CONTROL through ArduSub's pilot path and Vectored mixing, the vehicle file's thrusters
//! with their lag and dead band), recorded as a ground station records ArduSub: ATTITUDE and
//! LOCAL_POSITION_NED at their own rates, stamped at sampling, arriving after a latency, with
//! noise; MANUAL_CONTROL at its send time; HEARTBEAT and PilotGain. The validation tests
//! identify from these and compare with the file the simulator flew.

use std::collections::VecDeque;

use nalgebra::Vector3;

use auvpilot_core::vehicle::VehicleSpec;
use auvpilot_dialect::auvpilot::{
    MavAutopilot, MavModeFlag, MavType, HEARTBEAT_DATA, MANUAL_CONTROL_DATA, NAMED_VALUE_FLOAT_DATA,
};
use auvpilot_dialect::codec::{Encoder, MavMessage};
use auvpilot_sim::environment::EnvironmentConfig;
use auvpilot_sim::model::PlantState;
use auvpilot_sim::sensors::{SensorStreams, SensorsConfig, StreamConfig};
use auvpilot_sim::simulator::Simulator;

use super::plan::Plan;
use crate::ardusub::mixing::{joystick_pwm_us, norm_input, vectored_motor_outputs, VectoredWiring};
use crate::endpoint::stream_message;

/// How the synthetic flight is recorded.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Recording {
    pub joystick_gain: f64,
    pub attitude_hz: f64,
    pub local_position_hz: f64,
    /// Sampling to arrival in the log, per stream.
    pub attitude_latency_s: f64,
    pub local_position_latency_s: f64,
    /// MANUAL_CONTROL's send time to its effect on the thrusters.
    pub command_latency_s: f64,
    pub velocity_noise_m_s: f64,
    pub heading_noise_rad: f64,
    pub yaw_rate_noise_rad_s: f64,
    pub seed: u64,
    /// Unix time of the vehicle's boot, s.
    pub boot_unix_s: f64,
    /// The flight starts this long after boot (the plan's time 0).
    pub plan_start_s: f64,
}

impl Default for Recording {
    /// ArduSub's rates as a pilot asks for them, and an EKF's noise.
    fn default() -> Self {
        Recording {
            joystick_gain: 0.5,
            attitude_hz: 25.0,
            local_position_hz: 10.0,
            attitude_latency_s: 0.02,
            local_position_latency_s: 0.05,
            command_latency_s: 0.04,
            velocity_noise_m_s: 0.01,
            heading_noise_rad: 0.005,
            yaw_rate_noise_rad_s: 0.005,
            seed: 1,
            boot_unix_s: 1_700_000_000.0,
            plan_start_s: 10.0,
        }
    }
}

const PLANT_DT_S: f64 = 0.002;
const MANUAL_CONTROL_PERIOD_S: f64 = 0.05;

struct Writer {
    bytes: Vec<u8>,
    vehicle: Encoder,
    pilot: Encoder,
}

impl Writer {
    fn record(&mut self, unix_s: f64, from_pilot: bool, message: &MavMessage) {
        let encoder = if from_pilot {
            &mut self.pilot
        } else {
            &mut self.vehicle
        };
        let frame = encoder.encode_to_vec(message);
        self.bytes
            .extend_from_slice(&((unix_s * 1e6) as u64).to_be_bytes());
        self.bytes.extend_from_slice(&frame);
    }
}

fn sensors(recording: &Recording) -> SensorsConfig {
    SensorsConfig {
        attitude: Some(StreamConfig {
            rate_hz: recording.attitude_hz,
            latency_s: recording.attitude_latency_s,
            heading_rad: recording.heading_noise_rad,
            yaw_rate_rad_s: recording.yaw_rate_noise_rad_s,
            ..StreamConfig::default()
        }),
        local_position: Some(StreamConfig {
            rate_hz: recording.local_position_hz,
            latency_s: recording.local_position_latency_s,
            velocity_m_s: recording.velocity_noise_m_s,
            ..StreamConfig::default()
        }),
        ..SensorsConfig::default()
    }
}

fn heartbeat(armed: bool) -> MavMessage {
    let mut base_mode = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
    if armed {
        base_mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
    }
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 19,
        mavtype: MavType::MAV_TYPE_SUBMARINE,
        autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        base_mode,
        mavlink_version: 3,
        ..Default::default()
    })
}

fn pilot_gain(gain: f64) -> MavMessage {
    MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
        value: gain as f32,
        name: "PilotGain".into(),
        ..Default::default()
    })
}

/// The tlog of `plant` flying `plan` under `recording`.
pub fn ardusub_log(
    plant: &VehicleSpec,
    plan: &Plan,
    recording: &Recording,
) -> Result<Vec<u8>, String> {
    let initial = PlantState {
        eta_ned: Vector3::zeros(),
        nu_body: Vector3::zeros(),
    };
    let environment = EnvironmentConfig {
        seed: recording.seed,
        ..EnvironmentConfig::default()
    };
    let mut simulator =
        Simulator::new(plant, environment, initial, PLANT_DT_S).map_err(|e| e.to_string())?;
    let wiring = VectoredWiring::for_vehicle(plant)?;
    let mut streams = SensorStreams::new(&sensors(recording), recording.seed);
    let mut writer = Writer {
        bytes: Vec::new(),
        vehicle: Encoder::new(1, 1),
        pilot: Encoder::new(255, 190),
    };
    let end_s = recording.plan_start_s + plan.duration_s();
    let steps = (end_s / PLANT_DT_S).round() as u64;
    let per_command = (MANUAL_CONTROL_PERIOD_S / PLANT_DT_S).round() as u64;
    let per_second = (1.0 / PLANT_DT_S).round() as u64;
    let latency_steps = (recording.command_latency_s / PLANT_DT_S).round() as usize;
    let mut pending: VecDeque<[f32; 4]> = VecDeque::from(vec![[0.0; 4]; latency_steps + 1]);
    let mut current = [0.0f32; 4];
    for step in 0..steps {
        let time_s = step as f64 * PLANT_DT_S;
        let unix_s = recording.boot_unix_s + time_s;
        if step % per_second == 0 {
            writer.record(unix_s, false, &heartbeat(true));
            writer.record(unix_s, false, &pilot_gain(recording.joystick_gain));
        }
        if step % per_command == 0 {
            let [x, y, r] = plan.inputs_at(time_s - recording.plan_start_s);
            let manual = MANUAL_CONTROL_DATA {
                target: 1,
                x,
                y,
                z: 500,
                r,
                ..Default::default()
            };
            writer.record(unix_s, true, &MavMessage::MANUAL_CONTROL(manual));
            current = thruster_commands(&wiring, [x, y, r], recording.joystick_gain);
        }
        pending.push_back(current);
        let applied = pending.pop_front().unwrap_or([0.0; 4]);
        let truth = simulator.measure();
        streams.sample(time_s, &truth);
        streams.deliver_due(time_s, |message| {
            writer.record(unix_s, false, &stream_message(message))
        });
        simulator.step_with_commands(&applied);
    }
    Ok(writer.bytes)
}

/// ArduSub's thruster commands for MANUAL_CONTROL `(x, y, r)` at pilot gain `gain`.
fn thruster_commands(wiring: &VectoredWiring, inputs: [i16; 3], gain: f64) -> [f32; 4] {
    let [forward, lateral, yaw] = inputs.map(|a| norm_input(joystick_pwm_us(a, gain)));
    wiring.thruster_commands(&vectored_motor_outputs(forward, lateral, yaw))
}

/// The farthest `plant` gets from its start flying `plan` (still water, no noise), m.
pub fn farthest_m(plant: &VehicleSpec, plan: &Plan) -> Result<f64, String> {
    let dt_s = 0.01;
    let initial = PlantState {
        eta_ned: Vector3::zeros(),
        nu_body: Vector3::zeros(),
    };
    let mut simulator = Simulator::new(plant, EnvironmentConfig::default(), initial, dt_s)
        .map_err(|e| e.to_string())?;
    let wiring = VectoredWiring::for_vehicle(plant)?;
    let steps = (plan.duration_s() / dt_s).round() as u64;
    let mut farthest = 0.0f64;
    for step in 0..steps {
        let inputs = plan.inputs_at(step as f64 * dt_s);
        simulator.step_with_commands(&thruster_commands(&wiring, inputs, plan.joystick_gain));
        let eta = simulator.state().eta_ned;
        farthest = farthest.max(eta[0].hypot(eta[1]));
    }
    Ok(farthest)
}
