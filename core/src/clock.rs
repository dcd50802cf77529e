//! The injected monotonic clock.
//!
//! Vehicle-side logic runs on the time the state messages carry (docs/architecture.md, "Time"). The one
//! exception is the loss-of-state watchdog, since state time stops when the state stops; it
//! (and, later, the GCS link's protocol timers) reads the wall clock through [`Clock`], so that
//! tests can drive it with a [`ManualClock`] instead of sleeping.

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

/// The real monotonic clock (`std::time::Instant`), with its origin at creation.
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

/// A clock that moves only when told to. Clones share the same time, so a test can keep one
/// handle and give another to the code under test.
#[derive(Debug, Clone, Default)]
pub struct ManualClock {
    nanos: Arc<AtomicU64>,
}

impl ManualClock {
    pub fn new() -> Self {
        Self::default()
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
