//! COMMAND_LONG and COMMAND_INT, one file a command family (as ArduSub keeps one file a mode):
//! [`arm`] (COMPONENT_ARM_DISARM), [`mode`] (DO_SET_MODE, DO_SET_STANDARD_MODE and the
//! SET_MODE message), [`mission`] (MISSION_START, DO_SET_MISSION_CURRENT) and [`messages`]
//! (REQUEST_MESSAGE, REQUEST_AUTOPILOT_CAPABILITIES, GET_HOME_POSITION, SET/GET_MESSAGE_INTERVAL).
//!
//! A handler returns an [`Outcome`]: the replies that follow the ACK, or a [`Refusal`].
//! [`Gcs::acknowledge`] turns it into the one COMMAND_ACK (same command id, addressed to the
//! requester, sent to the requester only), the replies, and the STATUSTEXT saying why when
//! refused. Commands the dialect does not know are acknowledged UNSUPPORTED all the same, so
//! the dispatch matches on the raw number the frame carries, named after the dialect's `MavCmd`.

mod arm;
mod messages;
mod mission;
mod mode;

use std::net::SocketAddr;

use crate::clock::MonoTime;

use auvpilot_dialect::auvpilot::{MavCmd, MavResult, MavSeverity};
use auvpilot_dialect::codec::MavMessage;

use super::wire::RawCommand;
use super::{Datagrams, Gcs, Outbox, Refusal, VehicleControl};

const ARM_DISARM: u16 = MavCmd::MAV_CMD_COMPONENT_ARM_DISARM as u16;
pub(super) const DO_SET_MODE: u16 = MavCmd::MAV_CMD_DO_SET_MODE as u16;
const DO_SET_STANDARD_MODE: u16 = MavCmd::MAV_CMD_DO_SET_STANDARD_MODE as u16;
const MISSION_START: u16 = MavCmd::MAV_CMD_MISSION_START as u16;
const DO_SET_MISSION_CURRENT: u16 = MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT as u16;
const GET_HOME_POSITION: u16 = MavCmd::MAV_CMD_GET_HOME_POSITION as u16;
const SET_MESSAGE_INTERVAL: u16 = MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL as u16;
const GET_MESSAGE_INTERVAL: u16 = MavCmd::MAV_CMD_GET_MESSAGE_INTERVAL as u16;
const REQUEST_MESSAGE: u16 = MavCmd::MAV_CMD_REQUEST_MESSAGE as u16;
const REQUEST_AUTOPILOT_CAPABILITIES: u16 = MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES as u16;

/// What a command handler did: the replies that follow the ACK, or why not.
type Outcome = Result<Vec<MavMessage>, Refusal>;

/// Accepted, nothing to send after the ACK.
fn done() -> Outcome {
    Ok(Vec::new())
}

/// UNSUPPORTED, without a STATUSTEXT (a ground station asks for what it knows).
fn unsupported() -> Refusal {
    Refusal {
        result: MavResult::MAV_RESULT_UNSUPPORTED,
        reason: String::new(),
    }
}

/// Where a command came from and what it may touch.
pub(super) struct Request<'a> {
    pub from: SocketAddr,
    pub target: (u8, u8),
    pub now: MonoTime,
    pub vehicle: &'a mut dyn VehicleControl,
    pub datagrams: &'a mut Datagrams,
}

impl Gcs {
    pub(super) fn on_command(&mut self, command: &RawCommand, request: Request) {
        let p = &command.params;
        let Request {
            from,
            target,
            now,
            vehicle,
            datagrams,
        } = request;
        let outcome = match command.command {
            ARM_DISARM => self.arm_disarm(p[0], vehicle),
            DO_SET_MODE => self.do_set_mode(p, from, vehicle, datagrams),
            DO_SET_STANDARD_MODE => self.do_set_standard_mode(p[0], vehicle, datagrams),
            MISSION_START => self.mission_start(p[0], vehicle, datagrams),
            DO_SET_MISSION_CURRENT => self.set_mission_current(p[0], vehicle, datagrams),
            GET_HOME_POSITION => Ok(vec![self.home_position()]),
            SET_MESSAGE_INTERVAL => self.set_message_interval(p[0], p[1], from, now),
            GET_MESSAGE_INTERVAL => self.get_message_interval(p[0], from),
            REQUEST_MESSAGE => self.request_message(p[0], p[1], from),
            REQUEST_AUTOPILOT_CAPABILITIES => Ok(vec![self.autopilot_version()]),
            _ => Err(unsupported()),
        };
        self.acknowledge(command.command, outcome, from, target, datagrams);
    }

    /// The one COMMAND_ACK for `command`, then the replies, or the STATUSTEXT saying why not.
    pub(super) fn acknowledge(
        &mut self,
        command: u16,
        outcome: Outcome,
        from: SocketAddr,
        target: (u8, u8),
        datagrams: &mut Datagrams,
    ) {
        let result = outcome
            .as_ref()
            .map_or_else(|refusal| refusal.result, |_| MavResult::MAV_RESULT_ACCEPTED);
        let mut out = Outbox {
            wire: &mut self.wire,
            datagrams,
        };
        out.command_ack(from, command, result, target);
        match outcome {
            Ok(replies) => {
                for reply in &replies {
                    out.send(from, reply);
                }
            }
            Err(refusal) if !refusal.reason.is_empty() => {
                self.statustext(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    &refusal.reason,
                    datagrams,
                );
            }
            Err(_) => {}
        }
    }
}
