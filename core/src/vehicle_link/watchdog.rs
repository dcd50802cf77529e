//! The loss-of-state watchdog: the one vehicle-side timer on the monotonic clock, since state
//! time stops when the state stops.

use std::time::Duration;

use crate::clock::MonoTime;

/// What the watchdog noticed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WatchdogEvent {
    /// No good state for `silent_for` (at least the timeout): the failsafe starts.
    Tripped { silent_for: Duration },
    /// Good state again after `outage` without: the failsafe ends.
    Cleared { outage: Duration },
}

/// Trips when no good state has arrived for longer than `timeout`, clears on the next one.
/// Armed from its creation: a service that never hears its plant is in failsafe too.
#[derive(Debug, Clone)]
pub struct Watchdog {
    timeout: Duration,
    last_state: MonoTime,
    tripped_at: Option<MonoTime>,
}

impl Watchdog {
    pub fn new(timeout: Duration, now: MonoTime) -> Self {
        Watchdog {
            timeout,
            last_state: now,
            tripped_at: None,
        }
    }

    pub fn timeout(&self) -> Duration {
        self.timeout
    }

    pub fn set_timeout(&mut self, timeout: Duration) {
        self.timeout = timeout;
    }

    /// A good state arrived at `now`.
    pub fn on_state(&mut self, now: MonoTime) -> Option<WatchdogEvent> {
        self.last_state = now;
        self.tripped_at
            .take()
            .map(|tripped_at| WatchdogEvent::Cleared {
                outage: now.saturating_since(tripped_at) + self.timeout,
            })
    }

    /// Checks the timeout at `now`; reports the trip once.
    pub fn poll(&mut self, now: MonoTime) -> Option<WatchdogEvent> {
        if self.tripped_at.is_some() {
            return None;
        }
        let silent_for = now.saturating_since(self.last_state);
        if silent_for > self.timeout {
            self.tripped_at = Some(now);
            Some(WatchdogEvent::Tripped { silent_for })
        } else {
            None
        }
    }

    pub fn is_tripped(&self) -> bool {
        self.tripped_at.is_some()
    }

    /// When `poll` should next be called (`None` while tripped: only a state clears it).
    pub fn deadline(&self) -> Option<MonoTime> {
        if self.tripped_at.is_some() {
            None
        } else {
            // Strictly after the timeout: `poll` trips on `silent_for > timeout`.
            Some(self.last_state + self.timeout + Duration::from_micros(1))
        }
    }

    /// Time since the last good state.
    pub fn silent_for(&self, now: MonoTime) -> Duration {
        now.saturating_since(self.last_state)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::{Clock, ManualClock};

    #[test]
    fn trips_after_the_timeout_once_and_clears_on_state() {
        let clock = ManualClock::new();
        let timeout = Duration::from_millis(500);
        let mut watchdog = Watchdog::new(timeout, clock.now());
        clock.advance(Duration::from_millis(400));
        assert_eq!(watchdog.poll(clock.now()), None);
        assert_eq!(watchdog.on_state(clock.now()), None);
        clock.advance(Duration::from_millis(500));
        assert_eq!(
            watchdog.poll(clock.now()),
            None,
            "exactly the timeout is not late"
        );
        let deadline = watchdog.deadline().unwrap();
        clock.set(deadline);
        assert_eq!(
            watchdog.poll(clock.now()),
            Some(WatchdogEvent::Tripped {
                silent_for: Duration::from_micros(500_001)
            })
        );
        assert!(watchdog.is_tripped());
        assert_eq!(watchdog.deadline(), None);
        clock.advance(Duration::from_secs(3));
        assert_eq!(watchdog.poll(clock.now()), None, "reported once");
        match watchdog.on_state(clock.now()) {
            Some(WatchdogEvent::Cleared { outage }) => {
                assert!(outage >= Duration::from_secs(3), "{outage:?}")
            }
            other => panic!("expected Cleared, got {other:?}"),
        }
        assert!(!watchdog.is_tripped());
        assert_eq!(watchdog.on_state(clock.now()), None);
    }

    #[test]
    fn armed_from_creation() {
        let clock = ManualClock::new();
        let mut watchdog = Watchdog::new(Duration::from_millis(100), clock.now());
        clock.advance(Duration::from_millis(101));
        assert!(matches!(
            watchdog.poll(clock.now()),
            Some(WatchdogEvent::Tripped { .. })
        ));
    }
}
