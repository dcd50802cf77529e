//! What ArduSub sends on a link with no stream asked for, at the rates ArduSub 4.5.0 SITL was
//! measured sending them (default sub parameters: `GCS_MAVLink_Sub.cpp`'s stream tables,
//! `GCS_MAVLINK_Sub::all_stream_entries`, scheduled by the SRn_* defaults of `Parameters.cpp`),
//! so that the service meets the real link's traffic: HEARTBEAT (1 Hz) is the stand-in's own;
//! here the rest. ArduPilot-only messages (AHRS, AHRS2, SIMSTATE, RANGEFINDER, MEMINFO,
//! EKF_STATUS_REPORT) are encoded by hand with their ardupilotmega ids and CRC extras
//! (`auvpilot_dialect::foreign`): a frame the service's dialect cannot decode but must count
//! as another dialect's (`not_ours`), never as garbled.

use auvpilot_dialect::auvpilot::{
    BATTERY_STATUS_DATA, GLOBAL_POSITION_INT_DATA, GPS_RAW_INT_DATA, NAMED_VALUE_FLOAT_DATA,
    RC_CHANNELS_DATA, SERVO_OUTPUT_RAW_DATA, SYS_STATUS_DATA, VFR_HUD_DATA, VIBRATION_DATA,
};
use auvpilot_dialect::codec::{Encoder, MavMessage};
use auvpilot_sim::MeasuredState;

/// One unasked message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Unasked {
    VfrHud,
    Ahrs2,
    Simstate,
    NamedValueFloat,
    GlobalPositionInt,
    Ahrs,
    Rangefinder,
    Vibration,
    BatteryStatus,
    RcChannels,
    ServoOutputRaw,
    GpsRawInt,
    SysStatus,
    Meminfo,
    EkfStatusReport,
}

/// (message, rate in Hz), as measured (issue 20, item 2).
pub const UNASKED: [(Unasked, f64); 15] = [
    (Unasked::VfrHud, 10.0),
    (Unasked::Ahrs2, 10.0),
    (Unasked::Simstate, 10.0),
    (Unasked::NamedValueFloat, 18.0),
    (Unasked::GlobalPositionInt, 3.0),
    (Unasked::Ahrs, 3.0),
    (Unasked::Rangefinder, 3.0),
    (Unasked::Vibration, 3.0),
    (Unasked::BatteryStatus, 3.0),
    (Unasked::RcChannels, 2.0),
    (Unasked::ServoOutputRaw, 2.0),
    (Unasked::GpsRawInt, 2.0),
    (Unasked::SysStatus, 2.0),
    (Unasked::Meminfo, 2.0),
    (Unasked::EkfStatusReport, 2.0),
];

/// ardupilotmega message ids of the ArduPilot-only ones.
const AHRS_ID: u32 = 163;
const SIMSTATE_ID: u32 = 164;
const RANGEFINDER_ID: u32 = 173;
const AHRS2_ID: u32 = 178;
const MEMINFO_ID: u32 = 152;
const EKF_STATUS_REPORT_ID: u32 = 193;

/// When each of [`UNASKED`] goes out next (simulation seconds).
#[derive(Debug, Clone, Default)]
pub struct UnaskedSchedule {
    next_s: [f64; UNASKED.len()],
}

impl UnaskedSchedule {
    /// The messages due at `time_s`, each rescheduled one period on.
    pub fn due(&mut self, time_s: f64) -> impl Iterator<Item = Unasked> + '_ {
        UNASKED
            .iter()
            .zip(self.next_s.iter_mut())
            .filter_map(move |(&(which, hz), next_s)| {
                (time_s + 1e-9 >= *next_s).then(|| {
                    *next_s += 1.0 / hz;
                    which
                })
            })
    }
}

/// Appends `which` (from `encoder`'s system and component) to `out`, from the truth.
pub fn encode(which: Unasked, truth: &MeasuredState, encoder: &mut Encoder, out: &mut Vec<u8>) {
    let heading_cdeg = (truth.yaw_rad.to_degrees().rem_euclid(360.0) * 100.0) as u16;
    let yaw = truth.yaw_rad as f32;
    let message = match which {
        Unasked::VfrHud => MavMessage::VFR_HUD(VFR_HUD_DATA {
            heading: (heading_cdeg / 100) as i16,
            ..Default::default()
        }),
        Unasked::NamedValueFloat => {
            MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA::default())
        }
        Unasked::GlobalPositionInt => MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
            hdg: heading_cdeg,
            ..Default::default()
        }),
        Unasked::Vibration => MavMessage::VIBRATION(VIBRATION_DATA::default()),
        Unasked::BatteryStatus => MavMessage::BATTERY_STATUS(BATTERY_STATUS_DATA::default()),
        Unasked::RcChannels => MavMessage::RC_CHANNELS(RC_CHANNELS_DATA::default()),
        Unasked::ServoOutputRaw => MavMessage::SERVO_OUTPUT_RAW(SERVO_OUTPUT_RAW_DATA::default()),
        Unasked::GpsRawInt => MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA::default()),
        Unasked::SysStatus => MavMessage::SYS_STATUS(SYS_STATUS_DATA::default()),
        Unasked::Ahrs2 => {
            // roll, pitch, yaw, altitude (f32), lat, lng (i32).
            let payload = floats_then_zeros(&[0.0, 0.0, yaw], 24);
            return foreign_frame(AHRS2_ID, &payload, encoder, out);
        }
        Unasked::Simstate => {
            // roll, pitch, yaw, three accelerations, three rates (f32), lat, lng (i32).
            let payload = floats_then_zeros(&[0.0, 0.0, yaw], 44);
            return foreign_frame(SIMSTATE_ID, &payload, encoder, out);
        }
        Unasked::Ahrs => return foreign_frame(AHRS_ID, &[0; 28], encoder, out),
        Unasked::Rangefinder => return foreign_frame(RANGEFINDER_ID, &[0; 8], encoder, out),
        // brkval, freemem (u16).
        Unasked::Meminfo => return foreign_frame(MEMINFO_ID, &[0, 0, 0xff, 0xff], encoder, out),
        Unasked::EkfStatusReport => {
            // Five variances (f32), then flags (u16): attitude, velocity and position good.
            let mut payload = vec![0u8; 22];
            payload[20..22].copy_from_slice(&0x1fu16.to_le_bytes());
            return foreign_frame(EKF_STATUS_REPORT_ID, &payload, encoder, out);
        }
    };
    encoder.encode(&message, out);
}

fn floats_then_zeros(values: &[f32], length: usize) -> Vec<u8> {
    let mut payload: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    payload.resize(length, 0);
    payload
}

/// A MAVLink 2 frame of an ardupilotmega message: header, payload, X.25 CRC over both and
/// the message's CRC extra. Its sequence number is the encoder's next (not advanced).
fn foreign_frame(message_id: u32, payload: &[u8], encoder: &Encoder, out: &mut Vec<u8>) {
    let Some(&(_, crc_extra, _)) = auvpilot_dialect::foreign::FOREIGN_MESSAGES
        .iter()
        .find(|(id, _, _)| *id == message_id)
    else {
        return;
    };
    let start = out.len();
    let id = message_id.to_le_bytes();
    out.extend_from_slice(&[
        0xfd,
        payload.len() as u8,
        0,
        0,
        encoder.sequence(),
        encoder.system_id(),
        encoder.component_id(),
        id[0],
        id[1],
        id[2],
    ]);
    out.extend_from_slice(payload);
    let crc = x25(&out[start + 1..], crc_extra);
    out.extend_from_slice(&crc.to_le_bytes());
}

/// MAVLink's CRC-16/MCRF4XX (X.25) of `bytes` then `extra`.
fn x25(bytes: &[u8], extra: u8) -> u16 {
    let mut crc: u16 = 0xffff;
    for &byte in bytes.iter().chain(std::iter::once(&extra)) {
        let mut tmp = byte ^ (crc & 0xff) as u8;
        tmp ^= tmp << 4;
        let tmp = u16::from(tmp);
        crc = (crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4);
    }
    crc
}
