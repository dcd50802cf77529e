//! The sensors (`[sensors]` of a scenario): what the plant tells the autopilot, and when.
//!
//! Two shapes of loop:
//!
//! - the ideal loop (no `attitude` and no `local_position` stream): one full state per control
//!   instant, exact but for the noise and sample loss of `[sensors.state]` (the paper's loop);
//! - streams: ATTITUDE and LOCAL_POSITION_NED (common.xml, as ArduSub sends them), and ODOMETRY
//!   (common.xml, as a visual or DVL odometry source sends it: MAV_FRAME_LOCAL_NED position, the
//!   attitude quaternion, body-frame (MAV_FRAME_BODY_FRD) velocities and yaw rate, `time_usec`),
//!   each on its own schedule (`rate_hz`, `phase_s`), stamped with its own sampling time,
//!   delivered `latency_s` (plus a uniform `jitter_s`) later, with its own Gaussian noise and
//!   sample loss. Jitter larger than the sampling period reorders the deliveries, as a real
//!   link may.
//!
//! Every stream draws from its own generator seeded from the environment's seed, so adding or
//! changing a stream never changes the disturbance, the current or another stream.

use std::collections::VecDeque;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::environment::NoiseConfig;
use crate::simulator::MeasuredState;
use auvpilot_core::maths::wrap_angle_rad;
use auvpilot_core::pilot::time_usec_from_s;

/// `[sensors]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct SensorsConfig {
    /// Noise and sample loss of the ideal loop's full state (what `[environment.noise]` used
    /// to say; that spelling is still read and lands here).
    pub state: NoiseConfig,
    /// ATTITUDE: heading and yaw rate.
    pub attitude: Option<StreamConfig>,
    /// LOCAL_POSITION_NED: NED position and velocity.
    pub local_position: Option<StreamConfig>,
    /// ODOMETRY: position, attitude, body velocities and yaw rate in one message.
    pub odometry: Option<StreamConfig>,
}

/// One message stream.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StreamConfig {
    pub rate_hz: f64,
    /// Time of the first sample.
    pub phase_s: f64,
    /// From sampling to arrival at the autopilot.
    pub latency_s: f64,
    /// A further delay drawn uniformly from [0, jitter_s] for each sample.
    pub jitter_s: f64,
    /// Probability that a sample is lost.
    pub loss_rate: f64,
    /// Standard deviations of the quantities the stream carries.
    pub position_m: f64,
    pub velocity_m_s: f64,
    pub heading_rad: f64,
    pub yaw_rate_rad_s: f64,
}

impl Default for StreamConfig {
    fn default() -> Self {
        StreamConfig {
            rate_hz: 10.0,
            phase_s: 0.0,
            latency_s: 0.0,
            jitter_s: 0.0,
            loss_rate: 0.0,
            position_m: 0.0,
            velocity_m_s: 0.0,
            heading_rad: 0.0,
            yaw_rate_rad_s: 0.0,
        }
    }
}

/// Which message a stream sends.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StreamKind {
    Attitude,
    LocalPosition,
    Odometry,
}

impl StreamKind {
    pub fn key(self) -> &'static str {
        match self {
            StreamKind::Attitude => "attitude",
            StreamKind::LocalPosition => "local_position",
            StreamKind::Odometry => "odometry",
        }
    }
}

impl StreamConfig {
    fn validate(&self, kind: StreamKind) -> Result<(), String> {
        let key = kind.key();
        let check = |name: &str, value: f64, ok: bool, rule: &str| {
            if value.is_finite() && ok {
                Ok(())
            } else {
                Err(format!("sensors.{key}.{name} = {value}: must be {rule}"))
            }
        };
        check("rate_hz", self.rate_hz, self.rate_hz > 0.0, "> 0")?;
        check("phase_s", self.phase_s, self.phase_s >= 0.0, ">= 0")?;
        check("latency_s", self.latency_s, self.latency_s >= 0.0, ">= 0")?;
        check("jitter_s", self.jitter_s, self.jitter_s >= 0.0, ">= 0")?;
        check(
            "loss_rate",
            self.loss_rate,
            (0.0..1.0).contains(&self.loss_rate),
            "in [0, 1)",
        )?;
        for (name, value) in [
            ("position_m", self.position_m),
            ("velocity_m_s", self.velocity_m_s),
            ("heading_rad", self.heading_rad),
            ("yaw_rate_rad_s", self.yaw_rate_rad_s),
        ] {
            check(name, value, value >= 0.0, ">= 0")?;
        }
        let carried: &[&str] = match kind {
            StreamKind::Attitude => &["heading_rad", "yaw_rate_rad_s"],
            StreamKind::LocalPosition => &["position_m", "velocity_m_s"],
            StreamKind::Odometry => &[
                "position_m",
                "velocity_m_s",
                "heading_rad",
                "yaw_rate_rad_s",
            ],
        };
        for (name, value) in [
            ("position_m", self.position_m),
            ("velocity_m_s", self.velocity_m_s),
            ("heading_rad", self.heading_rad),
            ("yaw_rate_rad_s", self.yaw_rate_rad_s),
        ] {
            if value != 0.0 && !carried.contains(&name) {
                return Err(format!(
                    "sensors.{key}.{name} = {value}: this stream does not carry that quantity"
                ));
            }
        }
        Ok(())
    }
}

impl SensorsConfig {
    /// Whether the loop is the ideal one (no message streams).
    pub fn is_ideal(&self) -> bool {
        self.attitude.is_none() && self.local_position.is_none() && self.odometry.is_none()
    }

    /// The configured streams, in a fixed order.
    pub fn streams(&self) -> impl Iterator<Item = (StreamKind, &StreamConfig)> {
        [
            (StreamKind::Attitude, self.attitude.as_ref()),
            (StreamKind::LocalPosition, self.local_position.as_ref()),
            (StreamKind::Odometry, self.odometry.as_ref()),
        ]
        .into_iter()
        .filter_map(|(kind, config)| config.map(|config| (kind, config)))
    }

    pub fn validate(&self) -> Result<(), String> {
        for (kind, config) in self.streams() {
            config.validate(kind)?;
        }
        if !self.is_ideal() && self.state != NoiseConfig::default() {
            return Err(
                "sensors.state (the ideal loop's noise and loss) is not used with message \
                 streams: give each stream's noise and loss_rate in its own table"
                    .to_string(),
            );
        }
        if self.attitude.is_some() != self.local_position.is_some() {
            return Err(
                "sensors: give both the attitude and the local_position stream, or neither \
                 (odometry alone carries heading and position)"
                    .to_string(),
            );
        }
        Ok(())
    }
}

/// One sample as its message carries it: the wire's types (f32 fields, a millisecond stamp),
/// so that every transport rounds alike. The edges put it into ATTITUDE or LOCAL_POSITION_NED.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StreamMessage {
    Attitude {
        time_boot_ms: u32,
        yaw_rad: f32,
        yaw_rate_rad_s: f32,
    },
    LocalPosition {
        time_boot_ms: u32,
        north_m: f32,
        east_m: f32,
        north_velocity_m_s: f32,
        east_velocity_m_s: f32,
    },
    /// ODOMETRY: stamped in microseconds, as the message is.
    Odometry {
        time_usec: u64,
        north_m: f32,
        east_m: f32,
        /// Attitude quaternion (w, x, y, z), heading only (the plant is planar).
        quaternion: [f32; 4],
        /// Body-frame (forward, right) velocity.
        surge_m_s: f32,
        sway_m_s: f32,
        yaw_rate_rad_s: f32,
    },
}

impl StreamMessage {
    pub fn time_boot_ms(&self) -> u32 {
        match self {
            StreamMessage::Attitude { time_boot_ms, .. }
            | StreamMessage::LocalPosition { time_boot_ms, .. } => *time_boot_ms,
            StreamMessage::Odometry { time_usec, .. } => (*time_usec / 1000) as u32,
        }
    }
}

/// A message on its way to the autopilot.
#[derive(Debug, Clone, PartialEq)]
pub struct Delivery {
    /// Simulation time at which it arrives.
    pub deliver_at_s: f64,
    pub message: StreamMessage,
}

#[derive(Debug, Clone)]
struct Stream {
    kind: StreamKind,
    config: StreamConfig,
    rng: ChaCha8Rng,
    samples: u64,
    next_sample_s: f64,
}

/// The streams of a run: sampled from the truth, queued, delivered.
#[derive(Debug, Clone)]
pub struct SensorStreams {
    streams: Vec<Stream>,
    /// In order of delivery time (ties in order of sampling).
    queue: VecDeque<Delivery>,
    lost: u64,
}

/// Tolerance of the schedule against the rounding of step times.
const SCHEDULE_EPSILON_S: f64 = 1e-9;

impl SensorStreams {
    pub fn new(config: &SensorsConfig, seed: u64) -> Self {
        let streams = config
            .streams()
            .enumerate()
            .map(|(index, (kind, config))| Stream {
                kind,
                config: *config,
                // One generator per stream, apart from the environment's.
                rng: ChaCha8Rng::seed_from_u64(
                    seed ^ (0x5EED_0000_0000_0000 + 0x1_0000 * (index as u64 + 1)),
                ),
                samples: 0,
                next_sample_s: config.phase_s,
            })
            .collect();
        SensorStreams {
            streams,
            queue: VecDeque::with_capacity(64),
            lost: 0,
        }
    }

    /// Samples lost on purpose so far.
    pub fn lost(&self) -> u64 {
        self.lost
    }

    /// The earliest time a stream samples next.
    pub fn next_sample_s(&self) -> f64 {
        self.streams
            .iter()
            .map(|stream| stream.next_sample_s)
            .fold(f64::INFINITY, f64::min)
    }

    /// Samples every stream due at `time_s` from `truth` (the exact state at that time).
    pub fn sample(&mut self, time_s: f64, truth: &MeasuredState) {
        for index in 0..self.streams.len() {
            let stream = &mut self.streams[index];
            if time_s + SCHEDULE_EPSILON_S < stream.next_sample_s {
                continue;
            }
            stream.samples += 1;
            stream.next_sample_s =
                stream.config.phase_s + stream.samples as f64 / stream.config.rate_hz;
            let config = stream.config;
            let lost = config.loss_rate > 0.0 && stream.rng.gen::<f64>() < config.loss_rate;
            if lost {
                self.lost += 1;
                continue;
            }
            let message = measure(stream, time_s, truth);
            let jitter = if config.jitter_s > 0.0 {
                stream.rng.gen::<f64>() * config.jitter_s
            } else {
                0.0
            };
            self.enqueue(Delivery {
                deliver_at_s: time_s + config.latency_s + jitter,
                message,
            });
        }
    }

    fn enqueue(&mut self, delivery: Delivery) {
        // Behind every delivery due no later (stable: equal times keep their order).
        let at = self
            .queue
            .iter()
            .rposition(|queued| queued.deliver_at_s <= delivery.deliver_at_s)
            .map_or(0, |index| index + 1);
        self.queue.insert(at, delivery);
    }

    /// Hands every message due by `time_s` to `deliver`, in order of arrival.
    pub fn deliver_due(&mut self, time_s: f64, mut deliver: impl FnMut(&StreamMessage)) {
        while self
            .queue
            .front()
            .is_some_and(|front| front.deliver_at_s <= time_s + SCHEDULE_EPSILON_S)
        {
            if let Some(delivery) = self.queue.pop_front() {
                deliver(&delivery.message);
            }
        }
    }
}

fn gaussian(rng: &mut ChaCha8Rng, sigma: f64) -> f64 {
    if sigma > 0.0 {
        let sample: f64 = StandardNormal.sample(rng);
        sigma * sample
    } else {
        0.0
    }
}

/// The message of `stream` for the truth at `time_s`, with its noise, in the wire's types.
fn measure(stream: &mut Stream, time_s: f64, truth: &MeasuredState) -> StreamMessage {
    let config = stream.config;
    let rng = &mut stream.rng;
    // The sampling time as the wire stamps it: whole milliseconds.
    let time_boot_ms = (time_s * 1000.0).round() as u32;
    match stream.kind {
        StreamKind::Attitude => StreamMessage::Attitude {
            time_boot_ms,
            yaw_rad: wrap_angle_rad(truth.yaw_rad + gaussian(rng, config.heading_rad)) as f32,
            yaw_rate_rad_s: (truth.yaw_rate_rad_s + gaussian(rng, config.yaw_rate_rad_s)) as f32,
        },
        StreamKind::LocalPosition => {
            let north = truth.north_m + gaussian(rng, config.position_m);
            let east = truth.east_m + gaussian(rng, config.position_m);
            let north_velocity = truth.north_velocity_m_s + gaussian(rng, config.velocity_m_s);
            let east_velocity = truth.east_velocity_m_s + gaussian(rng, config.velocity_m_s);
            StreamMessage::LocalPosition {
                time_boot_ms,
                north_m: north as f32,
                east_m: east as f32,
                north_velocity_m_s: north_velocity as f32,
                east_velocity_m_s: east_velocity as f32,
            }
        }
        StreamKind::Odometry => {
            // The sampling time as ODOMETRY stamps it: whole microseconds.
            let time_usec = time_usec_from_s(time_s);
            let north = truth.north_m + gaussian(rng, config.position_m);
            let east = truth.east_m + gaussian(rng, config.position_m);
            let yaw = wrap_angle_rad(truth.yaw_rad + gaussian(rng, config.heading_rad));
            // NED velocity into the body frame of the true heading: u = R(psi)^T v_ned.
            let (sin, cos) = truth.yaw_rad.sin_cos();
            let (vn, ve) = (truth.north_velocity_m_s, truth.east_velocity_m_s);
            let surge = cos * vn + sin * ve + gaussian(rng, config.velocity_m_s);
            let sway = -sin * vn + cos * ve + gaussian(rng, config.velocity_m_s);
            let yaw_rate = truth.yaw_rate_rad_s + gaussian(rng, config.yaw_rate_rad_s);
            let (half_sin, half_cos) = (0.5 * yaw).sin_cos();
            StreamMessage::Odometry {
                time_usec,
                north_m: north as f32,
                east_m: east as f32,
                quaternion: [half_cos as f32, 0.0, 0.0, half_sin as f32],
                surge_m_s: surge as f32,
                sway_m_s: sway as f32,
                yaw_rate_rad_s: yaw_rate as f32,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn truth(time_s: f64) -> MeasuredState {
        MeasuredState {
            time_s,
            north_m: time_s,
            east_m: 0.0,
            yaw_rad: 0.1,
            north_velocity_m_s: 1.0,
            east_velocity_m_s: 0.0,
            yaw_rate_rad_s: 0.0,
        }
    }

    #[test]
    fn each_stream_on_its_own_schedule_and_stamp_with_latency() {
        let config = SensorsConfig {
            attitude: Some(StreamConfig {
                rate_hz: 10.0,
                latency_s: 0.1,
                ..Default::default()
            }),
            local_position: Some(StreamConfig {
                rate_hz: 3.0,
                phase_s: 0.05,
                latency_s: 0.1,
                ..Default::default()
            }),
            ..Default::default()
        };
        config.validate().unwrap();
        let mut streams = SensorStreams::new(&config, 1);
        let mut seen = Vec::new();
        for step in 0..=1000u32 {
            let time_s = f64::from(step) * 0.001;
            streams.sample(time_s, &truth(time_s));
            streams.deliver_due(time_s, |message| seen.push((step, *message)));
        }
        let attitude: Vec<(u32, u32)> = seen
            .iter()
            .filter_map(|(step, m)| match m {
                StreamMessage::Attitude { time_boot_ms, .. } => Some((*step, *time_boot_ms)),
                _ => None,
            })
            .collect();
        let position: Vec<(u32, u32)> = seen
            .iter()
            .filter_map(|(step, m)| match m {
                StreamMessage::LocalPosition { time_boot_ms, .. } => Some((*step, *time_boot_ms)),
                _ => None,
            })
            .collect();
        assert_eq!(attitude[..3], [(100, 0), (200, 100), (300, 200)]);
        assert_eq!(attitude.len(), 10);
        assert_eq!(position[..3], [(150, 50), (484, 384), (817, 717)]);
    }

    #[test]
    fn odometry_alone_carries_the_pose_and_body_velocity_in_microseconds() {
        let config = SensorsConfig {
            odometry: Some(StreamConfig {
                rate_hz: 20.0,
                latency_s: 0.05,
                ..Default::default()
            }),
            ..Default::default()
        };
        config.validate().unwrap();
        assert!(!config.is_ideal());
        let mut streams = SensorStreams::new(&config, 1);
        let mut seen = Vec::new();
        for step in 0..=200u32 {
            let time_s = f64::from(step) * 0.001;
            streams.sample(time_s, &truth(time_s));
            streams.deliver_due(time_s, |message| seen.push((step, *message)));
        }
        assert_eq!(seen.len(), 4);
        let (
            step,
            StreamMessage::Odometry {
                time_usec,
                north_m,
                quaternion,
                surge_m_s,
                sway_m_s,
                ..
            },
        ) = seen[1]
        else {
            panic!("{seen:?}")
        };
        assert_eq!((step, time_usec), (100, 50_000));
        assert_eq!(north_m, 0.05);
        // Heading 0.1 rad: q = (cos 0.05, 0, 0, sin 0.05); 1 m/s north seen from the body.
        assert_eq!(
            quaternion,
            [0.05f64.cos() as f32, 0.0, 0.0, 0.05f64.sin() as f32]
        );
        assert!((f64::from(surge_m_s) - 0.1f64.cos()).abs() < 1e-6);
        assert!((f64::from(sway_m_s) + 0.1f64.sin()).abs() < 1e-6);
    }

    #[test]
    fn a_stream_without_its_partner_or_with_foreign_noise_is_refused() {
        let lonely = SensorsConfig {
            attitude: Some(StreamConfig::default()),
            ..Default::default()
        };
        assert!(lonely.validate().unwrap_err().contains("both"));
        let foreign = SensorsConfig {
            attitude: Some(StreamConfig {
                position_m: 0.1,
                ..Default::default()
            }),
            local_position: Some(StreamConfig::default()),
            ..Default::default()
        };
        assert!(foreign
            .validate()
            .unwrap_err()
            .contains("sensors.attitude.position_m = 0.1"));
    }
}
