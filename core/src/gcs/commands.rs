//! COMMAND_LONG and COMMAND_INT: every command is answered by a COMMAND_ACK carrying the same
//! command id, addressed to the requester, and sent to the requester only.
//!
//! DO_SET_MODE never arms or disarms: MAVSDK's p1 carries its stale idea of the armed bit.
//! How a mode request is read is in [`super::modes`]; a request that names no mode of ours is
//! DENIED with a STATUSTEXT that names the request and our modes.
//!
//! MISSION_START while the mission is being flown restarts it from `param1` (default 0), joined
//! from the vehicle's current position *and velocity* (see `Trajectory::build_from_motion`), so
//! the vehicle does not brake to a standstill first.

use std::net::SocketAddr;
use std::time::Duration;

use crate::clock::MonoTime;

use auvpilot_dialect::auvpilot::{MavCmd, MavResult, MavSeverity, MESSAGE_INTERVAL_DATA};
use auvpilot_dialect::codec::MavMessage;

use super::modes::FlightMode;
use super::telemetry::{IntervalSetting, Stream};
use super::wire::RawCommand;
use super::{Datagrams, Gcs, Outbox, Refusal, VehicleControl};

// The commands we answer, as the raw u16 a command frame carries (commands the dialect's
// `MavCmd` does not know must still be acknowledged, so matching happens on the number).
pub const CMD_DO_SET_MODE: u16 = MavCmd::MAV_CMD_DO_SET_MODE as u16;
pub const CMD_DO_SET_STANDARD_MODE: u16 = MavCmd::MAV_CMD_DO_SET_STANDARD_MODE as u16;
pub const CMD_GET_HOME_POSITION: u16 = MavCmd::MAV_CMD_GET_HOME_POSITION as u16;
pub const CMD_DO_SET_MISSION_CURRENT: u16 = MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT as u16;
pub const CMD_MISSION_START: u16 = MavCmd::MAV_CMD_MISSION_START as u16;
pub const CMD_COMPONENT_ARM_DISARM: u16 = MavCmd::MAV_CMD_COMPONENT_ARM_DISARM as u16;
pub const CMD_GET_MESSAGE_INTERVAL: u16 = MavCmd::MAV_CMD_GET_MESSAGE_INTERVAL as u16;
pub const CMD_SET_MESSAGE_INTERVAL: u16 = MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL as u16;
pub const CMD_REQUEST_MESSAGE: u16 = MavCmd::MAV_CMD_REQUEST_MESSAGE as u16;
pub const CMD_REQUEST_AUTOPILOT_CAPABILITIES: u16 =
    MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES as u16;

impl Gcs {
    pub(super) fn on_command(
        &mut self,
        command: &RawCommand,
        from: SocketAddr,
        target: (u8, u8),
        now: MonoTime,
        vehicle: &mut dyn VehicleControl,
        datagrams: &mut Datagrams,
    ) {
        let p = command.params;
        // The replies that follow the ACK, if any.
        let mut replies: Vec<MavMessage> = Vec::new();
        let outcome: Result<(), Refusal> = match command.command {
            CMD_COMPONENT_ARM_DISARM => if p[0] == 1.0 {
                vehicle.set_armed(true)
            } else if p[0] == 0.0 {
                vehicle.set_armed(false)
            } else {
                Err(Refusal::denied(format!(
                    "ARM_DISARM: param1 = {}: must be 0 or 1",
                    p[0]
                )))
            }
            .map(|()| {
                self.snapshot.armed = p[0] == 1.0;
            }),
            CMD_DO_SET_MODE => match self.config.mode_numbers.from_do_set_mode(p[0], p[1], p[2]) {
                Ok(mode) => self.switch_mode(mode, vehicle, datagrams),
                Err(reason) => Err(Refusal::denied(reason)),
            },
            CMD_DO_SET_STANDARD_MODE => {
                let mode = (p[0].is_finite() && (0.0..=255.0).contains(&p[0]))
                    .then(|| FlightMode::from_standard_mode(p[0] as u8))
                    .flatten();
                match mode {
                    Some(mode) => self.switch_mode(mode, vehicle, datagrams),
                    None => Err(Refusal::denied(format!(
                        "DO_SET_STANDARD_MODE {}: not a standard mode of ours (MISSION 6)",
                        p[0]
                    ))),
                }
            }
            CMD_GET_HOME_POSITION => {
                replies.push(self.home_position());
                Ok(())
            }
            CMD_MISSION_START => {
                let len = self.mission.mission().len();
                if len == 0 {
                    Err(Refusal::denied("mission start refused: no mission stored"))
                } else {
                    let first = p[0];
                    let seq =
                        if first.is_finite() && first >= 0.0 && (first as u32) < u32::from(len) {
                            first as u16
                        } else {
                            0
                        };
                    let was = self.snapshot.mode;
                    vehicle.start_mission(seq).map(|()| {
                        self.snapshot.mode = FlightMode::Mission;
                        self.resume_seq = seq;
                        if was != FlightMode::Mission {
                            self.mode_changed(datagrams);
                        }
                    })
                }
            }
            CMD_DO_SET_MISSION_CURRENT => {
                let len = self.mission.mission().len();
                let seq = p[0];
                if seq.is_finite() && seq >= 0.0 && (seq as u32) < u32::from(len) {
                    if let Some(event) = self.mission.on_set_current(seq as u16) {
                        self.on_mission_event(event, vehicle, datagrams);
                    }
                    Ok(())
                } else {
                    Err(Refusal::denied(format!(
                        "DO_SET_MISSION_CURRENT {seq}: the mission has {len} items"
                    )))
                }
            }
            CMD_SET_MESSAGE_INTERVAL => self.set_message_interval(p[0], p[1], from, now),
            CMD_GET_MESSAGE_INTERVAL => {
                let id = p[0] as u32;
                match Stream::from_message_id(id) {
                    Some(stream) => {
                        let rates = &self.tunables.telemetry;
                        let interval = self
                            .peers
                            .get_mut(from)
                            .and_then(|peer| peer.schedule.interval(stream, rates));
                        replies.push(MavMessage::MESSAGE_INTERVAL(MESSAGE_INTERVAL_DATA {
                            interval_us: interval.map_or(-1, |d| d.as_micros() as i32),
                            message_id: id as u16,
                        }));
                        Ok(())
                    }
                    None => Err(Refusal::denied(format!(
                        "GET_MESSAGE_INTERVAL: message {id} is not streamed"
                    ))),
                }
            }
            CMD_REQUEST_MESSAGE => {
                let id = p[0];
                let messages = if id.is_finite() && id >= 0.0 {
                    self.requested_messages(id as u32, p[1])
                } else {
                    Vec::new()
                };
                if messages.is_empty() {
                    Err(Refusal {
                        result: MavResult::MAV_RESULT_UNSUPPORTED,
                        reason: String::new(),
                    })
                } else {
                    replies = messages;
                    Ok(())
                }
            }
            CMD_REQUEST_AUTOPILOT_CAPABILITIES => {
                replies.push(self.autopilot_version());
                Ok(())
            }
            _ => Err(Refusal {
                result: MavResult::MAV_RESULT_UNSUPPORTED,
                reason: String::new(),
            }),
        };
        let result = match &outcome {
            Ok(()) => MavResult::MAV_RESULT_ACCEPTED,
            Err(refusal) => refusal.result,
        };
        {
            let mut out = Outbox {
                wire: &mut self.wire,
                datagrams,
            };
            out.command_ack(from, command.command, result, target);
            for reply in &replies {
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

    /// Enters `mode` (MISSION resumes the stored mission) and tells every ground station.
    pub(super) fn switch_mode(
        &mut self,
        mode: FlightMode,
        vehicle: &mut dyn VehicleControl,
        datagrams: &mut Datagrams,
    ) -> Result<(), Refusal> {
        let was = self.snapshot.mode;
        self.enter_mode(mode, vehicle)?;
        self.snapshot.mode = mode;
        if was != mode {
            self.mode_changed(datagrams);
        }
        Ok(())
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
