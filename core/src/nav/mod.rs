//! Navigation, sans-IO: the plant's state messages in (ATTITUDE, LOCAL_POSITION_NED, ODOMETRY,
//! AUV_STATE, each on its own stamp), the commands sent, and the control instant; the state estimate at that
//! instant and the health of each stream out.
//!
//! The filter is an extended Kalman filter ([`ekf`]) on the vehicle's own 3-DOF model in
//! Fossen's form with a disturbance-acceleration state and the water current (north, east);
//! a run of refusals on a stream widens its gate and then re-anchors on it, so that a model
//! error is absorbed rather than refused. It fuses each measurement at its
//! sampling time: one that arrives after newer ones (out of sequence) is fused at its place and
//! the newer ones re-fused after it, from a short history of beliefs. At a control instant it
//! predicts from the newest belief through the commands actually sent and the modelled thruster
//! lag, which compensates the latency of the streams and the thrust still building up.
//!
//! An exact full state (AUV_STATE) stamped with the control instant itself passes through
//! unchanged, so the ideal loop (one exact state per control step) flies exactly as without a
//! filter.
//!
//! [`time_map`] maps the plant's clock onto the service's; [`StreamHealth`] says when the
//! heading or the position is too old to fly on.

pub mod config;
pub mod ekf;
pub mod nav_loop;
pub mod time_map;

use auvpilot_dialect::auvpilot::{MavFrame, MavSysStatusSensor, ODOMETRY_DATA};
use auvpilot_dialect::codec::MavMessage;

pub use config::NavConfig;
pub use ekf::{Ekf, FilterCounters, Fusion, Measurement, NavModel, NisSum, Stamped, ThrustModel};
pub use time_map::TimeMap;

use crate::pilot::{time_s_from_usec, time_usec_from_s, StateSample};

/// Counts of the navigation front end (beyond the filter's own).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct NavCounters {
    pub attitude: u64,
    pub local_position: u64,
    pub odometry: u64,
    pub full_state: u64,
    /// ODOMETRY in a frame we do not fly on, or with a quaternion far from unit length.
    pub malformed: u64,
    pub nonfinite: u64,
    /// Stamps more than `max_time_jump_s` from the newest (a reboot once they persist).
    pub clock_jumps: u64,
    pub restarts: u64,
    pub filter: FilterCounters,
}

impl NavCounters {
    /// Measurements refused for any reason.
    pub fn rejected(&self) -> u64 {
        self.nonfinite
            + self.malformed
            + self.clock_jumps
            + self.filter.too_late
            + self.filter.duplicate
            + self.filter.outliers
    }
}

/// The state at a control instant, as good as the streams allow.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Health {
    /// Heading and position fresh.
    Good,
    /// The position stream is late: flying on the model for `position_age_s`.
    DeadReckoning { position_age_s: f64 },
    /// No heading for `age_s`: failsafe.
    HeadingStale { age_s: f64 },
    /// No position for `age_s`, beyond the dead-reckoning allowance: failsafe.
    PositionLost { age_s: f64 },
    /// Not started yet (no heading and position seen).
    NoState,
}

impl Health {
    /// Whether the estimate may be flown on.
    pub fn is_flyable(&self) -> bool {
        matches!(self, Health::Good | Health::DeadReckoning { .. })
    }
}

impl std::fmt::Display for Health {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Health::Good => write!(f, "navigation good"),
            Health::DeadReckoning { position_age_s } => write!(
                f,
                "position stale for {position_age_s:.2} s: dead reckoning"
            ),
            Health::HeadingStale { age_s } => {
                write!(f, "heading stale for {age_s:.2} s: failsafe")
            }
            Health::PositionLost { age_s } => write!(
                f,
                "position stale for {age_s:.2} s, beyond dead reckoning: failsafe"
            ),
            Health::NoState => write!(f, "no navigation state yet"),
        }
    }
}

/// SYS_STATUS sensor bits of the navigation streams: heading (ATTITUDE) as the AHRS, position
/// (LOCAL_POSITION_NED) as an external position source. Present and enabled once streams flow;
/// healthy only while fresh, so that a ground station sees dead reckoning as well as a failsafe.
pub struct NavSensorBits {
    pub present: MavSysStatusSensor,
    pub enabled: MavSysStatusSensor,
    pub healthy: MavSysStatusSensor,
}

/// The navigation part of SYS_STATUS's sensor bits for `health` (`None`: no streams, no bits).
pub fn sys_status_sensors(health: Option<Health>) -> NavSensorBits {
    let heading = MavSysStatusSensor::MAV_SYS_STATUS_AHRS;
    let position = MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_VISION_POSITION;
    let Some(health) = health else {
        let none = MavSysStatusSensor::empty();
        return NavSensorBits {
            present: none,
            enabled: none,
            healthy: none,
        };
    };
    let healthy = match health {
        Health::Good => heading | position,
        Health::DeadReckoning { .. } | Health::PositionLost { .. } => heading,
        Health::HeadingStale { .. } => position,
        Health::NoState => MavSysStatusSensor::empty(),
    };
    NavSensorBits {
        present: heading | position,
        enabled: heading | position,
        healthy,
    }
}

/// The last stamp of each stream, for [`Health`].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StreamHealth {
    pub heading_s: Option<f64>,
    pub position_s: Option<f64>,
}

impl StreamHealth {
    pub fn at(&self, time_s: f64, config: &NavConfig) -> Health {
        let (Some(heading), Some(position)) = (self.heading_s, self.position_s) else {
            return Health::NoState;
        };
        let heading_age = time_s - heading;
        let position_age = time_s - position;
        if heading_age > config.heading_timeout_s {
            Health::HeadingStale { age_s: heading_age }
        } else if position_age > config.position_timeout_s + config.dead_reckon_s {
            Health::PositionLost {
                age_s: position_age,
            }
        } else if position_age > config.position_timeout_s {
            Health::DeadReckoning {
                position_age_s: position_age,
            }
        } else {
            Health::Good
        }
    }
}

/// Consecutive jumped stamps that agree with each other before the plant counts as rebooted.
const JUMPS_TO_RESTART: u32 = 3;

/// The navigation front end: see the module documentation.
#[derive(Debug, Clone)]
pub struct Navigator {
    ekf: Ekf,
    /// The newest exact full state (AUV_STATE), for the pass-through.
    full_state: Option<StateSample>,
    health: StreamHealth,
    newest_stamp_s: Option<f64>,
    /// Stamp of the last jumped message and how many agreed in a row.
    jumped: Option<(f64, u32)>,
    counters: NavCounters,
    /// The newest belief predicted to the last control instant, and the filter revision it was
    /// predicted from: the next instant continues from it rather than from the belief.
    predicted: Option<(u64, ekf::Posterior)>,
}

impl Navigator {
    pub fn new(config: NavConfig, model: NavModel, thrust_model: ThrustModel) -> Self {
        Navigator {
            ekf: Ekf::new(config, model, thrust_model),
            full_state: None,
            health: StreamHealth::default(),
            newest_stamp_s: None,
            jumped: None,
            counters: NavCounters::default(),
            predicted: None,
        }
    }

    pub fn config(&self) -> &NavConfig {
        self.ekf.config()
    }

    pub fn counters(&self) -> NavCounters {
        NavCounters {
            filter: *self.ekf.counters(),
            ..self.counters
        }
    }

    pub fn ekf(&self) -> &Ekf {
        &self.ekf
    }

    pub fn stream_health(&self) -> &StreamHealth {
        &self.health
    }

    /// Forgets the plant's past (a reboot, or a new run).
    pub fn restart(&mut self) {
        self.ekf.restart();
        self.full_state = None;
        self.health = StreamHealth::default();
        self.newest_stamp_s = None;
        self.jumped = None;
        self.counters.restarts += 1;
    }

    /// One state message from the plant (others are ignored). Returns what became of it.
    pub fn on_message(&mut self, message: &MavMessage) -> Option<Fusion> {
        match message {
            MavMessage::ATTITUDE(data) => {
                self.counters.attitude += 1;
                let measurement = Measurement::Attitude {
                    yaw_rad: f64::from(data.yaw),
                    yaw_rate_rad_s: f64::from(data.yawspeed),
                };
                self.on_measurement(Stamped::at_boot_ms(data.time_boot_ms, measurement))
            }
            MavMessage::LOCAL_POSITION_NED(data) => {
                self.counters.local_position += 1;
                let measurement = Measurement::Position {
                    north_m: f64::from(data.x),
                    east_m: f64::from(data.y),
                    north_velocity_m_s: f64::from(data.vx),
                    east_velocity_m_s: f64::from(data.vy),
                };
                self.on_measurement(Stamped::at_boot_ms(data.time_boot_ms, measurement))
            }
            MavMessage::AUV_STATE(data) => {
                let sample = crate::vehicle_link::sample_from_auv_state(data);
                self.on_full_state(&sample)
            }
            MavMessage::ODOMETRY(data) => self.on_odometry(data),
            _ => None,
        }
    }

    /// ODOMETRY: position in MAV_FRAME_LOCAL_NED, heading from the attitude quaternion, the
    /// velocity in the body frame (child MAV_FRAME_BODY_FRD, rotated into NED by that heading)
    /// or in NED (child MAV_FRAME_LOCAL_NED), the yaw rate; fused as heading and position at
    /// the message's own stamp (`time_usec`).
    fn on_odometry(&mut self, data: &ODOMETRY_DATA) -> Option<Fusion> {
        self.counters.odometry += 1;
        let body_velocity = match (data.frame_id, data.child_frame_id) {
            (MavFrame::MAV_FRAME_LOCAL_NED, MavFrame::MAV_FRAME_BODY_FRD) => true,
            (MavFrame::MAV_FRAME_LOCAL_NED, MavFrame::MAV_FRAME_LOCAL_NED) => false,
            _ => {
                self.counters.malformed += 1;
                return None;
            }
        };
        let [w, x, y, z] = data.q.map(f64::from);
        let norm_squared = w * w + x * x + y * y + z * z;
        if norm_squared.is_finite() && (norm_squared - 1.0).abs() > 0.01 {
            self.counters.malformed += 1;
            return None;
        }
        // Heading of a unit quaternion (w, x, y, z), ZYX Euler angles.
        let yaw_rad = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
        let (u, v) = (f64::from(data.vx), f64::from(data.vy));
        let (north_velocity_m_s, east_velocity_m_s) = if body_velocity {
            let (sin, cos) = yaw_rad.sin_cos();
            (cos * u - sin * v, sin * u + cos * v)
        } else {
            (u, v)
        };
        let time_s = time_s_from_usec(data.time_usec);
        let attitude = Stamped {
            time_s,
            measurement: Measurement::Attitude {
                yaw_rad,
                yaw_rate_rad_s: f64::from(data.yawspeed),
            },
        };
        let position = Stamped {
            time_s,
            measurement: Measurement::Position {
                north_m: f64::from(data.x),
                east_m: f64::from(data.y),
                north_velocity_m_s,
                east_velocity_m_s,
            },
        };
        let finite =
            |stamped: &Stamped| stamped.time_s.is_finite() && stamped.measurement.is_finite();
        if !(finite(&attitude) && finite(&position)) {
            self.counters.nonfinite += 1;
            return None;
        }
        if !self.stamp_ok(time_s) {
            return None;
        }
        self.fuse(attitude);
        self.fuse(position)
    }

    /// An exact full state: kept for the pass-through, and fused as heading and position.
    pub fn on_full_state(&mut self, sample: &StateSample) -> Option<Fusion> {
        self.counters.full_state += 1;
        if !sample.is_finite() {
            self.counters.nonfinite += 1;
            return None;
        }
        let time_s = sample.time_s();
        if !self.stamp_ok(time_s) {
            return None;
        }
        self.full_state = Some(*sample);
        let attitude = Stamped {
            time_s,
            measurement: Measurement::Attitude {
                yaw_rad: sample.yaw_rad,
                yaw_rate_rad_s: sample.yaw_rate_rad_s,
            },
        };
        let position = Stamped {
            time_s,
            measurement: Measurement::Position {
                north_m: sample.north_m,
                east_m: sample.east_m,
                north_velocity_m_s: sample.north_velocity_m_s,
                east_velocity_m_s: sample.east_velocity_m_s,
            },
        };
        self.fuse(attitude);
        self.fuse(position)
    }

    fn on_measurement(&mut self, stamped: Stamped) -> Option<Fusion> {
        if !(stamped.time_s.is_finite() && stamped.measurement.is_finite()) {
            self.counters.nonfinite += 1;
            return None;
        }
        if !self.stamp_ok(stamped.time_s) {
            return None;
        }
        self.fuse(stamped)
    }

    fn fuse(&mut self, stamped: Stamped) -> Option<Fusion> {
        let fate = self.ekf.on_measurement(stamped);
        if matches!(
            fate,
            Fusion::Fused
                | Fusion::OutOfSequence
                | Fusion::Reset
                | Fusion::Started
                | Fusion::Waiting
        ) {
            let slot = match stamped.measurement {
                Measurement::Attitude { .. } => &mut self.health.heading_s,
                Measurement::Position { .. } => &mut self.health.position_s,
            };
            *slot = Some(slot.map_or(stamped.time_s, |t: f64| t.max(stamped.time_s)));
            let newest = self.newest_stamp_s.get_or_insert(stamped.time_s);
            *newest = newest.max(stamped.time_s);
        }
        Some(fate)
    }

    /// Whether a stamp is continuous with the stream; a run of jumped stamps that agree with
    /// each other restarts the filter on them (the plant rebooted, or its clock was reset).
    fn stamp_ok(&mut self, time_s: f64) -> bool {
        let Some(newest) = self.newest_stamp_s else {
            return true;
        };
        let limit = self.config().max_time_jump_s;
        if (time_s - newest).abs() <= limit {
            self.jumped = None;
            return true;
        }
        self.counters.clock_jumps += 1;
        let agreeing = match self.jumped {
            Some((last, count)) if (time_s - last).abs() <= limit => count + 1,
            _ => 1,
        };
        self.jumped = Some((time_s, agreeing));
        if agreeing >= JUMPS_TO_RESTART {
            self.restart();
            return true;
        }
        false
    }

    /// The commands sent at `time_s` (plant time), in effect until the next.
    pub fn on_command(&mut self, time_s: f64, controls: &[f32]) {
        self.ekf.on_command(time_s, controls);
    }

    /// The filter's water current `[north, east]` (m/s), once started.
    pub fn current_estimate(&self) -> Option<[f64; 2]> {
        self.ekf
            .latest()
            .map(|belief| [belief.x[ekf::CURRENT], belief.x[ekf::CURRENT + 1]])
    }

    /// Stream health at `time_s`.
    pub fn health(&self, time_s: f64) -> Health {
        self.health.at(time_s, self.config())
    }

    /// The state at the control instant `time_s`: the exact full state stamped with it, else
    /// the filter's prediction to it.
    pub fn estimate(&self, time_s: f64) -> Option<StateSample> {
        let time_usec = time_usec_from_s(time_s);
        if let Some(full) = self.full_state.filter(|s| s.time_usec == time_usec) {
            return Some(full);
        }
        let mut belief = *self.ekf.latest()?;
        self.ekf.predict(&mut belief, time_s, false);
        Some(sample_of(&belief, time_usec))
    }

    /// The state at the control instant `time_s` and `lead_s` beyond it (what the controller
    /// acts on). Control instants only move forward, so the prediction continues from the last
    /// instant's while no measurement came in between (the same figures as [`Self::estimate`]
    /// to rounding, at a fraction of the cost).
    pub fn estimates(&mut self, time_s: f64, lead_s: f64) -> Option<(StateSample, StateSample)> {
        let time_usec = time_usec_from_s(time_s);
        if let Some(full) = self.full_state.filter(|s| s.time_usec == time_usec) {
            if lead_s == 0.0 {
                return Some((full, full));
            }
        }
        let revision = self.ekf.revision();
        let mut belief = match self.predicted {
            Some((kept, belief)) if kept == revision && belief.time_s <= time_s => belief,
            _ => *self.ekf.latest()?,
        };
        self.ekf.predict(&mut belief, time_s, false);
        self.predicted = Some((revision, belief));
        let now = match self.full_state.filter(|s| s.time_usec == time_usec) {
            Some(full) => full,
            None => sample_of(&belief, time_usec),
        };
        let ahead_s = time_s + lead_s;
        self.ekf.predict(&mut belief, ahead_s, false);
        Some((now, sample_of(&belief, time_usec_from_s(ahead_s))))
    }
}

/// A belief as a state sample (NED velocity from the body velocity).
fn sample_of(belief: &ekf::Posterior, time_usec: u64) -> StateSample {
    {
        let x = &belief.x;
        let (sin, cos) = x[2].sin_cos();
        StateSample {
            time_usec,
            north_m: x[0],
            east_m: x[1],
            yaw_rad: crate::maths::wrap_angle_rad(x[2]),
            north_velocity_m_s: cos * x[3] - sin * x[4],
            east_velocity_m_s: sin * x[3] + cos * x[4],
            yaw_rate_rad_s: x[5],
        }
    }
}

#[cfg(test)]
mod tests;
