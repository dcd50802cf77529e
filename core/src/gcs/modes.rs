//! Flight modes: their numbers, their names, the HEARTBEAT, and how a ground station's
//! request for a mode is read.
//!
//! # The scheme, and why
//!
//! HEARTBEAT says `MAV_TYPE_SUBMARINE`, `MAV_AUTOPILOT_GENERIC`, and `custom_mode` is the
//! mode's number in ArduSub's table: MANUAL 19, POSHOLD 16 (our HOLD), AUTO 3 (our MISSION).
//! What each ground station does with that, read from its source:
//!
//! - pymavlink (and so MAVProxy, which calls it): for any autopilot but PX4 it names
//!   `custom_mode` with ArduPilot's table for the vehicle type (a submarine: ArduSub's), and
//!   `set_mode("AUTO")` sends DO_SET_MODE(CUSTOM_MODE_ENABLED, 3, 0). MAVProxy's `mode AUTO`,
//!   its prompt and its mode list all come from that table. Announcing PX4 instead would make
//!   pymavlink decode PX4 modes, but MAVProxy's `mode` command then hands pymavlink a PX4
//!   table entry (a tuple) where it expects a number, and fails on every mode.
//! - MAVSDK: for a generic autopilot it sets modes with PX4's (main, sub) pair,
//!   DO_SET_MODE(flags, 4, 4) for mission and (flags, 4, 3) for hold; we accept those pairs.
//!   It also decodes `custom_mode` with PX4's layout, so its `flight_mode()` telemetry reads
//!   Unknown for these numbers (its ArduPilot tables do not cover submarines and refuse to
//!   set any mode on one). MAVSDK clients read the mode from CURRENT_MODE or HEARTBEAT.
//! - QGroundControl: a generic autopilot gets no mode table of its own; it reads the
//!   standard-modes messages (AVAILABLE_MODES, CURRENT_MODE) and sets the announced
//!   `custom_mode` with SET_MODE, both of which we serve.
//!
//! A DO_SET_MODE is read as follows: `param1` must carry CUSTOM_MODE_ENABLED; with
//! `param3 == 0`, `param2` is a number of the table above; with `param3 != 0`,
//! (`param2`, `param3`) is a PX4 pair. Anything else is refused with a reason, never mapped
//! to a neighbouring mode.
//!
//! `base_mode` is always built explicitly: the generated bitflags default to their first
//! flag, which for MAV_MODE_FLAG would claim SAFETY_ARMED.

use auvpilot_dialect::auvpilot::{
    MavAutopilot, MavModeFlag, MavStandardMode, MavState, MavType, HEARTBEAT_DATA,
};
use serde::{Deserialize, Serialize};

/// ArduSub's numbers for the modes we have.
pub const ARDUSUB_AUTO: u32 = 3;
pub const ARDUSUB_POSHOLD: u32 = 16;
pub const ARDUSUB_MANUAL: u32 = 19;

/// PX4's main modes and AUTO sub-modes (what MAVSDK sends for a generic autopilot).
pub const PX4_MAIN_AUTO: u8 = 4;
pub const PX4_AUTO_LOITER: u8 = 3;
pub const PX4_AUTO_MISSION: u8 = 4;

/// MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.
pub const CUSTOM_MODE_ENABLED: u8 = 1;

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
    pub const ALL: [FlightMode; 3] = [FlightMode::Manual, FlightMode::Hold, FlightMode::Mission];

    /// HEARTBEAT `custom_mode` (ArduSub's number).
    pub fn custom_mode(self) -> u32 {
        match self {
            FlightMode::Manual => ARDUSUB_MANUAL,
            FlightMode::Hold => ARDUSUB_POSHOLD,
            FlightMode::Mission => ARDUSUB_AUTO,
        }
    }

    /// From a HEARTBEAT / SET_MODE `custom_mode`.
    pub fn from_custom_mode(custom_mode: u32) -> Option<FlightMode> {
        Self::ALL
            .into_iter()
            .find(|mode| mode.custom_mode() == custom_mode)
    }

    /// The mode a PX4 (main, sub) pair asks for, if it is one of ours.
    pub fn from_px4(main: u8, sub: u8) -> Option<FlightMode> {
        match (main, sub) {
            (PX4_MAIN_AUTO, PX4_AUTO_LOITER) => Some(FlightMode::Hold),
            (PX4_MAIN_AUTO, PX4_AUTO_MISSION) => Some(FlightMode::Mission),
            _ => None,
        }
    }

    /// The name pymavlink and MAVProxy show (ArduSub's).
    pub fn name(self) -> &'static str {
        match self {
            FlightMode::Manual => "MANUAL",
            FlightMode::Hold => "POSHOLD",
            FlightMode::Mission => "AUTO",
        }
    }

    /// MAV_STANDARD_MODE of the mode. Only MISSION is one: the standard's POSITION_HOLD is
    /// a stick mode that it reserves for multicopters, so HOLD is announced as a custom mode.
    pub fn standard_mode(self) -> MavStandardMode {
        match self {
            FlightMode::Mission => MavStandardMode::MAV_STANDARD_MODE_MISSION,
            _ => MavStandardMode::MAV_STANDARD_MODE_NON_STANDARD,
        }
    }

    /// From MAV_CMD_DO_SET_STANDARD_MODE's mode.
    pub fn from_standard_mode(mode: u8) -> Option<FlightMode> {
        Self::ALL
            .into_iter()
            .find(|m| m.standard_mode() as u8 == mode && mode != 0)
    }

    /// Index in AVAILABLE_MODES (1-based).
    pub fn index(self) -> u8 {
        match self {
            FlightMode::Manual => 1,
            FlightMode::Hold => 2,
            FlightMode::Mission => 3,
        }
    }
}

/// The reason a mode request names no mode of ours: for the STATUSTEXT.
pub fn not_ours(request: &str) -> String {
    format!("{request}: not a mode of ours (MANUAL 19, POSHOLD 16, AUTO 3)")
}

/// Reads DO_SET_MODE's (param1, param2, param3); `Err` says why it names none of our modes.
pub fn from_do_set_mode(base_mode: f32, custom: f32, sub: f32) -> Result<FlightMode, String> {
    let request = || format!("DO_SET_MODE {base_mode} {custom} {sub}");
    let integral = |v: f32| v.is_finite() && v >= 0.0 && v.fract() == 0.0;
    if !(integral(base_mode) && integral(custom) && integral(sub)) {
        return Err(not_ours(&request()));
    }
    if base_mode > 255.0 || (base_mode as u8) & CUSTOM_MODE_ENABLED == 0 {
        return Err(format!(
            "{}: param1 must carry MAV_MODE_FLAG_CUSTOM_MODE_ENABLED (1)",
            request()
        ));
    }
    let found = if sub == 0.0 {
        (custom <= u32::MAX as f32)
            .then(|| FlightMode::from_custom_mode(custom as u32))
            .flatten()
    } else if custom <= 255.0 && sub <= 255.0 {
        FlightMode::from_px4(custom as u8, sub as u8)
    } else {
        None
    };
    found.ok_or_else(|| not_ours(&request()))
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
    fn custom_modes_are_ardusub_numbers() {
        assert_eq!(FlightMode::Manual.custom_mode(), 19);
        assert_eq!(FlightMode::Hold.custom_mode(), 16);
        assert_eq!(FlightMode::Mission.custom_mode(), 3);
        for mode in FlightMode::ALL {
            assert_eq!(FlightMode::from_custom_mode(mode.custom_mode()), Some(mode));
        }
        assert_eq!(FlightMode::from_custom_mode(0x0404_0000), None);
    }

    #[test]
    fn do_set_mode_reads_ardusub_numbers_and_px4_pairs_only() {
        assert_eq!(from_do_set_mode(1.0, 3.0, 0.0), Ok(FlightMode::Mission));
        assert_eq!(from_do_set_mode(1.0, 16.0, 0.0), Ok(FlightMode::Hold));
        assert_eq!(from_do_set_mode(129.0, 19.0, 0.0), Ok(FlightMode::Manual));
        // MAVSDK's pairs, with its armed bit in param1.
        assert_eq!(from_do_set_mode(129.0, 4.0, 4.0), Ok(FlightMode::Mission));
        assert_eq!(from_do_set_mode(1.0, 4.0, 3.0), Ok(FlightMode::Hold));
        // ArduSub's other modes, PX4's manual / posctl, junk: refused, with the request named.
        for (p1, p2, p3) in [
            (1.0, 0.0, 0.0),
            (1.0, 2.0, 0.0),
            (1.0, 4.0, 0.0),
            (1.0, 1.0, 0.0),
            (1.0, 3.5, 0.0),
            (1.0, 4.0, 5.0),
            (1.0, f32::NAN, 0.0),
            (1.0, -3.0, 0.0),
        ] {
            let error = from_do_set_mode(p1, p2, p3).unwrap_err();
            assert!(error.contains("not a mode of ours"), "{error}");
        }
        let error = from_do_set_mode(0.0, 3.0, 0.0).unwrap_err();
        assert!(error.contains("CUSTOM_MODE_ENABLED"), "{error}");
    }

    #[test]
    fn standard_modes_round_trip() {
        assert_eq!(from_standard(1), None);
        assert_eq!(from_standard(6), Some(FlightMode::Mission));
        assert_eq!(from_standard(0), None);
        assert_eq!(from_standard(3), None);
    }

    fn from_standard(mode: u8) -> Option<FlightMode> {
        FlightMode::from_standard_mode(mode)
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
