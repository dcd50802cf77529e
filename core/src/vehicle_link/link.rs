//! The link to the plant as one sans-IO object, in the manner of quinn-proto's `Connection`:
//! [`PlantLink::handle`] takes a datagram and its source and hands back the frames it verified,
//! each routed by the one table of state streams ([`STATE_STREAMS`]); what goes back to the plant
//! is encoded (and signed) by the same object. The link alone owns the plant's address, the
//! MAVLink 2 signing of both directions, the one decode of a datagram and the counters of
//! everything it refused, by cause. No socket and no clock here: the caller moves the bytes.

use std::net::SocketAddr;
use std::sync::Arc;

use auvpilot_dialect::auvpilot::{
    ATTITUDE_DATA, AUV_LOCKSTEP_TICK_DATA, AUV_STATE_DATA, LOCAL_POSITION_NED_DATA, ODOMETRY_DATA,
};
use auvpilot_dialect::codec::{
    decode_datagram, MavHeader, MavMessage, Message, Rejection, Signing,
};
use mavlink_core::MessageData;

use super::{LinkCounters, LinkEncoder, Reject};
use crate::pilot::{time_s_from_usec, Setpoint};

/// Which part of the autopilot takes a state-stream message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Route {
    /// A full state of our lockstep simulator (AUV_STATE): the state assembler, and the state is
    /// answered with its setpoint.
    FullState,
    /// The control instant of a lockstep plant that sends sensor streams (AUV_LOCKSTEP_TICK):
    /// the navigation loop flies the instant it names.
    Tick,
    /// A sensor stream: the navigation filter; without one (or beside AUV_STATE), the state
    /// assembler pairs ATTITUDE with LOCAL_POSITION_NED of the same stamp.
    Stream,
}

/// One row of [`STATE_STREAMS`].
#[derive(Debug, Clone, Copy)]
pub struct StateStream {
    pub message_id: u32,
    pub name: &'static str,
    pub route: Route,
    /// The plant time the message is stamped with, seconds (`None` for any other message).
    pub stamp_s: fn(&MavMessage) -> Option<f64>,
}

/// The state streams and who takes each: the only list of them. A new stream (a DVL's) is a new
/// row here, and the navigator's `on_message` arm that fuses it.
pub const STATE_STREAMS: [StateStream; 5] = [
    StateStream {
        message_id: AUV_STATE_DATA::ID,
        name: "AUV_STATE",
        route: Route::FullState,
        stamp_s: auv_state_stamp_s,
    },
    StateStream {
        message_id: AUV_LOCKSTEP_TICK_DATA::ID,
        name: "AUV_LOCKSTEP_TICK",
        route: Route::Tick,
        stamp_s: tick_stamp_s,
    },
    StateStream {
        message_id: ATTITUDE_DATA::ID,
        name: "ATTITUDE",
        route: Route::Stream,
        stamp_s: attitude_stamp_s,
    },
    StateStream {
        message_id: LOCAL_POSITION_NED_DATA::ID,
        name: "LOCAL_POSITION_NED",
        route: Route::Stream,
        stamp_s: local_position_stamp_s,
    },
    StateStream {
        message_id: ODOMETRY_DATA::ID,
        name: "ODOMETRY",
        route: Route::Stream,
        stamp_s: odometry_stamp_s,
    },
];

/// The row of [`STATE_STREAMS`] for `message`, if it is a state stream.
#[inline]
pub fn state_stream(message: &MavMessage) -> Option<&'static StateStream> {
    let id = message.message_id();
    STATE_STREAMS.iter().find(|stream| stream.message_id == id)
}

fn auv_state_stamp_s(message: &MavMessage) -> Option<f64> {
    match message {
        MavMessage::AUV_STATE(data) => Some(time_s_from_usec(data.time_usec)),
        _ => None,
    }
}

fn tick_stamp_s(message: &MavMessage) -> Option<f64> {
    match message {
        MavMessage::AUV_LOCKSTEP_TICK(data) => Some(time_s_from_usec(data.time_usec)),
        _ => None,
    }
}

fn attitude_stamp_s(message: &MavMessage) -> Option<f64> {
    match message {
        MavMessage::ATTITUDE(data) => Some(f64::from(data.time_boot_ms) / 1000.0),
        _ => None,
    }
}

fn local_position_stamp_s(message: &MavMessage) -> Option<f64> {
    match message {
        MavMessage::LOCAL_POSITION_NED(data) => Some(f64::from(data.time_boot_ms) / 1000.0),
        _ => None,
    }
}

fn odometry_stamp_s(message: &MavMessage) -> Option<f64> {
    match message {
        MavMessage::ODOMETRY(data) => Some(time_s_from_usec(data.time_usec)),
        _ => None,
    }
}

/// The routes a datagram's verified frames take (see [`STATE_STREAMS`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Routes {
    full_state: bool,
    tick: bool,
    stream: bool,
}

impl Routes {
    fn insert(&mut self, route: Route) {
        match route {
            Route::FullState => self.full_state = true,
            Route::Tick => self.tick = true,
            Route::Stream => self.stream = true,
        }
    }

    /// Whether a frame of the datagram takes `route`.
    pub fn has(&self, route: Route) -> bool {
        match route {
            Route::FullState => self.full_state,
            Route::Tick => self.tick,
            Route::Stream => self.stream,
        }
    }
}

/// One datagram from the plant, every frame verified once.
#[derive(Debug, Default)]
pub struct Inbound {
    /// The verified frames, in datagram order.
    pub frames: Vec<(MavHeader, MavMessage)>,
    /// The CRC-valid frames refused (another dialect's, unsigned, bad signature, replayed),
    /// each already counted.
    pub rejected: Vec<Rejection>,
    /// Where its state-stream frames go.
    pub routes: Routes,
}

/// The link to the plant: see the module documentation.
#[derive(Debug, Clone)]
pub struct PlantLink {
    plant: SocketAddr,
    signing: Option<Arc<Signing>>,
    encoder: LinkEncoder,
    counters: LinkCounters,
}

impl PlantLink {
    /// A link that takes datagrams from `plant` only, unsigned until [`PlantLink::set_signing`].
    pub fn new(plant: SocketAddr) -> Self {
        PlantLink {
            plant,
            signing: None,
            encoder: LinkEncoder::new(),
            counters: LinkCounters::default(),
        }
    }

    pub fn plant(&self) -> SocketAddr {
        self.plant
    }

    /// MAVLink 2 signing of both directions: everything sent signed, only frames signed with
    /// the key taken (the others counted by cause).
    pub fn set_signing(&mut self, signing: Option<Arc<Signing>>) {
        self.encoder.set_signing(signing.clone());
        self.signing = signing;
    }

    /// What the link received, by fate (the state checks are the assembler's: see
    /// [`LinkCounters::with_states`]).
    pub fn counters(&self) -> &LinkCounters {
        &self.counters
    }

    /// The one decode of a datagram on this link: from the plant only, every frame parsed and
    /// verified against the link's signing once, what it refused counted by cause, the frames
    /// it took routed by [`STATE_STREAMS`] (heartbeats and other messages counted).
    pub fn handle(&mut self, bytes: &[u8], source: SocketAddr) -> Result<Inbound, Reject> {
        self.counters.datagrams += 1;
        if source != self.plant {
            self.counters.wrong_source += 1;
            return Err(Reject::WrongSource(source));
        }
        let outcome = decode_datagram(bytes, self.signing.as_deref());
        self.counters.count_decode(&outcome);
        let mut routes = Routes::default();
        for (_, message) in &outcome.frames {
            match state_stream(message) {
                Some(stream) => routes.insert(stream.route),
                None if matches!(message, MavMessage::HEARTBEAT(_)) => {
                    self.counters.heartbeats += 1
                }
                None => self.counters.ignored += 1,
            }
        }
        Ok(Inbound {
            frames: outcome.frames,
            rejected: outcome.rejected,
            routes,
        })
    }

    /// Appends the setpoint's frames for the plant to `out` (see [`LinkEncoder::setpoint`]).
    pub fn send_setpoint(&mut self, setpoint: &Setpoint, armed: bool, out: &mut Vec<u8>) {
        self.encoder.setpoint(setpoint, armed, out);
    }

    /// Appends any message for the plant to `out`.
    pub fn send(&mut self, message: &MavMessage, out: &mut Vec<u8>) {
        self.encoder.message(message, out);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use auvpilot_dialect::auvpilot::HEARTBEAT_DATA;
    use auvpilot_dialect::codec::Encoder;

    #[test]
    fn every_state_stream_has_one_row_and_its_stamp() {
        let mut ids: Vec<u32> = STATE_STREAMS.iter().map(|s| s.message_id).collect();
        ids.sort_unstable();
        ids.dedup();
        assert_eq!(ids.len(), STATE_STREAMS.len());
        let attitude = MavMessage::ATTITUDE(ATTITUDE_DATA {
            time_boot_ms: 1_250,
            ..ATTITUDE_DATA::default()
        });
        let odometry = MavMessage::ODOMETRY(ODOMETRY_DATA {
            time_usec: 2_500_001,
            ..ODOMETRY_DATA::default()
        });
        for (message, name, route, stamp_s) in [
            (&attitude, "ATTITUDE", Route::Stream, 1.25),
            (&odometry, "ODOMETRY", Route::Stream, 2.500_001),
        ] {
            let stream = state_stream(message).unwrap();
            assert_eq!((stream.name, stream.route), (name, route));
            assert_eq!((stream.stamp_s)(message), Some(stamp_s));
            assert_eq!(stream.name, message.message_name());
        }
        let heartbeat = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
        assert!(state_stream(&heartbeat).is_none());
    }

    #[test]
    fn a_datagram_is_routed_and_its_other_frames_counted() {
        let plant: SocketAddr = "127.0.0.1:14560".parse().unwrap();
        let mut link = PlantLink::new(plant);
        let mut encoder = Encoder::new(1, 200);
        let mut bytes = Vec::new();
        for message in [
            MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()),
            MavMessage::ATTITUDE(ATTITUDE_DATA::default()),
            MavMessage::AUV_LOCKSTEP_TICK(AUV_LOCKSTEP_TICK_DATA::default()),
            super::super::setpoint_messages(&Setpoint::zero(0), false)[1].clone(),
        ] {
            encoder.encode(&message, &mut bytes);
        }
        let inbound = link.handle(&bytes, plant).unwrap();
        assert_eq!(inbound.frames.len(), 4);
        let routes = inbound.routes;
        assert!(routes.has(Route::Stream) && routes.has(Route::Tick));
        assert!(!routes.has(Route::FullState));
        let counters = *link.counters();
        assert_eq!(
            (counters.datagrams, counters.heartbeats, counters.ignored),
            (1, 1, 1)
        );
    }
}
