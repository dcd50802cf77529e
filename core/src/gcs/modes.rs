//! Flight modes: their numbers, their names, the HEARTBEAT, and how a ground station's
//! request for a mode is read.
//!
//! # The numberings, and why one per ground station
//!
//! HEARTBEAT says `MAV_TYPE_SUBMARINE`, `MAV_AUTOPILOT_GENERIC`; `custom_mode` (also in
//! CURRENT_MODE and AVAILABLE_MODES) numbers the modes in one of two ways ([`Numbering`]):
//! ArduSub's table (MANUAL 19, POSHOLD 16 for our HOLD, AUTO 3 for our MISSION), which
//! pymavlink and MAVProxy name for any non-PX4 autopilot and QGroundControl reads through
//! AVAILABLE_MODES; or PX4's layout (main mode in byte 2, sub mode in byte 3), which MAVSDK
//! decodes for any non-ArduPilot autopilot. No value reads right in both (ArduSub's numbers
//! have no PX4 bytes, PX4 values are in no ArduPilot table), and announcing PX4 or ArduPilot
//! breaks MAVProxy's `mode` command or MAVSDK's mode commands: docs/protocols.md ("Mode
//! numbers") has the clients' code paths.
//!
//! So by default ([`ModeNumbers::PerPeer`]) each ground station gets its own: PX4's for a peer
//! whose system id is MAVSDK's (245, `[gcs] px4_mode_system_ids`), ArduSub's for every other
//! (and for a push target not heard from yet). `ardusub` / `px4` force one for everyone.
//!
//! A request is read in its sender's numbering (see [`Numbering::from_do_set_mode`]); MAVSDK's
//! PX4 AUTO pairs are read in both. Anything else is refused with a reason that names the
//! numbering it was read in, never mapped to a neighbouring mode.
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
pub const PX4_MAIN_MANUAL: u8 = 1;
pub const PX4_MAIN_AUTO: u8 = 4;
pub const PX4_AUTO_LOITER: u8 = 3;
pub const PX4_AUTO_MISSION: u8 = 4;

/// MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.
pub const CUSTOM_MODE_ENABLED: u8 = 1;

/// MAVSDK's system id as a ground station (`Mavsdk::Configuration` for
/// `ComponentType::GroundStation`: 245, component MAV_COMP_ID_MISSIONPLANNER). QGroundControl
/// and MAVProxy use 255, pymavlink scripts whatever they choose (255 by habit).
pub const MAVSDK_SYSTEM_ID: u8 = 245;

/// `[gcs] mode_numbers`, `--gcs-mode-numbers`: how `custom_mode` is numbered for whom.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    Serialize,
    Deserialize,
    strum::EnumString,
    strum::IntoStaticStr,
    strum::VariantArray,
)]
#[serde(rename_all = "snake_case")]
#[strum(serialize_all = "snake_case")]
pub enum ModeNumbers {
    /// Each ground station its own: PX4's for the system ids in `px4_mode_system_ids`
    /// (MAVSDK's), ArduSub's for the others.
    #[default]
    PerPeer,
    /// ArduSub's numbers for every ground station.
    Ardusub,
    /// PX4's layout for every ground station.
    Px4,
}

impl ModeNumbers {
    pub const ALL: &'static [ModeNumbers] = <Self as strum::VariantArray>::VARIANTS;

    /// The value of `mode_numbers` / `--gcs-mode-numbers`.
    pub fn key(self) -> &'static str {
        self.into()
    }

    pub fn from_key(key: &str) -> Option<ModeNumbers> {
        key.parse().ok()
    }
}

/// Which numbering each ground station gets: the setting, and the system ids read as MAVSDK.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NumberingRule {
    pub numbers: ModeNumbers,
    pub px4_system_ids: Vec<u8>,
}

impl NumberingRule {
    /// The numbering of a peer whose frames come from `system_id` (`None`: a push target not
    /// heard from yet, which gets ArduSub's unless PX4's is forced).
    pub fn for_peer(&self, system_id: Option<u8>) -> Numbering {
        match self.numbers {
            ModeNumbers::Ardusub => Numbering::Ardusub,
            ModeNumbers::Px4 => Numbering::Px4,
            ModeNumbers::PerPeer => match system_id {
                Some(id) if self.px4_system_ids.contains(&id) => Numbering::Px4,
                _ => Numbering::Ardusub,
            },
        }
    }
}

/// How one ground station's `custom_mode`s are numbered (no one numbering reads right in
/// every client: see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, strum::Display, strum::VariantArray)]
pub enum Numbering {
    /// ArduSub's numbers (MANUAL 19, POSHOLD 16, AUTO 3): MAVProxy, pymavlink, QGroundControl.
    #[default]
    #[strum(to_string = "ArduSub")]
    Ardusub,
    /// PX4's layout (main mode in byte 2, sub mode in byte 3): MANUAL (1, 0), AUTO_LOITER
    /// (4, 3), AUTO_MISSION (4, 4), what MAVSDK decodes for a generic autopilot.
    #[strum(to_string = "PX4")]
    Px4,
}

impl Numbering {
    pub const ALL: &'static [Numbering] = <Self as strum::VariantArray>::VARIANTS;

    /// HEARTBEAT / CURRENT_MODE / AVAILABLE_MODES `custom_mode` of `mode`.
    pub fn custom_mode(self, mode: FlightMode) -> u32 {
        match self {
            Numbering::Ardusub => mode.custom_mode(),
            Numbering::Px4 => {
                let (main, sub) = mode.px4_pair();
                (u32::from(sub) << 24) | (u32::from(main) << 16)
            }
        }
    }

    /// From a SET_MODE `custom_mode`.
    pub fn from_custom_mode(self, custom_mode: u32) -> Option<FlightMode> {
        FlightMode::ALL
            .iter()
            .copied()
            .find(|&mode| self.custom_mode(mode) == custom_mode)
    }

    /// The mode's name in AVAILABLE_MODES: what the clients of this numbering call it
    /// (ArduSub's names; PX4's are ours).
    pub fn name(self, mode: FlightMode) -> &'static str {
        match self {
            Numbering::Ardusub => mode.name(),
            Numbering::Px4 => mode.into(),
        }
    }

    /// The reason a mode request names no mode of ours, with the numbers this numbering
    /// takes: for the STATUSTEXT, which every ground station reads, so it names the numbering.
    pub fn not_ours(self, request: &str) -> String {
        let numbers: Vec<String> = FlightMode::ALL
            .iter()
            .map(|&mode| match self {
                Numbering::Ardusub => format!("{} {}", mode.name(), mode.custom_mode()),
                Numbering::Px4 => {
                    let (main, sub) = mode.px4_pair();
                    format!("{} {main} {sub}", self.name(mode))
                }
            })
            .collect();
        format!(
            "{request}: not a mode of ours ({self} numbering: {})",
            numbers.join(", ")
        )
    }

    /// Reads DO_SET_MODE's (param1, param2, param3); `Err` says why it names none of our
    /// modes. ArduSub numbering: `param3 == 0` gives an ArduSub number in `param2`, otherwise
    /// (`param2`, `param3`) is a PX4 AUTO pair (MAVSDK's hold and mission). PX4 numbering:
    /// (`param2`, `param3`) is a PX4 pair, MANUAL's (1, 0) included, or `param2` alone the
    /// whole `custom_mode` (what QGroundControl sends back from AVAILABLE_MODES).
    pub fn from_do_set_mode(
        self,
        base_mode: f32,
        custom: f32,
        sub: f32,
    ) -> Result<FlightMode, String> {
        let request = || format!("DO_SET_MODE {base_mode} {custom} {sub}");
        let integral = |v: f32| v.is_finite() && v >= 0.0 && v.fract() == 0.0;
        if !(integral(base_mode) && integral(custom) && integral(sub)) {
            return Err(self.not_ours(&request()));
        }
        if base_mode > 255.0 || (base_mode as u8) & CUSTOM_MODE_ENABLED == 0 {
            return Err(format!(
                "{}: param1 must carry MAV_MODE_FLAG_CUSTOM_MODE_ENABLED (1)",
                request()
            ));
        }
        let pair = (custom <= 255.0 && sub <= 255.0).then_some((custom as u8, sub as u8));
        let found = match self {
            Numbering::Ardusub if sub == 0.0 => (custom <= u32::MAX as f32)
                .then(|| FlightMode::from_custom_mode(custom as u32))
                .flatten(),
            // A whole custom_mode in param2 (as QGroundControl sends the announced one).
            Numbering::Px4 if custom > 255.0 && sub == 0.0 => (custom <= u32::MAX as f32)
                .then(|| self.from_custom_mode(custom as u32))
                .flatten(),
            // PX4's MANUAL pair has sub mode 0, read above as an ArduSub number.
            Numbering::Ardusub | Numbering::Px4 => {
                pair.and_then(|(main, sub)| FlightMode::from_px4(main, sub))
            }
        };
        found.ok_or_else(|| self.not_ours(&request()))
    }
}

/// What the vehicle does (when armed; disarmed means zero thrust in every mode). Its own name
/// (`MANUAL`, `HOLD`, `MISSION`) is also PX4's; ArduSub calls two of them otherwise.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    Serialize,
    Deserialize,
    strum::IntoStaticStr,
    strum::VariantArray,
)]
#[serde(rename_all = "snake_case")]
#[strum(serialize_all = "SCREAMING_SNAKE_CASE")]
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
    /// In AVAILABLE_MODES order.
    pub const ALL: &'static [FlightMode] = <Self as strum::VariantArray>::VARIANTS;

    /// ArduSub's number and name for the mode (pymavlink's and MAVProxy's table for a
    /// submarine).
    fn ardusub(self) -> (u32, &'static str) {
        match self {
            FlightMode::Manual => (ARDUSUB_MANUAL, "MANUAL"),
            FlightMode::Hold => (ARDUSUB_POSHOLD, "POSHOLD"),
            FlightMode::Mission => (ARDUSUB_AUTO, "AUTO"),
        }
    }

    /// HEARTBEAT `custom_mode` in ArduSub numbering.
    pub fn custom_mode(self) -> u32 {
        self.ardusub().0
    }

    /// From an ArduSub-numbered `custom_mode`.
    pub fn from_custom_mode(custom_mode: u32) -> Option<FlightMode> {
        Numbering::Ardusub.from_custom_mode(custom_mode)
    }

    /// PX4's (main, sub) pair for the mode.
    pub fn px4_pair(self) -> (u8, u8) {
        match self {
            FlightMode::Manual => (PX4_MAIN_MANUAL, 0),
            FlightMode::Hold => (PX4_MAIN_AUTO, PX4_AUTO_LOITER),
            FlightMode::Mission => (PX4_MAIN_AUTO, PX4_AUTO_MISSION),
        }
    }

    /// The mode a PX4 (main, sub) pair asks for, if it is one of ours.
    pub fn from_px4(main: u8, sub: u8) -> Option<FlightMode> {
        Self::ALL
            .iter()
            .copied()
            .find(|mode| mode.px4_pair() == (main, sub))
    }

    /// The name pymavlink and MAVProxy show (ArduSub's).
    pub fn name(self) -> &'static str {
        self.ardusub().1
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
            .iter()
            .copied()
            .find(|m| m.standard_mode() as u8 == mode && mode != 0)
    }

    /// Index in AVAILABLE_MODES (1-based).
    pub fn index(self) -> u8 {
        let position = Self::ALL.iter().position(|&mode| mode == self);
        position.map_or(0, |i| i as u8 + 1)
    }
}

/// Our HEARTBEAT for the given state, in ArduSub numbering.
pub fn heartbeat(armed: bool, mode: FlightMode, failsafe: bool) -> HEARTBEAT_DATA {
    heartbeat_numbered(Numbering::Ardusub, armed, mode, failsafe)
}

/// Our HEARTBEAT for the given state, `custom_mode` in `numbers`.
pub fn heartbeat_numbered(
    numbers: Numbering,
    armed: bool,
    mode: FlightMode,
    failsafe: bool,
) -> HEARTBEAT_DATA {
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
        custom_mode: numbers.custom_mode(mode),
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

    fn from_do_set_mode(base_mode: f32, custom: f32, sub: f32) -> Result<FlightMode, String> {
        Numbering::Ardusub.from_do_set_mode(base_mode, custom, sub)
    }

    #[test]
    fn custom_modes_are_ardusub_numbers() {
        assert_eq!(FlightMode::Manual.custom_mode(), 19);
        assert_eq!(FlightMode::Hold.custom_mode(), 16);
        assert_eq!(FlightMode::Mission.custom_mode(), 3);
        for &mode in FlightMode::ALL {
            assert_eq!(FlightMode::from_custom_mode(mode.custom_mode()), Some(mode));
        }
        assert_eq!(FlightMode::from_custom_mode(0x0404_0000), None);
        let indices: Vec<u8> = FlightMode::ALL.iter().map(|m| m.index()).collect();
        assert_eq!(indices, [1, 2, 3]);
    }

    #[test]
    fn names_are_the_clients_names() {
        let names = |numbering: Numbering| -> Vec<&str> {
            FlightMode::ALL.iter().map(|&m| numbering.name(m)).collect()
        };
        assert_eq!(names(Numbering::Ardusub), ["MANUAL", "POSHOLD", "AUTO"]);
        assert_eq!(names(Numbering::Px4), ["MANUAL", "HOLD", "MISSION"]);
        let keys: Vec<&str> = ModeNumbers::ALL.iter().map(|n| n.key()).collect();
        assert_eq!(keys, ["per_peer", "ardusub", "px4"]);
        for &numbers in ModeNumbers::ALL {
            assert_eq!(ModeNumbers::from_key(numbers.key()), Some(numbers));
        }
        assert_eq!(ModeNumbers::from_key("PX4"), None);
        assert_eq!(ModeNumbers::default(), ModeNumbers::PerPeer);
        assert_eq!(
            Numbering::Ardusub.not_ours("SET_MODE 1 1"),
            "SET_MODE 1 1: not a mode of ours (ArduSub numbering: MANUAL 19, POSHOLD 16, AUTO 3)"
        );
        assert_eq!(
            Numbering::Px4.not_ours("SET_MODE 1 3"),
            "SET_MODE 1 3: not a mode of ours (PX4 numbering: MANUAL 1 0, HOLD 4 3, MISSION 4 4)"
        );
    }

    #[test]
    fn per_peer_rule_gives_mavsdk_px4_and_everyone_else_ardusub() {
        let rule = |numbers| NumberingRule {
            numbers,
            px4_system_ids: vec![MAVSDK_SYSTEM_ID],
        };
        let per_peer = rule(ModeNumbers::PerPeer);
        assert_eq!(per_peer.for_peer(Some(245)), Numbering::Px4);
        assert_eq!(per_peer.for_peer(Some(255)), Numbering::Ardusub);
        assert_eq!(per_peer.for_peer(Some(230)), Numbering::Ardusub);
        assert_eq!(per_peer.for_peer(None), Numbering::Ardusub);
        for id in [None, Some(245), Some(255)] {
            assert_eq!(rule(ModeNumbers::Ardusub).for_peer(id), Numbering::Ardusub);
            assert_eq!(rule(ModeNumbers::Px4).for_peer(id), Numbering::Px4);
        }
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
    fn px4_numbering_is_px4s_layout_and_reads_px4_pairs_only() {
        let px4 = Numbering::Px4;
        assert_eq!(px4.custom_mode(FlightMode::Manual), 0x0001_0000);
        assert_eq!(px4.custom_mode(FlightMode::Hold), 0x0304_0000);
        assert_eq!(px4.custom_mode(FlightMode::Mission), 0x0404_0000);
        for &numbering in Numbering::ALL {
            for &mode in FlightMode::ALL {
                assert_eq!(
                    numbering.from_custom_mode(numbering.custom_mode(mode)),
                    Some(mode)
                );
            }
        }
        // Each numbering refuses the other's values: never a neighbouring mode.
        assert_eq!(px4.from_custom_mode(3), None);
        assert_eq!(px4.from_custom_mode(19), None);
        assert_eq!(Numbering::Ardusub.from_custom_mode(0x0404_0000), None);
        assert_eq!(
            px4.from_do_set_mode(129.0, 1.0, 0.0),
            Ok(FlightMode::Manual)
        );
        assert_eq!(px4.from_do_set_mode(1.0, 4.0, 3.0), Ok(FlightMode::Hold));
        assert_eq!(px4.from_do_set_mode(1.0, 4.0, 4.0), Ok(FlightMode::Mission));
        assert_eq!(
            px4.from_do_set_mode(1.0, 50_593_792.0, 0.0),
            Ok(FlightMode::Hold)
        );
        assert!(px4.from_do_set_mode(1.0, 50_593_796.0, 0.0).is_err());
        for (p2, p3) in [
            (3.0, 0.0),
            (16.0, 0.0),
            (19.0, 0.0),
            (3.0, 3.0),
            (4.0, 0.0),
            (2.0, 0.0),
        ] {
            let error = px4.from_do_set_mode(1.0, p2, p3).unwrap_err();
            assert!(error.contains("PX4 numbering"), "{error}");
        }
        // In ArduSub numbering (1, 0) is ArduSub's ACRO, not PX4's MANUAL.
        assert!(from_do_set_mode(1.0, 1.0, 0.0).is_err());
        let hb = heartbeat_numbered(px4, true, FlightMode::Hold, false);
        assert_eq!(hb.custom_mode, 0x0304_0000);
        assert_eq!(hb.autopilot, MavAutopilot::MAV_AUTOPILOT_GENERIC);
        assert_eq!(px4.name(FlightMode::Hold), "HOLD");
        assert_eq!(Numbering::Ardusub.name(FlightMode::Hold), "POSHOLD");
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
