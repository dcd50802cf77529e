//! The streams' messages, one builder a message family, from the latest vehicle snapshot.
//! HEARTBEAT and CURRENT_MODE carry `custom_mode`, so they are built in the numbering of the
//! peers they go to ([`Stream::carries_mode`]); the others are the same for everyone.

use auvpilot_dialect::auvpilot::{
    AuvControllerKind, MavSysStatusSensorExtended, ATTITUDE_DATA, AUV_CONTROLLER_STATE_DATA,
    CURRENT_MODE_DATA, GLOBAL_POSITION_INT_DATA, LOCAL_POSITION_NED_DATA, SYS_STATUS_DATA,
};
use auvpilot_dialect::codec::MavMessage;

use crate::control::ControllerKind;

use super::modes::{self, Numbering};
use super::telemetry::Stream;
use super::{sensors, Gcs};

impl Gcs {
    /// The message of a stream for a peer of `numbering`, built from the latest snapshot
    /// (`None`: nothing to say yet).
    pub fn stream_message_in(&self, stream: Stream, numbering: Numbering) -> Option<MavMessage> {
        match stream {
            Stream::Heartbeat => Some(self.heartbeat(numbering)),
            Stream::CurrentMode => Some(self.current_mode(numbering)),
            Stream::LocalPositionNed => self.local_position_ned(),
            Stream::Attitude => self.attitude(),
            Stream::MissionCurrent => Some(self.mission_current(None)),
            Stream::SysStatus => Some(self.sys_status()),
            Stream::GlobalPositionInt => self.global_position_int(),
            Stream::HomePosition => Some(self.home_position()),
            Stream::ControllerState => Some(self.controller_state()),
        }
    }

    /// The message of a stream for a peer not heard from yet (ArduSub numbering, unless PX4's
    /// is forced).
    pub fn stream_message(&self, stream: Stream) -> Option<MavMessage> {
        self.stream_message_in(stream, self.peers.unheard_numbering())
    }

    fn time_boot_ms(&self) -> u32 {
        self.snapshot
            .state
            .map_or(0, |st| (st.time_usec / 1000) as u32)
    }

    fn heartbeat(&self, numbering: Numbering) -> MavMessage {
        let s = &self.snapshot;
        // CRITICAL while any failsafe is active, the vehicle side's or ours.
        let failsafe = s.failsafe || self.failsafe_active();
        MavMessage::HEARTBEAT(modes::heartbeat_numbered(
            numbering, s.armed, s.mode, failsafe,
        ))
    }

    fn current_mode(&self, numbering: Numbering) -> MavMessage {
        let mode = self.snapshot.mode;
        MavMessage::CURRENT_MODE(CURRENT_MODE_DATA {
            standard_mode: mode.standard_mode(),
            custom_mode: numbering.custom_mode(mode),
            intended_custom_mode: numbering.custom_mode(mode),
        })
    }

    fn local_position_ned(&self) -> Option<MavMessage> {
        let st = self.snapshot.state?;
        Some(MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            time_boot_ms: self.time_boot_ms(),
            x: st.north_m as f32,
            y: st.east_m as f32,
            z: self.snapshot.depth_m.unwrap_or(0.0) as f32,
            vx: st.north_velocity_m_s as f32,
            vy: st.east_velocity_m_s as f32,
            vz: 0.0,
        }))
    }

    fn attitude(&self) -> Option<MavMessage> {
        let st = self.snapshot.state?;
        Some(MavMessage::ATTITUDE(ATTITUDE_DATA {
            time_boot_ms: self.time_boot_ms(),
            roll: 0.0,
            pitch: 0.0,
            yaw: st.yaw_rad as f32,
            rollspeed: 0.0,
            pitchspeed: 0.0,
            yawspeed: st.yaw_rate_rad_s as f32,
        }))
    }

    fn sys_status(&self) -> MavMessage {
        let s = &self.snapshot;
        let bits = sensors::sensor_bits(s);
        // The navigation streams' own health (a stream plant) overrides the part's.
        let nav = crate::nav::sys_status_sensors(s.navigation);
        MavMessage::SYS_STATUS(SYS_STATUS_DATA {
            onboard_control_sensors_present: bits.present | nav.present,
            onboard_control_sensors_enabled: bits.enabled | nav.enabled,
            onboard_control_sensors_health: (bits.health & !nav.present) | nav.healthy,
            load: 0,
            voltage_battery: u16::MAX,
            current_battery: -1,
            drop_rate_comm: 0,
            errors_comm: 0,
            errors_count1: 0,
            errors_count2: 0,
            errors_count3: 0,
            errors_count4: 0,
            battery_remaining: -1,
            onboard_control_sensors_present_extended: MavSysStatusSensorExtended::empty(),
            onboard_control_sensors_enabled_extended: MavSysStatusSensorExtended::empty(),
            onboard_control_sensors_health_extended: MavSysStatusSensorExtended::empty(),
        })
    }

    fn global_position_int(&self) -> Option<MavMessage> {
        let st = self.snapshot.state?;
        let origin = self.mission.origin()?;
        let [lat, lon] = origin.to_global(st.north_m, st.east_m);
        let cm_s = |v: f64| (v * 100.0).round().clamp(-32767.0, 32767.0) as i16;
        let heading_cdeg = st.yaw_rad.to_degrees().rem_euclid(360.0) * 100.0;
        Some(MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
            time_boot_ms: self.time_boot_ms(),
            lat: (lat * 1e7).round() as i32,
            lon: (lon * 1e7).round() as i32,
            // A 3-DOF horizontal model: at the surface, depth not modelled.
            alt: 0,
            relative_alt: 0,
            vx: cm_s(st.north_velocity_m_s),
            vy: cm_s(st.east_velocity_m_s),
            vz: 0,
            // 0..35999 (36000 would read as unknown's neighbour).
            hdg: (heading_cdeg.round() as u16) % 36000,
        }))
    }

    fn controller_state(&self) -> MavMessage {
        let s = &self.snapshot;
        let c = &s.controller;
        let v = |v: &nalgebra::Vector3<f64>| [v[0] as f32, v[1] as f32, v[2] as f32];
        MavMessage::AUV_CONTROLLER_STATE(AUV_CONTROLLER_STATE_DATA {
            time_boot_ms: self.time_boot_ms(),
            sliding_surface: v(&c.sliding_surface),
            adaptive_gain: v(&c.adaptive_gain),
            adaptation_rate: v(&c.adaptation_rate),
            equivalent_control: v(&c.equivalent_control),
            wrench: v(&c.wrench),
            tracking_error: v(&c.tracking_error),
            controller: controller_kind(s.controller_kind),
        })
    }
}

fn controller_kind(kind: ControllerKind) -> AuvControllerKind {
    match kind {
        ControllerKind::Dlasmc => AuvControllerKind::AUV_CONTROLLER_KIND_DLASMC,
        ControllerKind::FixedSmc => AuvControllerKind::AUV_CONTROLLER_KIND_FIXED_SMC,
        ControllerKind::Pid => AuvControllerKind::AUV_CONTROLLER_KIND_PID,
        ControllerKind::DlasmcPlus => AuvControllerKind::AUV_CONTROLLER_KIND_DLASMC_PLUS,
        ControllerKind::CiDlasmc => AuvControllerKind::AUV_CONTROLLER_KIND_CI_DLASMC,
        ControllerKind::Fftc => AuvControllerKind::AUV_CONTROLLER_KIND_FFTC,
    }
}
