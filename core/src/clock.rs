//! The injected monotonic clock.
//!
//! Vehicle-side logic runs on the time the state messages carry (docs/architecture.md, "Time"
//! and "What runs when"). The timers that cannot run on it read the monotonic clock through
//! [`Clock`] ([`MonoTime`]), so that tests drive them with a [`ManualClock`] instead of
//! sleeping: the loss-of-state watchdog (state time stops when the state stops), the heartbeats,
//! the GCS link's protocol timers (telemetry, retries, peer expiry, the GCS-loss failsafe), the
//! ArduSub session's, and the navigation loop's control instants, which map the plant's time onto
//! this clock.
//!
//! The wall clock ([`WallClock`], Unix time) is a separate part: only what must carry calendar
//! time reads it (MAVLink 2 signing timestamps, tlog records). No timer runs on it, since it
//! can step (NTP, GPS, an operator setting the date) by any amount either way; a
//! [`ManualClock`] steps it on its own ([`ManualClock::step_wall`]) so that tests can show the
//! monotonic timers do not see the step.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// A point on a monotonic clock: the time elapsed since the clock's origin.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
pub struct MonoTime(Duration);

impl MonoTime {
    /// The clock's origin.
    pub const ZERO: MonoTime = MonoTime(Duration::ZERO);

    pub fn from_duration(since_origin: Duration) -> Self {
        MonoTime(since_origin)
    }

    pub fn from_secs_f64(seconds: f64) -> Self {
        MonoTime(Duration::from_secs_f64(seconds.max(0.0)))
    }

    pub fn since_origin(self) -> Duration {
        self.0
    }

    /// `self - earlier`, or zero when `earlier` is later.
    pub fn saturating_since(self, earlier: MonoTime) -> Duration {
        self.0.saturating_sub(earlier.0)
    }

    /// `self + duration`, saturating at the far future.
    pub fn saturating_add(self, duration: Duration) -> MonoTime {
        MonoTime(self.0.saturating_add(duration))
    }
}

impl std::ops::Add<Duration> for MonoTime {
    type Output = MonoTime;
    fn add(self, duration: Duration) -> MonoTime {
        self.saturating_add(duration)
    }
}

/// A monotonic clock.
pub trait Clock {
    fn now(&self) -> MonoTime;
}

/// Unix time, which may step either way.
pub trait WallClock {
    /// Microseconds since 1970-01-01 UTC (0 before it).
    fn unix_usec(&self) -> u64;
}

/// The real monotonic clock (`std::time::Instant`), with its origin at creation, and the
/// system's wall clock (`std::time::SystemTime`).
#[derive(Debug, Clone, Copy)]
pub struct SystemClock {
    origin: Instant,
}

impl SystemClock {
    pub fn new() -> Self {
        SystemClock {
            origin: Instant::now(),
        }
    }

    /// The `Instant` of a point on this clock (for runtime timers).
    pub fn instant(&self, time: MonoTime) -> Instant {
        self.origin + time.since_origin()
    }

    /// The point on this clock of an `Instant` (the origin, for one before it).
    pub fn time_of(&self, instant: Instant) -> MonoTime {
        MonoTime(instant.saturating_duration_since(self.origin))
    }
}

impl Default for SystemClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for SystemClock {
    fn now(&self) -> MonoTime {
        MonoTime(self.origin.elapsed())
    }
}

impl WallClock for SystemClock {
    fn unix_usec(&self) -> u64 {
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| u64::try_from(d.as_micros()).unwrap_or(u64::MAX))
    }
}

/// A clock that moves only when told to. Clones share the same time, so a test can keep one
/// handle and give another to the code under test. Its wall part moves with it and, on its
/// own, by [`ManualClock::step_wall`].
#[derive(Debug, Clone, Default)]
pub struct ManualClock {
    nanos: Arc<AtomicU64>,
    /// The wall clock at the origin, in Unix microseconds (stepped by `step_wall`).
    wall_origin_usec: Arc<AtomicU64>,
}

impl ManualClock {
    pub fn new() -> Self {
        Self::default()
    }

    /// A clock whose wall part reads `unix_usec` at the origin.
    pub fn with_wall(unix_usec: u64) -> Self {
        let clock = Self::default();
        clock.wall_origin_usec.store(unix_usec, Ordering::SeqCst);
        clock
    }

    /// Steps the wall clock by `offset_usec` (either way; not below 1970), leaving the
    /// monotonic time where it is.
    pub fn step_wall(&self, offset_usec: i64) {
        let _ = self
            .wall_origin_usec
            .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |origin| {
                Some(origin.saturating_add_signed(offset_usec))
            });
    }

    pub fn advance(&self, duration: Duration) {
        let nanos = u64::try_from(duration.as_nanos()).unwrap_or(u64::MAX);
        self.nanos.fetch_add(nanos, Ordering::SeqCst);
    }

    pub fn set(&self, time: MonoTime) {
        let nanos = u64::try_from(time.since_origin().as_nanos()).unwrap_or(u64::MAX);
        self.nanos.store(nanos, Ordering::SeqCst);
    }
}

impl Clock for ManualClock {
    fn now(&self) -> MonoTime {
        MonoTime(Duration::from_nanos(self.nanos.load(Ordering::SeqCst)))
    }
}

impl WallClock for ManualClock {
    fn unix_usec(&self) -> u64 {
        let since_origin = u64::try_from(self.now().since_origin().as_micros()).unwrap_or(u64::MAX);
        self.wall_origin_usec
            .load(Ordering::SeqCst)
            .saturating_add(since_origin)
    }
}

impl<C: Clock + ?Sized> Clock for &C {
    fn now(&self) -> MonoTime {
        (**self).now()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn manual_clock_moves_only_when_told_and_clones_share_time() {
        let clock = ManualClock::new();
        let handle = clock.clone();
        assert_eq!(clock.now(), MonoTime::ZERO);
        handle.advance(Duration::from_millis(250));
        assert_eq!(
            clock.now(),
            MonoTime::from_duration(Duration::from_millis(250))
        );
        handle.set(MonoTime::from_secs_f64(2.0));
        assert_eq!(clock.now().since_origin(), Duration::from_secs(2));
    }

    #[test]
    fn manual_wall_clock_moves_with_the_clock_and_steps_alone() {
        let clock = ManualClock::with_wall(1_000_000_000);
        clock.advance(Duration::from_millis(5));
        assert_eq!(clock.unix_usec(), 1_000_005_000);
        clock.step_wall(-3_600_000_000);
        assert_eq!(clock.unix_usec(), 5_000, "not below 1970");
        clock.step_wall(7_200_000_000);
        assert_eq!(clock.unix_usec(), 7_200_005_000);
        assert_eq!(clock.now().since_origin(), Duration::from_millis(5));
    }

    #[test]
    fn system_clock_is_monotonic() {
        let clock = SystemClock::new();
        let a = clock.now();
        let b = clock.now();
        assert!(b >= a);
        assert_eq!(b.saturating_since(a) + a.since_origin(), b.since_origin());
        assert_eq!(clock.time_of(clock.instant(b)), b);
        assert_eq!(
            a.saturating_since(b.saturating_add(Duration::from_secs(1))),
            Duration::ZERO
        );
    }
}
