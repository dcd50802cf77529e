//! COMMAND_LONG and COMMAND_INT: every command is answered by a COMMAND_ACK carrying the same
//! command id, addressed to the requester, and sent to the requester only.
//!
//! DO_SET_MODE never arms or disarms: MAVSDK's p1 carries its stale idea of the armed bit.

use std::net::SocketAddr;
use std::time::Duration;

use crate::clock::MonoTime;

use auvpilot_dialect::auvpilot::{
    MavCmd, MavModeFlag, MavResult, MavSeverity, MESSAGE_INTERVAL_DATA,
};
use auvpilot_dialect::codec::MavMessage;

use super::modes::FlightMode;
use super::telemetry::{IntervalSetting, Stream};
use super::wire::RawCommand;
use super::{Datagrams, Gcs, Outbox, Refusal, VehicleControl};

// The commands we answer, as the raw u16 a command frame carries (commands the dialect's
// `MavCmd` does not know must still be acknowledged, so matching happens on the number).
pub const CMD_DO_SET_MODE: u16 = MavCmd::MAV_CMD_DO_SET_MODE as u16;
pub const CMD_DO_SET_MISSION_CURRENT: u16 = MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT as u16;
pub const CMD_MISSION_START: u16 = MavCmd::MAV_CMD_MISSION_START as u16;
pub const CMD_COMPONENT_ARM_DISARM: u16 = MavCmd::MAV_CMD_COMPONENT_ARM_DISARM as u16;
pub const CMD_GET_MESSAGE_INTERVAL: u16 = MavCmd::MAV_CMD_GET_MESSAGE_INTERVAL as u16;
pub const CMD_SET_MESSAGE_INTERVAL: u16 = MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL as u16;
pub const CMD_REQUEST_MESSAGE: u16 = MavCmd::MAV_CMD_REQUEST_MESSAGE as u16;
pub const CMD_REQUEST_AUTOPILOT_CAPABILITIES: u16 =
    MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES as u16;

const CUSTOM_MODE_ENABLED: u8 = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits();

impl Gcs {
    /// Answers one command: its handler decides, then the one COMMAND_ACK (with the same
    /// `command`) goes out, the handler's reply after it, and a STATUSTEXT with the reason of a
    /// refusal.
    pub(super) fn on_command(
        &mut self,
        command: &RawCommand,
        from: SocketAddr,
        target: (u8, u8),
        now: MonoTime,
        vehicle: &mut dyn VehicleControl,
        datagrams: &mut Datagrams,
    ) {
        let outcome = self.dispatch(command, from, now, vehicle, datagrams);
        let result = match &outcome {
            Ok(_) => MavResult::MAV_RESULT_ACCEPTED,
            Err(refusal) => refusal.result,
        };
        {
            let mut out = Outbox {
                wire: &mut self.wire,
                datagrams,
            };
            out.command_ack(from, command.command, result, target);
            if let Ok(Some(reply)) = &outcome {
                out.send(from, reply);
            }
        }
        if let Err(refusal) = outcome {
            if !refusal.reason.is_empty() {
                self.statustext(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    &refusal.reason,
                    datagrams,
                );
            }
        }
    }

    /// One handler per command; each returns the message to send after the ACK, if any.
    fn dispatch(
        &mut self,
        command: &RawCommand,
        from: SocketAddr,
        now: MonoTime,
        vehicle: &mut dyn VehicleControl,
        datagrams: &mut Datagrams,
    ) -> Result<Option<MavMessage>, Refusal> {
        let p = command.params;
        match command.command {
            CMD_COMPONENT_ARM_DISARM => self.on_arm_disarm(p[0], vehicle).map(|()| None),
            CMD_DO_SET_MODE => self.on_set_mode(p, vehicle).map(|()| None),
            CMD_MISSION_START => self.on_mission_start(p[0], vehicle).map(|()| None),
            CMD_DO_SET_MISSION_CURRENT => self
                .on_set_mission_current(p[0], vehicle, datagrams)
                .map(|()| None),
            CMD_SET_MESSAGE_INTERVAL => self
                .set_message_interval(p[0], p[1], from, now)
                .map(|()| None),
            CMD_GET_MESSAGE_INTERVAL => self.on_get_message_interval(p[0], from).map(Some),
            CMD_REQUEST_MESSAGE => self.on_request_message(p[0]).map(Some),
            CMD_REQUEST_AUTOPILOT_CAPABILITIES => Ok(Some(self.autopilot_version())),
            _ => Err(Refusal {
                result: MavResult::MAV_RESULT_UNSUPPORTED,
                reason: String::new(),
            }),
        }
    }

    /// COMPONENT_ARM_DISARM: param 1 is 1 (arm) or 0 (disarm).
    fn on_arm_disarm(&mut self, arm: f32, vehicle: &mut dyn VehicleControl) -> Result<(), Refusal> {
        if arm == 1.0 {
            vehicle.set_armed(true)
        } else if arm == 0.0 {
            vehicle.set_armed(false)
        } else {
            Err(Refusal::denied(format!(
                "ARM_DISARM: param1 = {arm}: must be 0 or 1"
            )))
        }
        .map(|()| {
            self.snapshot.armed = arm == 1.0;
        })
    }

    /// DO_SET_MODE by PX4 custom mode (param 2 main mode, param 3 sub mode); never arms.
    fn on_set_mode(
        &mut self,
        p: [f32; 7],
        vehicle: &mut dyn VehicleControl,
    ) -> Result<(), Refusal> {
        let base_mode = p[0] as u8;
        let mode = if base_mode & CUSTOM_MODE_ENABLED != 0 {
            FlightMode::from_px4(p[1] as u8, p[2] as u8)
        } else {
            None
        };
        match mode {
            Some(mode) => self.enter_mode(mode, vehicle).map(|()| {
                self.snapshot.mode = mode;
            }),
            None => Err(Refusal {
                result: MavResult::MAV_RESULT_UNSUPPORTED,
                reason: format!(
                    "DO_SET_MODE {} {} {}: not a mode of ours (MANUAL 1, HOLD 4/3, MISSION 4/4)",
                    p[0], p[1], p[2]
                ),
            }),
        }
    }

    /// MISSION_START from item `first` (param 1; out of range: from the first item).
    fn on_mission_start(
        &mut self,
        first: f32,
        vehicle: &mut dyn VehicleControl,
    ) -> Result<(), Refusal> {
        let len = self.mission.mission().len();
        if len == 0 {
            return Err(Refusal::denied("mission start refused: no mission stored"));
        }
        let seq = if first.is_finite() && first >= 0.0 && (first as u32) < u32::from(len) {
            first as u16
        } else {
            0
        };
        vehicle.start_mission(seq).map(|()| {
            self.snapshot.mode = FlightMode::Mission;
            self.resume_seq = seq;
        })
    }

    /// DO_SET_MISSION_CURRENT: continue the mission from item `seq` (param 1).
    fn on_set_mission_current(
        &mut self,
        seq: f32,
        vehicle: &mut dyn VehicleControl,
        datagrams: &mut Datagrams,
    ) -> Result<(), Refusal> {
        let len = self.mission.mission().len();
        if !(seq.is_finite() && seq >= 0.0 && (seq as u32) < u32::from(len)) {
            return Err(Refusal::denied(format!(
                "DO_SET_MISSION_CURRENT {seq}: the mission has {len} items"
            )));
        }
        if let Some(event) = self.mission.on_set_current(seq as u16) {
            self.on_mission_event(event, vehicle, datagrams);
        }
        Ok(())
    }

    /// GET_MESSAGE_INTERVAL: the peer's interval of one stream, as MESSAGE_INTERVAL.
    fn on_get_message_interval(
        &mut self,
        message_id: f32,
        from: SocketAddr,
    ) -> Result<MavMessage, Refusal> {
        let id = message_id as u32;
        let Some(stream) = Stream::from_message_id(id) else {
            return Err(Refusal::denied(format!(
                "GET_MESSAGE_INTERVAL: message {id} is not streamed"
            )));
        };
        let rates = &self.tunables.telemetry;
        let interval = self
            .peers
            .get_mut(from)
            .and_then(|peer| peer.schedule.interval(stream, rates));
        Ok(MavMessage::MESSAGE_INTERVAL(MESSAGE_INTERVAL_DATA {
            interval_us: interval.map_or(-1, |d| d.as_micros() as i32),
            message_id: id as u16,
        }))
    }

    /// REQUEST_MESSAGE: the message of id param 1, if we can produce it.
    fn on_request_message(&mut self, message_id: f32) -> Result<MavMessage, Refusal> {
        (message_id.is_finite() && message_id >= 0.0)
            .then(|| self.requested_message(message_id as u32))
            .flatten()
            .ok_or(Refusal {
                result: MavResult::MAV_RESULT_UNSUPPORTED,
                reason: String::new(),
            })
    }

    fn set_message_interval(
        &mut self,
        message_id: f32,
        interval_us: f32,
        from: SocketAddr,
        now: MonoTime,
    ) -> Result<(), Refusal> {
        let id = message_id as u32;
        let Some(stream) = (message_id >= 0.0)
            .then(|| Stream::from_message_id(id))
            .flatten()
        else {
            // Ground stations ask for whatever they know (MAVSDK asks for a dozen at connect):
            // DENIED without a STATUSTEXT each time.
            return Err(Refusal {
                result: MavResult::MAV_RESULT_DENIED,
                reason: String::new(),
            });
        };
        let setting = if interval_us == 0.0 {
            IntervalSetting::Default
        } else if interval_us == -1.0 {
            IntervalSetting::Off
        } else if interval_us.is_finite() && interval_us > 0.0 {
            let min_us = 1e6 / super::telemetry::MAX_RATE_HZ;
            IntervalSetting::Every(Duration::from_micros(
                f64::from(interval_us).max(min_us) as u64
            ))
        } else {
            return Err(Refusal::denied(format!(
                "SET_MESSAGE_INTERVAL: interval {interval_us} us: must be > 0, 0 (default) or -1 (off)"
            )));
        };
        match self.peers.get_mut(from) {
            Some(peer) => {
                peer.schedule.set(stream, setting, now);
                Ok(())
            }
            None => Err(Refusal::temporarily_rejected(
                "SET_MESSAGE_INTERVAL: unknown peer",
            )),
        }
    }
}
