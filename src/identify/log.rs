//! Reading a flight log (`.tlog`: 8-byte big-endian unix time in microseconds, then one MAVLink
//! frame) into the streams identification needs, each on the vehicle's clock.
//!
//! Two kinds of log:
//! - an ArduSub flight (QGroundControl, MAVProxy, or this service's `--tlog
//!   --tlog-vehicle-link` on the ArduSub link): ATTITUDE and LOCAL_POSITION_NED from the
//!   vehicle, stamped `time_boot_ms`, and the MANUAL_CONTROL the pilot sent, which carries no
//!   stamp: its log time is its send time. The log clock is mapped to the vehicle's by the
//!   least (log time - time_boot_ms) over ATTITUDE, the frame that travelled fastest.
//!   MANUAL_CONTROL becomes thruster commands through ArduSub's own path
//!   (`crate::ardusub::mixing`), zero while ArduSub is disarmed.
//! - this service's own log of the HIL link: HIL_ACTUATOR_CONTROLS (stamped with the vehicle
//!   time of the state it answers) and the plant's ATTITUDE and LOCAL_POSITION_NED, all on
//!   the vehicle clock, so a lockstep run reads as well as a real-time one.

use std::collections::HashMap;
use std::path::Path;

use auvpilot_core::vehicle::VehicleSpec;
use auvpilot_dialect::auvpilot::MavModeFlag;
use auvpilot_dialect::codec::{frame_header, parse_frame, split_frames, MavMessage};

use super::IdentifyError;
use crate::ardusub::mixing::{joystick_pwm_us, norm_input, vectored_motor_outputs, VectoredWiring};

/// ArduSub's custom_mode for MANUAL: the only mode in which its yaw input is a yaw moment.
const ARDUSUB_MANUAL_MODE: u32 = 19;

/// The longest a stream may fall silent inside the flight before the log is refused.
pub const MAX_GAP_S: f64 = 1.0;

/// The most (log time - vehicle time) may move away from its least value before the vehicle's
/// clock is taken to have jumped (a reboot, a clock reset, records out of order).
pub const MAX_CLOCK_SLIP_S: f64 = 1.0;

/// Heading and yaw rate at one instant of vehicle time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeSample {
    pub time_s: f64,
    pub yaw_rad: f64,
    pub yaw_rate_rad_s: f64,
}

/// NED velocity at one instant of vehicle time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VelocitySample {
    pub time_s: f64,
    pub north_m_s: f64,
    pub east_m_s: f64,
}

/// The thruster commands (in the vehicle file's thruster order, -1..1, before the thrust
/// curve and the lag) from one instant of vehicle time on.
#[derive(Debug, Clone, PartialEq)]
pub struct CommandSample {
    pub time_s: f64,
    pub thrusters: Vec<f64>,
}

/// Which link the log recorded.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LinkKind {
    /// ArduSub, with the pilot gain the inputs went through.
    ArduSub { joystick_gain: f64 },
    /// The HIL link: thruster commands as sent.
    Hil,
}

/// One log, read.
#[derive(Debug, Clone)]
pub struct Flight {
    pub name: String,
    pub link: LinkKind,
    /// Unix time of the log's first record, s.
    pub start_unix_s: f64,
    pub attitude: Vec<AttitudeSample>,
    pub velocity: Vec<VelocitySample>,
    pub commands: Vec<CommandSample>,
    /// Whether the yaw input drove the yaw moment throughout (ArduSub: MANUAL, not a
    /// stabilised mode, where it is a yaw-rate demand to its own controller).
    pub yaw_open_loop: bool,
}

/// One decoded record: log time (s), source (system, component), message.
type Record = (f64, (u8, u8), MavMessage);

/// The tlog's records, decoded (frames of messages our dialect does not define are skipped).
fn records(bytes: &[u8]) -> Vec<Record> {
    let mut out = Vec::new();
    let mut at = 0usize;
    while at + 8 < bytes.len() {
        let stamp = u64::from_be_bytes(bytes[at..at + 8].try_into().unwrap_or([0; 8]));
        let rest = &bytes[at + 8..];
        let Some(length) = frame_length(rest) else {
            // Not a frame after the stamp: resynchronise one byte on.
            at += 1;
            continue;
        };
        let scan = split_frames(&rest[..length]);
        if let Some(frame) = scan.frames.first() {
            if let Ok(message) = parse_frame(frame) {
                let header = frame_header(frame);
                let source = (header.system_id as u8, header.component_id);
                out.push((stamp as f64 / 1e6, source, message));
            }
            at += 8 + length;
        } else {
            at += 1;
        }
    }
    out
}

/// The length of the frame at the start of `bytes` by its header, if it fits.
fn frame_length(bytes: &[u8]) -> Option<usize> {
    let length = match (bytes.first()?, bytes.get(1)?, bytes.get(2)) {
        (0xfd, &len, Some(flags)) => 12 + usize::from(len) + if flags & 1 != 0 { 13 } else { 0 },
        (0xfe, &len, _) => 8 + usize::from(len),
        _ => return None,
    };
    (length <= bytes.len()).then_some(length)
}

/// Reads one log; `joystick_gain` overrides the log's own PilotGain.
pub fn read_flight(
    path: &Path,
    vehicle: &VehicleSpec,
    joystick_gain: Option<f64>,
) -> Result<Flight, IdentifyError> {
    let name = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|error| IdentifyError::Read {
        file: name.clone(),
        error: error.to_string(),
    })?;
    let records = records(&bytes);
    let start_unix_s = records.first().map_or(0.0, |record| record.0);
    let has = |wanted: fn(&MavMessage) -> bool| records.iter().any(|(_, _, m)| wanted(m));
    if has(|m| matches!(m, MavMessage::MANUAL_CONTROL(_))) {
        let mut flight = read_ardusub(&name, &records, vehicle, joystick_gain)?;
        flight.start_unix_s = start_unix_s;
        Ok(flight)
    } else if has(|m| matches!(m, MavMessage::HIL_ACTUATOR_CONTROLS(_))) {
        let mut flight = read_hil(&name, &records, vehicle)?;
        flight.start_unix_s = start_unix_s;
        Ok(flight)
    } else {
        Err(IdentifyError::Missing {
            file: name,
            what: "the commands sent: no MANUAL_CONTROL (ArduSub) and no HIL_ACTUATOR_CONTROLS \
                   (HIL link); record the link with the vehicle (--tlog --tlog-vehicle-link)"
                .to_string(),
        })
    }
}

/// The source that sent the most frames of `wanted` among `candidates` (any when `None`).
fn busiest_source(
    records: &[Record],
    wanted: fn(&MavMessage) -> bool,
    system: Option<u8>,
) -> Option<(u8, u8)> {
    let mut counts: HashMap<(u8, u8), usize> = HashMap::new();
    for (_, source, message) in records {
        if wanted(message) && system.is_none_or(|id| source.0 == id) {
            *counts.entry(*source).or_default() += 1;
        }
    }
    counts
        .into_iter()
        .max_by_key(|(source, count)| (*count, std::cmp::Reverse(*source)))
        .map(|(source, _)| source)
}

fn is_attitude(message: &MavMessage) -> bool {
    matches!(message, MavMessage::ATTITUDE(_))
}

fn is_local_position(message: &MavMessage) -> bool {
    matches!(message, MavMessage::LOCAL_POSITION_NED(_))
}

/// The vehicle's ATTITUDE and LOCAL_POSITION_NED, on its clock (`time_boot_ms`), checked for a
/// clock that runs backwards or slips against the log's.
fn state_streams(
    file: &str,
    records: &[Record],
    vehicle: (u8, u8),
    against_log_clock: bool,
) -> Result<(Vec<AttitudeSample>, Vec<VelocitySample>), IdentifyError> {
    let mut attitude = Vec::new();
    let mut velocity = Vec::new();
    let mut clock = ClockCheck::new(file, against_log_clock);
    for (log_s, source, message) in records {
        if *source != vehicle {
            continue;
        }
        match message {
            MavMessage::ATTITUDE(data) => {
                let time_s = f64::from(data.time_boot_ms) / 1000.0;
                clock.check("ATTITUDE", *log_s, time_s)?;
                attitude.push(AttitudeSample {
                    time_s,
                    yaw_rad: f64::from(data.yaw),
                    yaw_rate_rad_s: f64::from(data.yawspeed),
                });
            }
            MavMessage::LOCAL_POSITION_NED(data) => {
                let time_s = f64::from(data.time_boot_ms) / 1000.0;
                clock.check("LOCAL_POSITION_NED", *log_s, time_s)?;
                velocity.push(VelocitySample {
                    time_s,
                    north_m_s: f64::from(data.vx),
                    east_m_s: f64::from(data.vy),
                });
            }
            _ => {}
        }
    }
    let mut missing = Vec::new();
    if attitude.is_empty() {
        missing.push("ATTITUDE");
    }
    if velocity.is_empty() {
        missing.push("LOCAL_POSITION_NED");
    }
    if !missing.is_empty() {
        return Err(IdentifyError::Missing {
            file: file.to_string(),
            what: format!(
                "{} from the vehicle (system {}, component {})",
                missing.join(" and "),
                vehicle.0,
                vehicle.1
            ),
        });
    }
    Ok((attitude, velocity))
}

/// Watches a vehicle clock against the log clock: it must not run backwards, and
/// `log - vehicle` must stay within [`MAX_CLOCK_SLIP_S`] of its least value so far.
struct ClockCheck<'a> {
    file: &'a str,
    /// Off for a lockstep run, whose vehicle clock runs faster than the log's.
    against_log_clock: bool,
    least_offset_s: f64,
    last: HashMap<&'static str, f64>,
}

impl<'a> ClockCheck<'a> {
    fn new(file: &'a str, against_log_clock: bool) -> Self {
        ClockCheck {
            file,
            against_log_clock,
            least_offset_s: f64::INFINITY,
            last: HashMap::new(),
        }
    }

    fn check(
        &mut self,
        stream: &'static str,
        log_s: f64,
        vehicle_s: f64,
    ) -> Result<(), IdentifyError> {
        let jump = |detail: String| IdentifyError::TimeJump {
            file: self.file.to_string(),
            stream: stream.to_string(),
            detail,
        };
        if let Some(&last) = self.last.get(stream) {
            if vehicle_s < last {
                return Err(jump(format!(
                    "time_boot_ms runs backwards from {last:.3} s to {vehicle_s:.3} s"
                )));
            }
        }
        self.last.insert(stream, vehicle_s);
        let offset_s = log_s - vehicle_s;
        if !self.against_log_clock {
            return Ok(());
        }
        if self.least_offset_s.is_infinite() {
            self.least_offset_s = offset_s;
            return Ok(());
        }
        if offset_s > self.least_offset_s + MAX_CLOCK_SLIP_S
            || offset_s < self.least_offset_s - MAX_CLOCK_SLIP_S
        {
            return Err(jump(format!(
                "the vehicle clock ({vehicle_s:.3} s) moved {:.2} s against the log clock (more \
                 than {MAX_CLOCK_SLIP_S} s)",
                offset_s - self.least_offset_s
            )));
        }
        self.least_offset_s = self.least_offset_s.min(offset_s);
        Ok(())
    }
}

/// The least (log time - time_boot_ms) over the vehicle's ATTITUDE: log time to vehicle time.
fn boot_offset_s(records: &[Record], vehicle: (u8, u8)) -> f64 {
    records
        .iter()
        .filter_map(|(log_s, source, message)| match message {
            MavMessage::ATTITUDE(data) if *source == vehicle => {
                Some(log_s - f64::from(data.time_boot_ms) / 1000.0)
            }
            _ => None,
        })
        .fold(f64::INFINITY, f64::min)
}

fn read_ardusub(
    file: &str,
    records: &[Record],
    vehicle_spec: &VehicleSpec,
    joystick_gain: Option<f64>,
) -> Result<Flight, IdentifyError> {
    let (pilot, target) = records
        .iter()
        .find_map(|(_, source, message)| match message {
            MavMessage::MANUAL_CONTROL(data) => Some((*source, data.target)),
            _ => None,
        })
        .unwrap_or(((0, 0), 0));
    let vehicle = busiest_source(records, is_attitude, Some(target))
        .or_else(|| busiest_source(records, is_local_position, Some(target)))
        .unwrap_or((target, 1));
    let (attitude, velocity) = state_streams(file, records, vehicle, true)?;
    let offset_s = boot_offset_s(records, vehicle);
    let gain = match joystick_gain.or_else(|| pilot_gain(records, vehicle)) {
        Some(gain) if gain > 0.0 && gain <= 1.0 => gain,
        Some(gain) => {
            return Err(IdentifyError::Invalid(format!(
                "{file}: joystick gain {gain}: must be in (0, 1]"
            )))
        }
        None => {
            return Err(IdentifyError::Missing {
                file: file.to_string(),
                what: "ArduSub's pilot gain (NAMED_VALUE_FLOAT \"PilotGain\"): give \
                       --joystick-gain (ArduSub's JS_GAIN_DEFAULT)"
                    .to_string(),
            })
        }
    };
    let wiring = VectoredWiring::for_vehicle(vehicle_spec).map_err(IdentifyError::Invalid)?;
    let mut armed = false;
    let mut yaw_open_loop = true;
    let mut commands = Vec::new();
    for (log_s, source, message) in records {
        match message {
            MavMessage::HEARTBEAT(data) if *source == vehicle => {
                armed = data
                    .base_mode
                    .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
                if armed && data.custom_mode != ARDUSUB_MANUAL_MODE {
                    yaw_open_loop = false;
                }
            }
            MavMessage::MANUAL_CONTROL(data) if *source == pilot && data.target == target => {
                let inputs = if armed {
                    [data.x, data.y, data.r]
                } else {
                    [0; 3]
                };
                let [forward, lateral, yaw] =
                    inputs.map(|axis| norm_input(joystick_pwm_us(axis, gain)));
                let outputs = vectored_motor_outputs(forward, lateral, yaw);
                let thrusters = wiring.thruster_commands(&outputs).map(f64::from).to_vec();
                commands.push(CommandSample {
                    time_s: log_s - offset_s,
                    thrusters,
                });
            }
            _ => {}
        }
    }
    Ok(Flight {
        name: file.to_string(),
        link: LinkKind::ArduSub {
            joystick_gain: gain,
        },
        start_unix_s: 0.0,
        attitude,
        velocity,
        commands,
        yaw_open_loop,
    })
}

/// ArduSub's last NAMED_VALUE_FLOAT "PilotGain".
fn pilot_gain(records: &[Record], vehicle: (u8, u8)) -> Option<f64> {
    records
        .iter()
        .filter_map(|(_, source, message)| match message {
            MavMessage::NAMED_VALUE_FLOAT(data) if *source == vehicle => {
                let name: [u8; 10] = data.name.into();
                let end = name.iter().position(|&b| b == 0).unwrap_or(name.len());
                (&name[..end] == b"PilotGain").then_some(f64::from(data.value))
            }
            _ => None,
        })
        .next_back()
}

fn read_hil(
    file: &str,
    records: &[Record],
    vehicle_spec: &VehicleSpec,
) -> Result<Flight, IdentifyError> {
    let is_state = |m: &MavMessage| matches!(m, MavMessage::AUV_STATE(_));
    let service = records.iter().find_map(|(_, source, message)| {
        matches!(message, MavMessage::HIL_ACTUATOR_CONTROLS(_)).then_some(*source)
    });
    // The plant: the sender of AUV_STATE, or else of the most ATTITUDE that is not the
    // service (whose own ATTITUDE on the ground link is in the same log).
    let plant_attitude = records
        .iter()
        .filter(|(_, source, message)| is_attitude(message) && Some(*source) != service)
        .map(|(_, source, _)| *source)
        .fold(HashMap::<(u8, u8), usize>::new(), |mut counts, source| {
            *counts.entry(source).or_default() += 1;
            counts
        })
        .into_iter()
        .max_by_key(|(_, count)| *count)
        .map(|(source, _)| source);
    let Some(vehicle) = busiest_source(records, is_state, None).or(plant_attitude) else {
        return Err(IdentifyError::Missing {
            file: file.to_string(),
            what: "the plant's ATTITUDE (from a source other than the HIL_ACTUATOR_CONTROLS' \
                   sender)"
                .to_string(),
        });
    };
    let (attitude, velocity) = state_streams(file, records, vehicle, false)?;
    let channels = vehicle_spec.actuator_count();
    let mut commands = Vec::new();
    for (_, source, message) in records {
        if let MavMessage::HIL_ACTUATOR_CONTROLS(data) = message {
            if *source == vehicle {
                continue;
            }
            commands.push(CommandSample {
                time_s: data.time_usec as f64 / 1e6,
                thrusters: data.controls[..channels]
                    .iter()
                    .map(|&c| f64::from(c))
                    .collect(),
            });
        }
    }
    commands.sort_by(|a, b| a.time_s.total_cmp(&b.time_s));
    Ok(Flight {
        name: file.to_string(),
        link: LinkKind::Hil,
        start_unix_s: 0.0,
        attitude,
        velocity,
        commands,
        yaw_open_loop: true,
    })
}
