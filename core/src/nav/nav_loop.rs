//! The service's navigation loop for a plant that sends standard state messages (ATTITUDE,
//! LOCAL_POSITION_NED, ODOMETRY) on their own schedules: the messages feed the [`Navigator`] and the
//! [`TimeMap`]; the controller runs at a fixed rate on the plant's time base, each control instant
//! scheduled on the service's clock through the map (so a plant run faster than real time gets
//! the same control rate in its own time).
//!
//! A plant that sends our AUV_STATE instead (the bundled simulator in lockstep) is answered state
//! by state as before; this loop then stays idle.
//!
//! In lockstep with streams (the bundled simulator's `[sensors]` over UDP) the plant says when
//! each control instant is: it sends the messages due by then and an AUV_LOCKSTEP_TICK carrying
//! the instant's plant time. The loop then schedules nothing itself ([`Schedule::Lockstep`]):
//! the messages go straight to the filter on their own stamps and [`NavLoop::tick`] hands out the
//! instant, exactly as the in-process SITL runner steps its navigator.

use std::time::Duration;

use crate::clock::MonoTime;
use crate::nav::{Fusion, Health, Navigator, TimeMap};
use crate::pilot::time_s_from_usec;
use crate::vehicle_link::{state_stream, Route};
use auvpilot_dialect::codec::MavMessage;

/// What the loop says about a control instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Instant {
    /// Plant time of the instant.
    pub time_s: f64,
    pub health: Health,
}

/// Who decides when the control instants are.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Schedule {
    /// No standard state message seen yet.
    Idle,
    /// The loop, at its fixed rate on the plant's time base mapped onto the service's clock.
    FixedRate,
    /// The plant, one AUV_LOCKSTEP_TICK per instant.
    Lockstep,
}

#[derive(Debug, Clone)]
pub struct NavLoop {
    pub navigator: Navigator,
    time_map: TimeMap,
    period_s: f64,
    /// Index of the next control instant on the plant's time base.
    next_index: Option<u64>,
    /// Health at the last instant (for events on change).
    last_health: Option<Health>,
    schedule: Schedule,
}

impl NavLoop {
    pub fn new(navigator: Navigator, control_rate_hz: f64) -> Self {
        let max_jump = navigator.config().max_time_jump_s;
        NavLoop {
            navigator,
            time_map: TimeMap::new(1.0, max_jump),
            period_s: 1.0 / control_rate_hz,
            next_index: None,
            last_health: None,
            schedule: Schedule::Idle,
        }
    }

    /// Whether standard state messages have been seen (the loop is in charge of control).
    pub fn is_active(&self) -> bool {
        self.schedule != Schedule::Idle
    }

    pub fn schedule(&self) -> Schedule {
        self.schedule
    }

    /// Lockstep: one message from the plant, fused on its own stamp (no time map: the plant's
    /// clock is the schedule). Returns `true` when the filter took it.
    pub fn on_lockstep_message(&mut self, message: &MavMessage) -> bool {
        self.schedule = Schedule::Lockstep;
        self.next_index = None;
        matches!(
            self.navigator.on_message(message),
            Some(Fusion::Fused | Fusion::OutOfSequence | Fusion::Reset | Fusion::Started)
        )
    }

    /// Lockstep: the plant is at the control instant `time_usec` (AUV_LOCKSTEP_TICK).
    pub fn tick(&mut self, time_usec: u64) -> Instant {
        self.schedule = Schedule::Lockstep;
        self.next_index = None;
        // The instant as the in-process runner sees it: whole microseconds, as the wire has it.
        let time_s = time_s_from_usec(time_usec);
        Instant {
            time_s,
            health: self.navigator.health(time_s),
        }
    }

    pub fn time_map(&self) -> &TimeMap {
        &self.time_map
    }

    /// One decoded frame from the plant, received at `now`. Returns `true` when it was a state
    /// message that the filter took.
    pub fn on_message(&mut self, message: &MavMessage, now: MonoTime) -> bool {
        let Some(stamp_s) = state_stream(message)
            .filter(|stream| stream.route == Route::Stream)
            .and_then(|stream| (stream.stamp_s)(message))
        else {
            return false;
        };
        if self.schedule == Schedule::Idle {
            self.schedule = Schedule::FixedRate;
        }
        let fate = self.navigator.on_message(message);
        let taken = matches!(
            fate,
            Some(Fusion::Fused | Fusion::OutOfSequence | Fusion::Reset | Fusion::Started)
        );
        if taken || matches!(fate, Some(Fusion::Waiting)) {
            let continuous = self.time_map.observe(stamp_s, seconds(now));
            if !continuous {
                self.next_index = None;
            }
        }
        taken
    }

    /// The plant's time now (the freshest stamp that can have arrived, plus the expected latency).
    pub fn plant_time(&self, now: MonoTime) -> Option<f64> {
        self.time_map
            .to_plant(seconds(now))
            .map(|t| t + self.navigator.config().latency_s)
    }

    /// When the next control instant is due on the service's clock.
    pub fn next_deadline(&self) -> Option<MonoTime> {
        let index = self.next_index?;
        let plant_s = index as f64 * self.period_s - self.navigator.config().latency_s;
        self.time_map
            .to_service(plant_s)
            .map(MonoTime::from_secs_f64)
    }

    /// The control instant due at `now`, if any (late ones are skipped, never bunched).
    pub fn due(&mut self, now: MonoTime) -> Option<Instant> {
        if self.schedule != Schedule::FixedRate || !self.navigator.ekf().is_started() {
            return None;
        }
        let plant_now = self.plant_time(now)?;
        let current = (plant_now / self.period_s).floor().max(0.0) as u64;
        let index = match self.next_index {
            None => {
                self.next_index = Some(current + 1);
                return None;
            }
            Some(index) if index > current => return None,
            Some(_) => current,
        };
        self.next_index = Some(index + 1);
        let time_s = index as f64 * self.period_s;
        Some(Instant {
            time_s,
            health: self.navigator.health(time_s),
        })
    }

    /// Records `health` and returns it when it changed from the last instant's.
    pub fn health_changed(&mut self, health: Health) -> Option<(Option<Health>, Health)> {
        let kind = |h: &Health| std::mem::discriminant(h);
        let previous = self.last_health;
        self.last_health = Some(health);
        match previous {
            Some(previous) if kind(&previous) == kind(&health) => None,
            _ => Some((previous, health)),
        }
    }

    /// Health at the last control instant.
    pub fn last_health(&self) -> Option<Health> {
        self.last_health
    }

    pub fn period(&self) -> Duration {
        Duration::from_secs_f64(self.period_s)
    }
}

fn seconds(time: MonoTime) -> f64 {
    time.since_origin().as_secs_f64()
}
