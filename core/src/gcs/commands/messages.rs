//! REQUEST_MESSAGE, SET_MESSAGE_INTERVAL and GET_MESSAGE_INTERVAL (per-peer stream rates).

use std::net::SocketAddr;
use std::time::Duration;

use auvpilot_dialect::auvpilot::{
    MavModeProperty, MavResult, AUTOPILOT_VERSION_DATA, AVAILABLE_MODES_DATA, HOME_POSITION_DATA,
    MESSAGE_INTERVAL_DATA, PARAM_VALUE_DATA,
};
use auvpilot_dialect::codec::MavMessage;
use mavlink_core::MessageData;

use super::{unsupported, Outcome};
use crate::clock::MonoTime;
use crate::gcs::modes::{FlightMode, Numbering};
use crate::gcs::telemetry::{IntervalSetting, Stream, MAX_RATE_HZ};
use crate::gcs::{params, Gcs, Refusal};

impl Gcs {
    /// REQUEST_MESSAGE(`message_id`, `param2`): the message after the ACK (in the requester's
    /// mode numbering), UNSUPPORTED for what we do not have.
    pub(super) fn request_message(
        &self,
        message_id: f32,
        param2: f32,
        from: SocketAddr,
    ) -> Outcome {
        let numbering = self.peers.numbering(from);
        let messages = if message_id.is_finite() && message_id >= 0.0 {
            self.requested_messages(message_id as u32, param2, numbering)
        } else {
            Vec::new()
        };
        if messages.is_empty() {
            Err(unsupported())
        } else {
            Ok(messages)
        }
    }

    fn requested_messages(
        &self,
        message_id: u32,
        param2: f32,
        numbering: Numbering,
    ) -> Vec<MavMessage> {
        match message_id {
            AUTOPILOT_VERSION_DATA::ID => vec![self.autopilot_version()],
            HOME_POSITION_DATA::ID => vec![self.home_position()],
            PARAM_VALUE_DATA::ID => {
                // REQUEST_MESSAGE's param2 names the index; without it, the first.
                let index = if param2.is_finite() && param2 >= 0.0 {
                    param2 as usize
                } else {
                    0
                };
                params::value(index, &self.tunables)
                    .map(MavMessage::PARAM_VALUE)
                    .into_iter()
                    .collect()
            }
            AVAILABLE_MODES_DATA::ID => available_modes(numbering, param2),
            id => Stream::from_message_id(id)
                .and_then(|s| self.stream_message_in(s, numbering))
                .into_iter()
                .collect(),
        }
    }

    pub(super) fn get_message_interval(&mut self, message_id: f32, from: SocketAddr) -> Outcome {
        let id = message_id as u32;
        let stream = Stream::from_message_id(id).ok_or_else(|| {
            Refusal::denied(format!(
                "GET_MESSAGE_INTERVAL: message {id} is not streamed"
            ))
        })?;
        let rates = &self.tunables.telemetry;
        let interval = self
            .peers
            .get_mut(from)
            .and_then(|peer| peer.schedule.interval(stream, rates));
        Ok(vec![MavMessage::MESSAGE_INTERVAL(MESSAGE_INTERVAL_DATA {
            interval_us: interval.map_or(-1, |d| d.as_micros() as i32),
            message_id: id as u16,
        })])
    }

    pub(super) fn set_message_interval(
        &mut self,
        message_id: f32,
        interval_us: f32,
        from: SocketAddr,
        now: MonoTime,
    ) -> Outcome {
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
        let setting = interval_setting(interval_us)?;
        let peer = self
            .peers
            .get_mut(from)
            .ok_or_else(|| Refusal::temporarily_rejected("SET_MESSAGE_INTERVAL: unknown peer"))?;
        peer.schedule.set(stream, setting, now);
        Ok(Vec::new())
    }
}

/// SET_MESSAGE_INTERVAL's param2: 0 the default, -1 off, else microseconds (at most
/// [`MAX_RATE_HZ`]).
fn interval_setting(interval_us: f32) -> Result<IntervalSetting, Refusal> {
    if interval_us == 0.0 {
        Ok(IntervalSetting::Default)
    } else if interval_us == -1.0 {
        Ok(IntervalSetting::Off)
    } else if interval_us.is_finite() && interval_us > 0.0 {
        let min_us = 1e6 / MAX_RATE_HZ;
        Ok(IntervalSetting::Every(Duration::from_micros(
            f64::from(interval_us).max(min_us) as u64,
        )))
    } else {
        Err(Refusal::denied(format!(
            "SET_MESSAGE_INTERVAL: interval {interval_us} us: must be > 0, 0 (default) or -1 (off)"
        )))
    }
}

/// AVAILABLE_MODES: all of them (`index` 0), or the one with that 1-based index; numbers and
/// names in `numbers`.
fn available_modes(numbers: Numbering, index: f32) -> Vec<MavMessage> {
    let all = index == 0.0 || !index.is_finite();
    FlightMode::ALL
        .iter()
        .copied()
        .filter(|mode| all || f32::from(mode.index()) == index)
        .map(|mode| {
            let mut name = [0u8; 35];
            let text = numbers.name(mode).as_bytes();
            name[..text.len()].copy_from_slice(text);
            MavMessage::AVAILABLE_MODES(AVAILABLE_MODES_DATA {
                number_modes: FlightMode::ALL.len() as u8,
                mode_index: mode.index(),
                standard_mode: mode.standard_mode(),
                custom_mode: numbers.custom_mode(mode),
                properties: MavModeProperty::empty(),
                mode_name: name.into(),
            })
        })
        .collect()
}
