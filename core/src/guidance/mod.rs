//! Guidance: missions turned into a time-parameterised reference `eta_d(t)` with analytic
//! `eta_d_dot` and `eta_d_ddot` (eqs. (53)-(55) for the paper's circle). Heading follows the path
//! and is continuous (unwrapped); the controller wraps the heading error.

pub mod join;
pub mod profile;

use std::f64::consts::{FRAC_PI_2, PI, TAU};

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::maths::SinCosGrid;
use crate::validation;
use profile::{Progress, TrapezoidProfile};

/// Desired pose, velocity and acceleration in NED: `[x m, y m, psi rad]` and derivatives.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reference {
    pub eta: Vector3<f64>,
    pub eta_dot: Vector3<f64>,
    pub eta_ddot: Vector3<f64>,
}

impl Reference {
    /// Standing still at a pose.
    pub fn hold(eta: Vector3<f64>) -> Self {
        Reference {
            eta,
            eta_dot: Vector3::zeros(),
            eta_ddot: Vector3::zeros(),
        }
    }
}

/// Turning direction seen from above (NED: clockwise is north -> east).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Direction {
    Clockwise,
    CounterClockwise,
}

impl Direction {
    fn sign(self) -> f64 {
        match self {
            Direction::Clockwise => 1.0,
            Direction::CounterClockwise => -1.0,
        }
    }
}

/// One mission item, in local NED metres.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum MissionItem {
    /// Go to a point at the current speed.
    Waypoint { north_m: f64, east_m: f64 },
    /// Circle around a centre: `turns` laps (fractions allowed), starting at `start_phase_deg`
    /// (the angle of the start point seen from the centre, clockwise from north).
    Circle {
        center_m: [f64; 2],
        radius_m: f64,
        direction: Direction,
        #[serde(default)]
        start_phase_deg: Option<f64>,
        turns: f64,
    },
    /// Change the commanded speed for the items that follow.
    ChangeSpeed { speed_m_s: f64 },
}

impl MissionItem {
    /// Checks the item; the message names the field (prefixed with `key`) and its value.
    pub fn validate(&self, key: &str) -> Result<(), String> {
        let finite = |field: &str, value: f64| -> Result<(), String> {
            validation::finite(&format!("{key}.{field}"), value)?;
            Ok(())
        };
        let positive = |field: &str, value: f64| -> Result<(), String> {
            validation::positive(&format!("{key}.{field}"), value)?;
            Ok(())
        };
        match self {
            MissionItem::Waypoint { north_m, east_m } => {
                finite("north_m", *north_m)?;
                finite("east_m", *east_m)
            }
            MissionItem::Circle {
                center_m,
                radius_m,
                start_phase_deg,
                turns,
                ..
            } => {
                finite("center_m[0]", center_m[0])?;
                finite("center_m[1]", center_m[1])?;
                positive("radius_m", *radius_m)?;
                positive("turns", *turns)?;
                if let Some(phase) = start_phase_deg {
                    finite("start_phase_deg", *phase)?;
                }
                Ok(())
            }
            MissionItem::ChangeSpeed { speed_m_s } => positive("speed_m_s", *speed_m_s),
        }
    }
}

/// Limits and options for turning a mission into a trajectory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GuidanceConfig {
    /// Speed until a ChangeSpeed item says otherwise.
    pub speed_m_s: f64,
    pub acceleration_m_s2: f64,
    /// Yaw rate and yaw acceleration of turns in place.
    pub yaw_rate_rad_s: f64,
    pub yaw_acceleration_rad_s2: f64,
    /// Start the first item already at speed (the paper's circle does: `eta_d_dot(0) != 0`).
    pub start_at_speed: bool,
    /// Go from wherever the vehicle is onto the start of the first item.
    pub transit: bool,
    /// Duration of the join of the scenario's own start (0 = off, the paper's). A mission
    /// started from the ground ([`Trajectory::build_from_motion`]) always joins, over at least
    /// this and as long as the acceleration and yaw limits need.
    pub join_time_s: f64,
}

impl Default for GuidanceConfig {
    fn default() -> Self {
        GuidanceConfig {
            speed_m_s: 1.0,
            acceleration_m_s2: 0.1,
            yaw_rate_rad_s: 0.3,
            yaw_acceleration_rad_s2: 0.2,
            start_at_speed: false,
            transit: true,
            join_time_s: 20.0,
        }
    }
}

impl GuidanceConfig {
    pub fn validate(&self, key: &str) -> Result<(), String> {
        for (field, value) in [
            ("speed_m_s", self.speed_m_s),
            ("acceleration_m_s2", self.acceleration_m_s2),
            ("yaw_rate_rad_s", self.yaw_rate_rad_s),
            ("yaw_acceleration_rad_s2", self.yaw_acceleration_rad_s2),
        ] {
            validation::positive(&format!("{key}.{field}"), value)?;
        }
        validation::non_negative(&format!("{key}.join_time_s"), self.join_time_s)?;
        Ok(())
    }
}

/// The geometry one segment moves along.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Primitive {
    /// Straight line from `start` along the unit `direction`, heading fixed.
    Line {
        start: [f64; 2],
        direction: [f64; 2],
        heading_rad: f64,
    },
    /// Arc of a circle; progress is arc length.
    Arc {
        center: [f64; 2],
        radius_m: f64,
        start_phase_rad: f64,
        direction_sign: f64,
        heading_offset_rad: f64,
    },
    /// Turn in place; progress is the signed heading change's magnitude.
    Turn {
        position: [f64; 2],
        start_heading_rad: f64,
        turn_sign: f64,
    },
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Segment {
    start_time_s: f64,
    /// `start_time_s` plus the profile's duration, kept: sampling compares with it twice a step.
    end_time_s: f64,
    primitive: Primitive,
    profile: TrapezoidProfile,
    /// Index of the mission item this segment flies; `None` for the transit.
    mission_index: Option<usize>,
}

impl Segment {
    fn new(
        start_time_s: f64,
        primitive: Primitive,
        profile: TrapezoidProfile,
        mission_index: Option<usize>,
    ) -> Self {
        Segment {
            start_time_s,
            end_time_s: start_time_s + profile.duration_s(),
            primitive,
            profile,
            mission_index,
        }
    }

    #[inline]
    fn end_time_s(&self) -> f64 {
        self.end_time_s
    }

    #[inline(always)]
    fn sample(&self, time_s: f64, phase_sin_cos: &mut SinCosGrid) -> Reference {
        let progress = self.profile.sample(time_s - self.start_time_s);
        self.primitive.evaluate(&progress, phase_sin_cos)
    }
}

impl Primitive {
    /// The reference at progress `p`; an arc takes `(sin, cos)` of its phase from
    /// `phase_sin_cos`.
    #[inline(always)]
    fn evaluate(&self, p: &Progress, phase_sin_cos: &mut SinCosGrid) -> Reference {
        match *self {
            Primitive::Line {
                start,
                direction,
                heading_rad,
            } => line_reference(start, direction, heading_rad, p),
            Primitive::Arc {
                center,
                radius_m,
                start_phase_rad,
                direction_sign,
                heading_offset_rad,
            } => {
                // Phase theta of the point seen from the centre, clockwise from north.
                let theta = start_phase_rad + direction_sign * p.position / radius_m;
                let theta_dot = direction_sign * p.rate / radius_m;
                let theta_ddot = direction_sign * p.acceleration / radius_m;
                let (sin, cos) = phase_sin_cos.sin_cos(theta);
                let phase = ArcPhase {
                    theta,
                    theta_dot,
                    theta_ddot,
                    sin,
                    cos,
                };
                arc_reference(center, radius_m, heading_offset_rad, &phase)
            }
            Primitive::Turn {
                position,
                start_heading_rad,
                turn_sign,
            } => turn_reference(position, start_heading_rad, turn_sign, p),
        }
    }
}

/// Along a line from `start` in the unit `direction`, heading fixed.
#[inline(always)]
fn line_reference(
    start: [f64; 2],
    direction: [f64; 2],
    heading_rad: f64,
    p: &Progress,
) -> Reference {
    Reference {
        eta: Vector3::new(
            start[0] + direction[0] * p.position,
            start[1] + direction[1] * p.position,
            heading_rad,
        ),
        eta_dot: Vector3::new(direction[0] * p.rate, direction[1] * p.rate, 0.0),
        eta_ddot: Vector3::new(
            direction[0] * p.acceleration,
            direction[1] * p.acceleration,
            0.0,
        ),
    }
}

/// The phase angle of a point on an arc with its two time derivatives, and its `(sin, cos)`.
#[derive(Clone, Copy)]
struct ArcPhase {
    theta: f64,
    theta_dot: f64,
    theta_ddot: f64,
    sin: f64,
    cos: f64,
}

/// On the circle of `radius_m` around `center` at `phase`, heading the phase plus
/// `heading_offset_rad` (the derivatives of `center + r (cos theta, sin theta)`).
#[inline(always)]
fn arc_reference(
    center: [f64; 2],
    radius_m: f64,
    heading_offset_rad: f64,
    phase: &ArcPhase,
) -> Reference {
    let ArcPhase {
        theta,
        theta_dot,
        theta_ddot,
        sin,
        cos,
    } = *phase;
    Reference {
        eta: Vector3::new(
            center[0] + radius_m * cos,
            center[1] + radius_m * sin,
            theta + heading_offset_rad,
        ),
        eta_dot: Vector3::new(
            -radius_m * theta_dot * sin,
            radius_m * theta_dot * cos,
            theta_dot,
        ),
        eta_ddot: Vector3::new(
            -radius_m * (theta_ddot * sin + theta_dot * theta_dot * cos),
            radius_m * (theta_ddot * cos - theta_dot * theta_dot * sin),
            theta_ddot,
        ),
    }
}

/// Turning in place at `position` from `start_heading_rad` in the sense `turn_sign`.
#[inline(always)]
fn turn_reference(
    position: [f64; 2],
    start_heading_rad: f64,
    turn_sign: f64,
    p: &Progress,
) -> Reference {
    Reference {
        eta: Vector3::new(
            position[0],
            position[1],
            start_heading_rad + turn_sign * p.position,
        ),
        eta_dot: Vector3::new(0.0, 0.0, turn_sign * p.rate),
        eta_ddot: Vector3::new(0.0, 0.0, turn_sign * p.acceleration),
    }
}

/// A flyable trajectory: segments back to back in time, then a hold at the last pose.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    segments: Vec<Segment>,
    start_time_s: f64,
    final_pose: Vector3<f64>,
    /// The join from the vehicle's motion onto the path ([`Trajectory::build_from_motion`]).
    join: Option<join::Join>,
}

/// Where the trajectory is at one instant: the reference, and which mission item it flies.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GuidanceSample {
    pub reference: Reference,
    /// The mission item being flown (`None` during the transit or after the end).
    pub mission_index: Option<usize>,
    pub finished: bool,
}

/// Returns `heading` shifted by whole turns to lie within pi of `near`, so heading stays continuous.
fn unwrap_near(heading_rad: f64, near_rad: f64) -> f64 {
    near_rad + sf_wrap(heading_rad - near_rad)
}

fn sf_wrap(angle_rad: f64) -> f64 {
    crate::maths::wrap_angle_rad(angle_rad)
}

struct Builder<'a> {
    config: &'a GuidanceConfig,
    segments: Vec<Segment>,
    time_s: f64,
    position: [f64; 2],
    heading_rad: f64,
    /// Speed at the end of the last segment (non-zero only when starting at speed).
    rate: f64,
    /// Cruise speed of the next segments (the configured one until a speed change item).
    speed_m_s: f64,
}

impl Builder<'_> {
    fn push(&mut self, primitive: Primitive, profile: TrapezoidProfile, index: Option<usize>) {
        let segment = Segment::new(self.time_s, primitive, profile, index);
        let end = segment.sample(segment.end_time_s(), &mut SinCosGrid::new());
        self.time_s = segment.end_time_s();
        self.position = [end.eta[0], end.eta[1]];
        self.heading_rad = end.eta[2];
        self.rate = profile.end_rate();
        self.segments.push(segment);
    }

    fn turn_to(&mut self, heading_rad: f64, index: Option<usize>) {
        let target = unwrap_near(heading_rad, self.heading_rad);
        let change = target - self.heading_rad;
        if change.abs() < 1e-9 {
            return;
        }
        let profile = TrapezoidProfile::new(
            change.abs(),
            self.config.yaw_rate_rad_s,
            self.config.yaw_acceleration_rad_s2,
            0.0,
            0.0,
        );
        let primitive = Primitive::Turn {
            position: self.position,
            start_heading_rad: self.heading_rad,
            turn_sign: change.signum(),
        };
        self.push(primitive, profile, index);
    }

    /// Appends the segments of mission item `index`; a speed change applies to the items after.
    fn fly_item(&mut self, item: &MissionItem, index: usize) {
        match item {
            MissionItem::ChangeSpeed { speed_m_s } => self.speed_m_s = *speed_m_s,
            MissionItem::Waypoint { north_m, east_m } => {
                self.line_to([*north_m, *east_m], self.speed_m_s, 0.0, Some(index));
            }
            MissionItem::Circle {
                center_m,
                radius_m,
                direction,
                start_phase_deg,
                turns,
            } => {
                let phase = Trajectory::circle_phase(center_m, start_phase_deg, self.position);
                let start = Trajectory::circle_point(center_m, *radius_m, phase);
                let offset = direction.sign() * FRAC_PI_2;
                if self.rate == 0.0 {
                    // Come to the start point (a no-op when already there) and face along
                    // the circle.
                    self.line_to(start, self.speed_m_s, 0.0, Some(index));
                    self.turn_to(phase + offset, Some(index));
                }
                let heading0 = unwrap_near(phase + offset, self.heading_rad);
                let length = turns * TAU * radius_m;
                let profile = TrapezoidProfile::new(
                    length,
                    self.speed_m_s,
                    self.config.acceleration_m_s2,
                    self.rate,
                    0.0,
                );
                let primitive = Primitive::Arc {
                    center: *center_m,
                    radius_m: *radius_m,
                    start_phase_rad: heading0 - offset,
                    direction_sign: direction.sign(),
                    heading_offset_rad: offset,
                };
                self.push(primitive, profile, Some(index));
            }
        }
    }

    /// The trajectory built so far, holding the last pose after its end.
    fn into_trajectory(self, start_time_s: f64) -> Trajectory {
        let final_pose = Vector3::new(self.position[0], self.position[1], self.heading_rad);
        Trajectory {
            segments: self.segments,
            start_time_s,
            final_pose,
            join: None,
        }
    }

    /// Straight line to `target`, turning to face it first when stopped.
    fn line_to(&mut self, target: [f64; 2], speed: f64, end_rate: f64, index: Option<usize>) {
        let delta = [target[0] - self.position[0], target[1] - self.position[1]];
        let length = delta[0].hypot(delta[1]);
        if length < 1e-6 {
            return;
        }
        let direction = [delta[0] / length, delta[1] / length];
        let heading = delta[1].atan2(delta[0]);
        if self.rate == 0.0 {
            self.turn_to(heading, index);
        }
        let heading_rad = unwrap_near(heading, self.heading_rad);
        let profile = TrapezoidProfile::new(
            length,
            speed,
            self.config.acceleration_m_s2,
            self.rate,
            end_rate,
        );
        let primitive = Primitive::Line {
            start: self.position,
            direction,
            heading_rad,
        };
        self.push(primitive, profile, index);
    }
}

/// How close to the first item's start the vehicle must be to enter it directly, the join
/// taking up the rest of the offset; from farther it transits (turn, line, turn) first.
pub const JOIN_CAPTURE_M: f64 = 5.0;
/// Below this speed along the path a start is flown from rest (turn in place first).
pub const MOTION_MIN_SPEED_M_S: f64 = 0.05;

/// The vehicle when a mission (re)starts: its NED pose `[x m, y m, psi rad]` and the rate of it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Motion {
    pub eta_ned: Vector3<f64>,
    pub eta_dot_ned: Vector3<f64>,
}

impl Trajectory {
    /// Builds the trajectory of `items`, starting at `start_time_s`. With `transit_from`, it
    /// first goes from that pose (turn, line, turn) to the start of the first item; without it
    /// the first item starts where it starts (the paper scenario).
    pub fn build(
        items: &[MissionItem],
        config: &GuidanceConfig,
        start_time_s: f64,
        transit_from: Option<Vector3<f64>>,
    ) -> Trajectory {
        let mut builder = Self::builder_at_start(items, config, start_time_s, transit_from);
        for (index, item) in items.iter().enumerate() {
            builder.fly_item(item, index);
        }
        builder.into_trajectory(start_time_s)
    }

    /// The trajectory of `items` for a vehicle in `motion` at `start_time_s` (a mission started
    /// or restarted from the ground), joined from that motion: the reference starts at the
    /// vehicle's pose and velocity and blends onto the path (see [`join::Join`]) within the
    /// acceleration and yaw limits of `config` (and over at least `config.join_time_s`).
    ///
    /// The path itself starts at the vehicle's speed along it (never backwards: a vehicle
    /// moving the wrong way is turned round by the join, not by a reversed path). Within
    /// [`JOIN_CAPTURE_M`] of the first item's start it is that item, entered there; from
    /// farther, a transit line to it first. Below [`MOTION_MIN_SPEED_M_S`] the path starts
    /// from rest at the vehicle's heading and turns in place where it must.
    pub fn build_from_motion(
        items: &[MissionItem],
        config: &GuidanceConfig,
        start_time_s: f64,
        motion: &Motion,
    ) -> Trajectory {
        let mut builder = Self::builder_from_motion(items, config, start_time_s, motion);
        for (index, item) in items.iter().enumerate() {
            builder.fly_item(item, index);
        }
        let mut trajectory = builder.into_trajectory(start_time_s);
        let target = trajectory.sample(start_time_s).reference;
        let limits = join::JoinLimits {
            acceleration_m_s2: config.acceleration_m_s2,
            yaw_rate_rad_s: config.yaw_rate_rad_s,
            yaw_acceleration_rad_s2: config.yaw_acceleration_rad_s2,
        };
        trajectory.join = Some(join::Join::within_limits(
            start_time_s,
            config.join_time_s,
            &limits,
            &motion.eta_ned,
            &motion.eta_dot_ned,
            &target,
        ));
        trajectory
    }

    /// Where the path of [`Trajectory::build_from_motion`] starts: at the first item's start
    /// when it is near, else at the vehicle with a transit line to it; at the vehicle's speed
    /// along the first leg.
    fn builder_from_motion<'a>(
        items: &[MissionItem],
        config: &'a GuidanceConfig,
        start_time_s: f64,
        motion: &Motion,
    ) -> Builder<'a> {
        let pose = motion.eta_ned;
        let here = [pose[0], pose[1]];
        let mut builder = Builder {
            config,
            segments: Vec::new(),
            time_s: start_time_s,
            position: here,
            heading_rad: pose[2],
            rate: 0.0,
            speed_m_s: config.speed_m_s,
        };
        let Some((start, heading)) = Self::item_start(items, Some(here)) else {
            return builder;
        };
        let offset = [start[0] - here[0], start[1] - here[1]];
        let distance = offset[0].hypot(offset[1]);
        let leg_heading = if distance <= JOIN_CAPTURE_M {
            builder.position = start;
            heading.unwrap_or(pose[2])
        } else {
            offset[1].atan2(offset[0])
        };
        let (sin, cos) = leg_heading.sin_cos();
        let along = motion.eta_dot_ned[0] * cos + motion.eta_dot_ned[1] * sin;
        if along > MOTION_MIN_SPEED_M_S {
            builder.rate = along;
            builder.heading_rad = unwrap_near(leg_heading, pose[2]);
        }
        if distance > JOIN_CAPTURE_M {
            builder.line_to(start, config.speed_m_s, 0.0, None);
            if let Some(heading) = heading {
                builder.turn_to(heading, None);
            }
        }
        builder
    }

    /// The builder where the mission starts: at the transit pose, transiting to the first item
    /// from rest; without a transit pose, at the first item (at cruise speed when
    /// `config.start_at_speed`).
    fn builder_at_start<'a>(
        items: &[MissionItem],
        config: &'a GuidanceConfig,
        start_time_s: f64,
        transit_from: Option<Vector3<f64>>,
    ) -> Builder<'a> {
        let speed = config.speed_m_s;
        let (position, heading) = match transit_from {
            Some(pose) => ([pose[0], pose[1]], pose[2]),
            None => Self::item_start(items, None)
                .map(|(start, heading)| (start, heading.unwrap_or(0.0)))
                .unwrap_or(([0.0, 0.0], 0.0)),
        };
        let mut builder = Builder {
            config,
            segments: Vec::new(),
            time_s: start_time_s,
            position,
            heading_rad: heading,
            rate: 0.0,
            speed_m_s: config.speed_m_s,
        };
        if transit_from.is_some() {
            if let Some((start, start_heading)) = Self::item_start(items, Some(position)) {
                builder.line_to(start, speed, 0.0, None);
                if let Some(start_heading) = start_heading {
                    builder.turn_to(start_heading, None);
                }
            }
        } else if config.start_at_speed {
            builder.rate = speed;
        }
        builder
    }

    /// A trajectory that only holds a pose.
    pub fn hold(pose: Vector3<f64>, start_time_s: f64) -> Trajectory {
        Trajectory {
            segments: Vec::new(),
            start_time_s,
            final_pose: pose,
            join: None,
        }
    }

    fn circle_phase(center: &[f64; 2], start_phase_deg: &Option<f64>, from: [f64; 2]) -> f64 {
        match start_phase_deg {
            Some(degrees) => degrees.to_radians(),
            // Enter the circle at the point nearest to where we are.
            None => (from[1] - center[1]).atan2(from[0] - center[0]),
        }
    }

    fn circle_point(center: &[f64; 2], radius_m: f64, phase_rad: f64) -> [f64; 2] {
        [
            center[0] + radius_m * phase_rad.cos(),
            center[1] + radius_m * phase_rad.sin(),
        ]
    }

    /// Start point and heading of the first item that moves (no heading when the path's first
    /// direction is not known yet: a lone waypoint, or one before a circle).
    /// With `from`, a circle without a start phase is entered at its point nearest to `from`.
    fn item_start(
        items: &[MissionItem],
        from: Option<[f64; 2]>,
    ) -> Option<([f64; 2], Option<f64>)> {
        let mut previous: Option<[f64; 2]> = None;
        for item in items {
            match item {
                MissionItem::ChangeSpeed { .. } => {}
                MissionItem::Waypoint { north_m, east_m } => match previous {
                    None => previous = Some([*north_m, *east_m]),
                    Some(first) => {
                        let heading = (east_m - first[1]).atan2(north_m - first[0]);
                        return Some((first, Some(heading)));
                    }
                },
                MissionItem::Circle {
                    center_m,
                    radius_m,
                    direction,
                    start_phase_deg,
                    ..
                } => {
                    if let Some(first) = previous {
                        return Some((first, None));
                    }
                    let phase = match from {
                        Some(from) => Self::circle_phase(center_m, start_phase_deg, from),
                        None => start_phase_deg.map(f64::to_radians).unwrap_or(PI),
                    };
                    let start = Self::circle_point(center_m, *radius_m, phase);
                    return Some((start, Some(phase + direction.sign() * FRAC_PI_2)));
                }
            }
        }
        previous.map(|first| (first, None))
    }

    pub fn start_time_s(&self) -> f64 {
        self.start_time_s
    }

    /// The pose the trajectory holds after its end (the last point of the mission).
    pub fn final_pose(&self) -> Vector3<f64> {
        self.final_pose
    }

    /// When the path and any join onto it are over.
    pub fn end_time_s(&self) -> f64 {
        let path_end_s = self.path_end_time_s();
        self.join
            .as_ref()
            .map_or(path_end_s, |join| path_end_s.max(join.end_time_s()))
    }

    #[inline]
    fn path_end_time_s(&self) -> f64 {
        self.segments
            .last()
            .map(Segment::end_time_s)
            .unwrap_or(self.start_time_s)
    }

    /// The join from the vehicle's motion this trajectory starts with, if any.
    pub fn join(&self) -> Option<&join::Join> {
        self.join.as_ref()
    }

    /// Whether the trajectory's own join is on at `time_s` (a pilot need not join again).
    pub fn joining_at(&self, time_s: f64) -> bool {
        self.join
            .as_ref()
            .is_some_and(|join| join.start_time_s() <= time_s && time_s < join.end_time_s())
    }

    /// The reference at `time_s`: before the start it waits at the start, after the end it holds
    /// the last pose. Binary search, no allocation.
    pub fn sample(&self, time_s: f64) -> GuidanceSample {
        self.sample_with(time_s, &mut SinCosGrid::new())
    }

    /// As `sample`, with a `SinCosGrid` kept by the caller from sample to sample, so that an
    /// arc's phase costs a `sin_cos` only when it enters a new grid cell (the same values as a
    /// fresh grid: the grid remembers, it does not accumulate).
    #[inline(always)]
    pub fn sample_with(&self, time_s: f64, phase_sin_cos: &mut SinCosGrid) -> GuidanceSample {
        let mut sample = self.path_sample(time_s, phase_sin_cos);
        if let Some(join) = &self.join {
            if time_s < join.end_time_s() {
                sample.reference = join.apply(time_s, &sample.reference);
                sample.finished = false;
            }
        }
        sample
    }

    /// The path alone at `time_s` (no join).
    #[inline(always)]
    fn path_sample(&self, time_s: f64, phase_sin_cos: &mut SinCosGrid) -> GuidanceSample {
        let finished = time_s >= self.path_end_time_s();
        if self.segments.is_empty() || finished {
            return GuidanceSample {
                reference: Reference::hold(self.final_pose),
                mission_index: None,
                finished: true,
            };
        }
        let index = self
            .segments
            .partition_point(|segment| segment.end_time_s() <= time_s)
            .min(self.segments.len() - 1);
        let segment = &self.segments[index];
        GuidanceSample {
            reference: segment.sample(time_s.max(segment.start_time_s), phase_sin_cos),
            mission_index: segment.mission_index,
            finished: false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper_circle() -> Trajectory {
        let items = [MissionItem::Circle {
            center_m: [0.0, 0.0],
            radius_m: 100.0,
            direction: Direction::CounterClockwise,
            start_phase_deg: Some(90.0),
            turns: 1.0,
        }];
        let config = GuidanceConfig {
            start_at_speed: true,
            transit: false,
            ..GuidanceConfig::default()
        };
        Trajectory::build(&items, &config, 0.0, None)
    }

    #[test]
    fn paper_circle_matches_eqs_53_to_55() {
        let trajectory = paper_circle();
        for t in [0.0, 1.0, 100.0, 333.3, 599.0] {
            let r = trajectory.sample(t).reference;
            let (sin, cos) = (0.01f64 * t).sin_cos();
            assert!((r.eta[0] - 100.0 * sin).abs() < 1e-9, "x at {t}");
            assert!((r.eta[1] - 100.0 * cos).abs() < 1e-9, "y at {t}");
            assert!(
                (r.eta[2] + 0.01 * t).abs() < 1e-9,
                "psi at {t}: {}",
                r.eta[2]
            );
            assert!((r.eta_dot[0] - cos).abs() < 1e-9);
            assert!((r.eta_dot[1] + sin).abs() < 1e-9);
            assert!((r.eta_ddot[0] + 0.01 * sin).abs() < 1e-9);
            assert!((r.eta_ddot[1] + 0.01 * cos).abs() < 1e-9);
            assert!((r.eta_dot[2] + 0.01).abs() < 1e-12);
        }
    }

    fn half_circle() -> [MissionItem; 2] {
        [
            MissionItem::ChangeSpeed { speed_m_s: 1.0 },
            MissionItem::Circle {
                center_m: [0.0, 0.0],
                radius_m: 100.0,
                direction: Direction::CounterClockwise,
                start_phase_deg: None,
                turns: 0.5,
            },
        ]
    }

    /// On the 100 m circle at phase 30 deg, heading along it (counter-clockwise: phase - 90
    /// deg), moving at `speed_m_s` with its heading turned by `turn_rad` and its velocity by
    /// `velocity_turn_rad`.
    fn on_circle(speed_m_s: f64, turn_rad: f64, velocity_turn_rad: f64) -> Motion {
        let phase = 30f64.to_radians();
        let along = phase - FRAC_PI_2;
        let course = along + velocity_turn_rad;
        Motion {
            eta_ned: Vector3::new(100.0 * phase.cos(), 100.0 * phase.sin(), along + turn_rad),
            eta_dot_ned: Vector3::new(speed_m_s * course.cos(), speed_m_s * course.sin(), 0.0),
        }
    }

    /// Speed along the path tangent at the reference's phase, and the reference's heading
    /// less the tangent's, over the first 120 s.
    fn along_and_heading_error(trajectory: &Trajectory, from_s: f64) -> Vec<(f64, f64)> {
        (0..1200)
            .map(|step| {
                let r = trajectory.sample(from_s + f64::from(step) * 0.1).reference;
                let tangent = r.eta[1].atan2(r.eta[0]) - FRAC_PI_2;
                let along = r.eta_dot[0] * tangent.cos() + r.eta_dot[1] * tangent.sin();
                (along, crate::maths::wrap_angle_rad(r.eta[2] - tangent))
            })
            .collect()
    }

    /// MISSION_START from any state: the reference starts at the vehicle's pose and velocity,
    /// never reverses along the path, turns the heading no further than the path needs, and
    /// asks for bounded acceleration.
    #[test]
    fn start_from_motion_joins_smoothly_from_any_state() {
        let config = GuidanceConfig::default();
        let cases = [
            ("at speed along", on_circle(0.85, 0.0, 0.0)),
            ("at rest", on_circle(0.0, 0.0, 0.0)),
            ("heading 90 deg off", on_circle(1.0, FRAC_PI_2, FRAC_PI_2)),
            ("reversed", on_circle(1.0, PI, PI)),
        ];
        for (name, motion) in cases {
            let trajectory = Trajectory::build_from_motion(&half_circle(), &config, 50.0, &motion);
            let start = trajectory.sample(50.0).reference;
            assert!((start.eta - motion.eta_ned).norm() < 1e-9, "{name}: pose");
            assert!(
                (start.eta_dot - motion.eta_dot_ned).norm() < 1e-9,
                "{name}: rate"
            );
            check_derivatives(&trajectory);
            let samples = along_and_heading_error(&trajectory, 50.0);
            let initial_along = samples[0].0;
            let mut peak_along = initial_along;
            for (step, (along, _)) in samples.iter().enumerate() {
                // Once it goes forward, it never goes back.
                assert!(
                    *along >= peak_along.min(0.0) - 1e-9,
                    "{name}: reversal at {step}"
                );
                peak_along = peak_along.max(*along);
            }
            // (Plus what the path turns while the join takes up the vehicle's yaw rate, 0 here,
            // against the circle's 0.01 rad/s, over the 20 s join: about 2 degrees.)
            let initial_turn = samples[0].1.abs();
            for (step, (_, heading_error)) in samples.iter().enumerate() {
                assert!(
                    heading_error.abs() <= initial_turn + 0.04,
                    "{name}: heading error {heading_error} at {step}"
                );
            }
            let (end_along, end_heading) = samples[samples.len() - 1];
            assert!(
                (end_along - 1.0).abs() < 1e-6 && end_heading.abs() < 1e-6,
                "{name}"
            );
            let h = 1e-3;
            let mut t = 50.0 + h;
            while t < 170.0 {
                let a = trajectory.sample(t).reference.eta_ddot;
                // The path's own acceleration (0.1 m/s^2 and 0.01 m/s^2 centripetal) plus the
                // join's, each within `acceleration_m_s2`.
                assert!(
                    a.xy().norm() <= 2.0 * config.acceleration_m_s2 + 0.02,
                    "{name} at {t}: {a}"
                );
                assert!(
                    a[2].abs() <= config.yaw_acceleration_rad_s2 + 1e-3,
                    "{name} at {t}: {a}"
                );
                t += 0.0731;
            }
        }
    }

    /// Moving along the circle: entered at the vehicle's speed (no braking); 10 m off it, a
    /// transit still starts from the vehicle's velocity.
    #[test]
    fn start_on_the_item_at_speed_keeps_the_speed() {
        let config = GuidanceConfig::default();
        let motion = on_circle(0.85, 0.0, 0.0);
        let moving = Trajectory::build_from_motion(&half_circle(), &config, 50.0, &motion);
        let speed = |t: &Trajectory, at: f64| {
            let r = t.sample(at).reference;
            r.eta_dot[0].hypot(r.eta_dot[1])
        };
        for step in 0..200 {
            let at = 50.0 + f64::from(step) * 0.1;
            assert!(speed(&moving, at) >= 0.85 - 1e-6, "slows at {at}");
        }
        let mut off = motion;
        off.eta_ned[0] *= 1.1;
        off.eta_ned[1] *= 1.1;
        let transit = Trajectory::build_from_motion(&half_circle(), &config, 50.0, &off);
        assert!((speed(&transit, 50.0) - 0.85).abs() < 1e-9);
        check_derivatives(&transit);
        let path = transit.sample(transit.end_time_s() - 1.0).reference.eta;
        assert!((path[0].hypot(path[1]) - 100.0).abs() < 1e-6);
    }

    /// Velocities and accelerations are the derivatives of the pose, and heading never jumps.
    fn check_derivatives(trajectory: &Trajectory) {
        let h = 1e-4;
        let mut t = trajectory.start_time_s() + 0.05;
        let mut previous_heading = trajectory.sample(t).reference.eta[2];
        while t < trajectory.end_time_s() + 5.0 {
            let before = trajectory.sample(t - h).reference;
            let after = trajectory.sample(t + h).reference;
            let here = trajectory.sample(t).reference;
            let numeric = (after.eta - before.eta) / (2.0 * h);
            assert!(
                (numeric - here.eta_dot).norm() < 1e-3,
                "eta_dot at {t}: {numeric} vs {}",
                here.eta_dot
            );
            assert!(
                (here.eta[2] - previous_heading).abs() < 0.05,
                "heading jump at {t}"
            );
            previous_heading = here.eta[2];
            t += 0.0531;
        }
    }

    #[test]
    fn waypoints_and_transit_are_smooth() {
        let items = [
            MissionItem::ChangeSpeed { speed_m_s: 0.8 },
            MissionItem::Waypoint {
                north_m: 10.0,
                east_m: 0.0,
            },
            MissionItem::Waypoint {
                north_m: 10.0,
                east_m: 10.0,
            },
            MissionItem::Waypoint {
                north_m: -5.0,
                east_m: -3.0,
            },
        ];
        let config = GuidanceConfig::default();
        let trajectory = Trajectory::build(&items, &config, 3.0, Some(Vector3::new(1.0, 2.0, 3.0)));
        check_derivatives(&trajectory);
        let end = trajectory.sample(trajectory.end_time_s() + 1.0);
        assert!(end.finished);
        assert!(
            (end.reference.eta[0] + 5.0).abs() < 1e-9 && (end.reference.eta[1] + 3.0).abs() < 1e-9
        );
    }

    #[test]
    fn transit_onto_a_circle_is_smooth() {
        let items = [MissionItem::Circle {
            center_m: [20.0, 0.0],
            radius_m: 10.0,
            direction: Direction::Clockwise,
            start_phase_deg: None,
            turns: 1.5,
        }];
        let trajectory = Trajectory::build(
            &items,
            &GuidanceConfig::default(),
            0.0,
            Some(Vector3::new(0.0, 0.0, -2.0)),
        );
        check_derivatives(&trajectory);
        let mid = trajectory.sample(trajectory.end_time_s() - 20.0);
        let radius = (mid.reference.eta[0] - 20.0).hypot(mid.reference.eta[1]);
        assert!((radius - 10.0).abs() < 1e-9);
        assert_eq!(mid.mission_index, Some(0));
    }
}
