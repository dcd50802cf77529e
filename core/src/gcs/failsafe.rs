//! The GCS link-loss failsafe, sans-IO: GCS HEARTBEATs and wall-clock instants in, a trip or a
//! clear out. The [`super::Gcs`] applies the action to the vehicle and says so in a STATUSTEXT.
//!
//! Armed, with a ground station heard at least once (a HEARTBEAT of type MAV_TYPE_GCS), no
//! such HEARTBEAT for `failsafe.gcs_timeout_s` trips it, with the action for the mode the
//! vehicle is in: `gcs_action_mission` in MISSION (default `continue`: an AUV under water has
//! no link, and its mission is what it is for), `gcs_action` otherwise (default `hold`). The
//! next GCS HEARTBEAT clears it; the vehicle stays held or disarmed until a command says
//! otherwise. The timer runs on the instants the caller passes in: the injected monotonic clock
//! ([`crate::clock::Clock`]), never the wall clock, which may step.

use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::clock::MonoTime;
use crate::validation::check;

use super::modes::FlightMode;

/// What the vehicle does when the GCS link is lost. The discriminant is the parameter value
/// (FS_GCS_ACT, FS_GCS_ACT_MIS), the name the configuration's.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Serialize,
    Deserialize,
    strum::IntoStaticStr,
    strum::VariantArray,
)]
#[serde(rename_all = "lowercase")]
#[strum(serialize_all = "lowercase")]
#[repr(u8)]
pub enum LinkLossAction {
    /// Carry on (a STATUSTEXT only).
    Continue = 0,
    /// HOLD where the vehicle is.
    Hold = 1,
    /// Zero thrust.
    Disarm = 2,
}

impl LinkLossAction {
    /// Index in parameters (FS_GCS_ACT, FS_GCS_ACT_MIS).
    pub fn index(self) -> u8 {
        self as u8
    }
}

/// `[failsafe]` of the service configuration (and the FS_GCS_* parameters).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GcsLinkFailsafe {
    /// No GCS HEARTBEAT for this long (monotonic clock) while armed: the link is lost.
    pub gcs_timeout_s: f64,
    /// The action when the link is lost in MISSION.
    pub gcs_action_mission: LinkLossAction,
    /// The action when the link is lost in any other mode.
    pub gcs_action: LinkLossAction,
}

impl Default for GcsLinkFailsafe {
    fn default() -> Self {
        GcsLinkFailsafe {
            gcs_timeout_s: 5.0,
            gcs_action_mission: LinkLossAction::Continue,
            gcs_action: LinkLossAction::Hold,
        }
    }
}

impl GcsLinkFailsafe {
    pub fn validate(&self, key: &str) -> Result<(), String> {
        let value = self.gcs_timeout_s;
        let ok = (0.5..=600.0).contains(&value);
        check(
            &format!("{key}.gcs_timeout_s"),
            value,
            ok,
            "must be in [0.5, 600]",
        )?;
        Ok(())
    }

    pub fn action_for(&self, mode: FlightMode) -> LinkLossAction {
        if mode == FlightMode::Mission {
            self.gcs_action_mission
        } else {
            self.gcs_action
        }
    }
}

/// A change of the failsafe's state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LinkLossEvent {
    Tripped {
        silent_for: Duration,
        action: LinkLossAction,
    },
    Cleared {
        outage: Duration,
    },
}

impl std::fmt::Display for LinkLossEvent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            LinkLossEvent::Tripped { silent_for, action } => write!(
                f,
                "GCS link lost for {:.1} s: failsafe, {}",
                silent_for.as_secs_f64(),
                match action {
                    LinkLossAction::Continue => "continuing",
                    LinkLossAction::Hold => "holding",
                    LinkLossAction::Disarm => "disarming",
                }
            ),
            LinkLossEvent::Cleared { outage } => write!(
                f,
                "GCS link back after {:.1} s: failsafe cleared",
                outage.as_secs_f64()
            ),
        }
    }
}

/// The link-loss monitor.
#[derive(Debug, Clone, Default)]
pub struct LinkLossMonitor {
    last_heard: Option<MonoTime>,
    tripped: bool,
}

impl LinkLossMonitor {
    pub fn is_tripped(&self) -> bool {
        self.tripped
    }

    /// A GCS HEARTBEAT at `now`.
    pub fn heard(&mut self, now: MonoTime) -> Option<LinkLossEvent> {
        let outage = self.last_heard.map(|t| now.saturating_since(t));
        self.last_heard = Some(now);
        if std::mem::take(&mut self.tripped) {
            return Some(LinkLossEvent::Cleared {
                outage: outage.unwrap_or_default(),
            });
        }
        None
    }

    /// The check at `now` of a vehicle `armed` (or not) in `mode`.
    pub fn poll(
        &mut self,
        now: MonoTime,
        armed: bool,
        mode: FlightMode,
        settings: &GcsLinkFailsafe,
    ) -> Option<LinkLossEvent> {
        let last = self.last_heard?;
        let silent_for = now.saturating_since(last);
        if self.tripped || !armed || silent_for < Duration::from_secs_f64(settings.gcs_timeout_s) {
            return None;
        }
        self.tripped = true;
        Some(LinkLossEvent::Tripped {
            silent_for,
            action: settings.action_for(mode),
        })
    }

    /// When the next check can trip (for the caller's timer), if it can.
    pub fn deadline(&self, settings: &GcsLinkFailsafe) -> Option<MonoTime> {
        let last = self.last_heard.filter(|_| !self.tripped)?;
        Some(last + Duration::from_secs_f64(settings.gcs_timeout_s))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::{Clock, ManualClock};

    #[test]
    fn trips_only_armed_after_a_gcs_was_heard_and_clears_on_the_next_heartbeat() {
        let clock = ManualClock::new();
        let settings = GcsLinkFailsafe::default();
        let mut monitor = LinkLossMonitor::default();
        // Never heard a ground station: nothing to lose.
        clock.advance(Duration::from_secs(60));
        assert_eq!(
            monitor.poll(clock.now(), true, FlightMode::Hold, &settings),
            None
        );
        assert_eq!(monitor.heard(clock.now()), None);
        assert_eq!(
            monitor.deadline(&settings),
            Some(clock.now() + Duration::from_secs(5))
        );
        clock.advance(Duration::from_millis(4999));
        assert_eq!(
            monitor.poll(clock.now(), true, FlightMode::Hold, &settings),
            None
        );
        clock.advance(Duration::from_millis(1));
        // Disarmed: no trip.
        assert_eq!(
            monitor.poll(clock.now(), false, FlightMode::Hold, &settings),
            None
        );
        let event = monitor.poll(clock.now(), true, FlightMode::Manual, &settings);
        assert_eq!(
            event,
            Some(LinkLossEvent::Tripped {
                silent_for: Duration::from_secs(5),
                action: LinkLossAction::Hold
            })
        );
        assert_eq!(
            event.unwrap().to_string(),
            "GCS link lost for 5.0 s: failsafe, holding"
        );
        assert!(monitor.is_tripped());
        // Once per loss.
        clock.advance(Duration::from_secs(10));
        assert_eq!(
            monitor.poll(clock.now(), true, FlightMode::Manual, &settings),
            None
        );
        assert_eq!(monitor.deadline(&settings), None);
        assert_eq!(
            monitor.heard(clock.now()),
            Some(LinkLossEvent::Cleared {
                outage: Duration::from_secs(15)
            })
        );
        assert!(!monitor.is_tripped());
        assert_eq!(monitor.heard(clock.now()), None);
    }

    #[test]
    fn the_action_follows_the_mode_and_the_settings() {
        let clock = ManualClock::new();
        let mut settings = GcsLinkFailsafe::default();
        let lose = |mode, settings: &GcsLinkFailsafe| {
            let mut monitor = LinkLossMonitor::default();
            monitor.heard(clock.now());
            let later = clock.now() + Duration::from_secs_f64(settings.gcs_timeout_s);
            match monitor.poll(later, true, mode, settings) {
                Some(LinkLossEvent::Tripped { action, .. }) => action,
                other => panic!("{other:?}"),
            }
        };
        assert_eq!(
            lose(FlightMode::Mission, &settings),
            LinkLossAction::Continue
        );
        assert_eq!(lose(FlightMode::Hold, &settings), LinkLossAction::Hold);
        settings.gcs_action_mission = LinkLossAction::Disarm;
        settings.gcs_action = LinkLossAction::Continue;
        settings.gcs_timeout_s = 1.0;
        assert_eq!(lose(FlightMode::Mission, &settings), LinkLossAction::Disarm);
        assert_eq!(
            lose(FlightMode::Manual, &settings),
            LinkLossAction::Continue
        );
        assert!(settings.validate("failsafe").is_ok());
        settings.gcs_timeout_s = 0.1;
        let error = settings.validate("failsafe").unwrap_err();
        assert_eq!(error, "failsafe.gcs_timeout_s = 0.1: must be in [0.5, 600]");
    }
}
