//! Flight modes and their HEARTBEAT encoding.
//!
//! We announce `MAV_AUTOPILOT_GENERIC`, which MAVSDK decodes with PX4's custom-mode layout
//! (`main_mode << 16 | sub_mode << 24`), so the modes are encoded that way. `base_mode` is
//! always built explicitly: the generated bitflags default to their first flag, which for
//! MAV_MODE_FLAG would claim SAFETY_ARMED.

use auvpilot_dialect::auvpilot::{MavAutopilot, MavModeFlag, MavState, MavType, HEARTBEAT_DATA};
use serde::{Deserialize, Serialize};

/// PX4 main modes.
pub const PX4_MAIN_MANUAL: u8 = 1;
pub const PX4_MAIN_POSCTL: u8 = 3;
pub const PX4_MAIN_AUTO: u8 = 4;
/// PX4 AUTO sub-modes.
pub const PX4_AUTO_LOITER: u8 = 3;
pub const PX4_AUTO_MISSION: u8 = 4;

/// What the vehicle does (when armed; disarmed means zero thrust in every mode).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FlightMode {
    /// No control, zero thrust.
    #[default]
    Manual,
    /// Keep the position and heading the vehicle had when the mode was entered.
    Hold,
    /// Transit from the current position onto the first item, fly the items, then hold.
    Mission,
}

impl FlightMode {
    /// HEARTBEAT `custom_mode` in PX4's encoding.
    pub fn custom_mode(self) -> u32 {
        let (main, sub) = match self {
            FlightMode::Manual => (PX4_MAIN_MANUAL, 0),
            FlightMode::Hold => (PX4_MAIN_AUTO, PX4_AUTO_LOITER),
            FlightMode::Mission => (PX4_MAIN_AUTO, PX4_AUTO_MISSION),
        };
        (u32::from(main) << 16) | (u32::from(sub) << 24)
    }

    /// The mode a PX4 (main, sub) pair asks for, if we have one. Position control counts as
    /// hold (it is what a GCS picks to "stay here").
    pub fn from_px4(main: u8, sub: u8) -> Option<FlightMode> {
        match (main, sub) {
            (PX4_MAIN_MANUAL, _) => Some(FlightMode::Manual),
            (PX4_MAIN_POSCTL, _) => Some(FlightMode::Hold),
            (PX4_MAIN_AUTO, PX4_AUTO_LOITER) => Some(FlightMode::Hold),
            (PX4_MAIN_AUTO, PX4_AUTO_MISSION) => Some(FlightMode::Mission),
            _ => None,
        }
    }

    /// From a HEARTBEAT / SET_MODE `custom_mode`.
    pub fn from_custom_mode(custom_mode: u32) -> Option<FlightMode> {
        Self::from_px4((custom_mode >> 16) as u8, (custom_mode >> 24) as u8)
    }

    pub fn name(self) -> &'static str {
        match self {
            FlightMode::Manual => "MANUAL",
            FlightMode::Hold => "HOLD",
            FlightMode::Mission => "MISSION",
        }
    }
}

/// Our HEARTBEAT for the given state.
pub fn heartbeat(armed: bool, mode: FlightMode, failsafe: bool) -> HEARTBEAT_DATA {
    let mut base_mode = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
    if armed {
        base_mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
    }
    let system_status = if failsafe {
        MavState::MAV_STATE_CRITICAL
    } else if armed {
        MavState::MAV_STATE_ACTIVE
    } else {
        MavState::MAV_STATE_STANDBY
    };
    HEARTBEAT_DATA {
        custom_mode: mode.custom_mode(),
        mavtype: MavType::MAV_TYPE_SUBMARINE,
        autopilot: MavAutopilot::MAV_AUTOPILOT_GENERIC,
        base_mode,
        system_status,
        mavlink_version: 3,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn custom_modes_are_px4_encoded() {
        assert_eq!(FlightMode::Manual.custom_mode(), 0x0001_0000);
        assert_eq!(FlightMode::Hold.custom_mode(), 0x0304_0000);
        assert_eq!(FlightMode::Mission.custom_mode(), 0x0404_0000);
        for mode in [FlightMode::Manual, FlightMode::Hold, FlightMode::Mission] {
            assert_eq!(FlightMode::from_custom_mode(mode.custom_mode()), Some(mode));
        }
        assert_eq!(FlightMode::from_px4(4, 5), None);
    }

    #[test]
    fn base_mode_is_explicit() {
        let hb = heartbeat(false, FlightMode::Manual, false);
        assert_eq!(hb.base_mode.bits(), 1); // CUSTOM_MODE_ENABLED only
        assert_eq!(hb.system_status, MavState::MAV_STATE_STANDBY);
        let hb = heartbeat(true, FlightMode::Mission, false);
        assert_eq!(hb.base_mode.bits(), 1 | 128);
        assert_eq!(hb.system_status, MavState::MAV_STATE_ACTIVE);
        let hb = heartbeat(true, FlightMode::Hold, true);
        assert_eq!(hb.system_status, MavState::MAV_STATE_CRITICAL);
        assert_eq!(hb.mavtype, MavType::MAV_TYPE_SUBMARINE);
        assert_eq!(hb.autopilot, MavAutopilot::MAV_AUTOPILOT_GENERIC);
    }
}
