//! Flying a vehicle through ArduSub: the service as a companion-computer autopilot.
//!
//! ArduSub takes no actuator commands from outside; it takes pilot input. With
//! `vehicle_link.protocol = "ardusub"` the service:
//!
//! - reads ArduSub's ATTITUDE and LOCAL_POSITION_NED (each at its own rate and stamp) as its
//!   state, exactly as from any plant that speaks common.xml;
//! - turns the controller's wrench into MANUAL_CONTROL x (forward), y (lateral), r (yaw),
//!   through the inverse of ArduSub's joystick gain, Vectored mixing and the thrust curve
//!   ([`mixing`]), sent at a steady rate on the vehicle's time base whenever it is armed; in
//!   depth hold (ALT_HOLD) z drives the climb to the mission's depth and r is the heading law's
//!   yaw rate ([`depth_hold`]), in MANUAL z = 500 (neutral);
//! - runs the session ([`session`]): heartbeat as an onboard controller, stream rates requested,
//!   ArduSub kept armed in its mode while the service is armed (whatever the service's own mode:
//!   HOLD and MISSION are computed here) and disarmed when it disarms, every change confirmed
//!   from ArduSub's HEARTBEAT, refusals and ArduSub's own failsafes reported, never fought.
//!
//! The test vehicle, the bundled plant behind an ArduSub personality (`auvpilot sim
//! --personality ardusub`), is [`crate::ardusub_standin`]: a module of its own with its own
//! reading of ArduSub's source, so that it can check this one.

pub mod depth_hold;
pub mod mixing;
pub mod session;

use auvpilot_core::validation::{self, ValidationError};
use serde::{Deserialize, Serialize};

pub use depth_hold::{DepthHoldConfig, LinkMode};
pub use mixing::{FullScale, JoystickMap};
pub use session::{ArduSubSession, SessionEvent};

/// ArduSub's custom modes (`ArduSub/mode.h`, `Mode::Number`), named as ArduSub names them
/// (`--mode` and `--refuse-mode` take the names in any case).
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    strum::IntoStaticStr,
    strum::EnumString,
    strum::EnumIter,
    strum::FromRepr,
)]
#[strum(serialize_all = "SCREAMING_SNAKE_CASE", ascii_case_insensitive)]
#[repr(u32)]
pub enum SubMode {
    Stabilize = 0,
    Acro = 1,
    AltHold = 2,
    Auto = 3,
    Guided = 4,
    Circle = 7,
    Surface = 9,
    #[strum(serialize = "POSHOLD")]
    PosHold = 16,
    Manual = 19,
}

impl SubMode {
    pub fn from_custom_mode(custom_mode: u32) -> Option<SubMode> {
        Self::from_repr(custom_mode)
    }

    pub fn from_name(name: &str) -> Option<SubMode> {
        name.parse().ok()
    }

    pub fn name(self) -> &'static str {
        self.into()
    }
}

/// Name of a custom mode as ArduSub numbers them (or the number).
pub fn mode_name(custom_mode: u32) -> String {
    SubMode::from_custom_mode(custom_mode)
        .map_or_else(|| format!("mode {custom_mode}"), |m| m.name().to_string())
}

/// How the vehicle link talks to the vehicle (`vehicle_link.protocol`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Protocol {
    /// HIL_ACTUATOR_CONTROLS per thruster (the bundled simulator, a HIL bridge).
    #[default]
    Hil,
    /// MANUAL_CONTROL pilot input to ArduSub.
    Ardusub,
}

/// `[vehicle_link.ardusub]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ArduSubConfig {
    /// The mode ArduSub is flown in: `"manual"` (MANUAL) or `"depth_hold"` (ALT_HOLD).
    pub mode: LinkMode,
    /// `[vehicle_link.ardusub.depth_hold]`: how depth hold is flown.
    pub depth_hold: DepthHoldConfig,
    /// ArduSub's SYSID_THISMAV: commands and MANUAL_CONTROL are targeted at it.
    pub system_id: u8,
    pub component_id: u8,
    /// ArduSub's SYSID_MYGCS: the only system id it takes pilot input from; ours on this link.
    pub gcs_system_id: u8,
    /// Our component id (MAV_COMP_ID_ONBOARD_COMPUTER).
    pub gcs_component_id: u8,
    /// MANUAL_CONTROL rate while armed, on the vehicle's time base: one per instant the
    /// ATTITUDE stamps pass (so `attitude_hz` must be at least this).
    pub manual_control_hz: f64,
    /// Stream rates requested on connect (SET_MESSAGE_INTERVAL, else REQUEST_DATA_STREAM).
    pub attitude_hz: f64,
    pub local_position_hz: f64,
    /// ArduSub's pilot gain (JS_GAIN_DEFAULT); MANUAL_CONTROL is scaled by its inverse.
    pub joystick_gain: f64,
    /// What the frame delivers per axis at full input; absent: from the vehicle file through
    /// the Vectored frame's factors.
    pub full_scale: Option<FullScale>,
    /// Vehicle seconds per wall-clock second assumed until the streams measure it (a stand-in
    /// run faster than real time).
    pub speedup: f64,
    /// Vehicle seconds without ArduSub's HEARTBEAT before it is reported unreachable (at start)
    /// or lost.
    pub connect_timeout_s: f64,
    pub heartbeat_timeout_s: f64,
    /// A command not confirmed within this long is sent again, up to `command_tries` times.
    pub command_timeout_s: f64,
    pub command_tries: u32,
}

impl Default for ArduSubConfig {
    fn default() -> Self {
        ArduSubConfig {
            mode: LinkMode::Manual,
            depth_hold: DepthHoldConfig::default(),
            system_id: 1,
            component_id: 1,
            gcs_system_id: 255,
            gcs_component_id: 191,
            manual_control_hz: 20.0,
            attitude_hz: 25.0,
            local_position_hz: 10.0,
            joystick_gain: 0.5,
            full_scale: None,
            speedup: 1.0,
            connect_timeout_s: 5.0,
            heartbeat_timeout_s: 3.0,
            command_timeout_s: 1.0,
            command_tries: 3,
        }
    }
}

impl ArduSubConfig {
    /// Checks every key; the error names `prefix.key`, the value and the rule.
    pub fn validate(&self, prefix: &str) -> Result<(), ValidationError> {
        let key = |name: &str| format!("{prefix}.{name}");
        for (name, id) in [
            ("system_id", self.system_id),
            ("gcs_system_id", self.gcs_system_id),
        ] {
            if id == 0 {
                return Err(ValidationError::new(key(name), id, "must be in [1, 255]"));
            }
        }
        for (name, value) in [
            ("manual_control_hz", self.manual_control_hz),
            ("attitude_hz", self.attitude_hz),
            ("local_position_hz", self.local_position_hz),
            ("speedup", self.speedup),
            ("connect_timeout_s", self.connect_timeout_s),
            ("heartbeat_timeout_s", self.heartbeat_timeout_s),
            ("command_timeout_s", self.command_timeout_s),
        ] {
            validation::positive(&key(name), value)?;
        }
        // ATTITUDE's stamps pace MANUAL_CONTROL (one per instant they pass): slower stamps
        // would leave instants out.
        validation::check(
            &key("attitude_hz"),
            self.attitude_hz,
            self.attitude_hz >= self.manual_control_hz,
            &format!(
                "must be >= manual_control_hz ({}): its stamps pace MANUAL_CONTROL",
                self.manual_control_hz
            ),
        )?;
        let gain = self.joystick_gain;
        validation::check(
            &key("joystick_gain"),
            gain,
            (0.1..=1.0).contains(&gain),
            "must be in [0.1, 1] (ArduSub's JS_GAIN range)",
        )?;
        if self.command_tries == 0 {
            return Err(ValidationError::new(
                key("command_tries"),
                0,
                "must be >= 1",
            ));
        }
        if let Some(scale) = &self.full_scale {
            scale.validate(&key("full_scale"))?;
        }
        self.depth_hold.validate(&key("depth_hold"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn modes_round_trip_and_config_checks_name_the_key() {
        use strum::IntoEnumIterator;
        let names: Vec<&str> = SubMode::iter().map(SubMode::name).collect();
        assert_eq!(
            names,
            [
                "STABILIZE",
                "ACRO",
                "ALT_HOLD",
                "AUTO",
                "GUIDED",
                "CIRCLE",
                "SURFACE",
                "POSHOLD",
                "MANUAL"
            ]
        );
        for mode in SubMode::iter() {
            assert_eq!(SubMode::from_custom_mode(mode as u32), Some(mode));
            assert_eq!(SubMode::from_name(mode.name()), Some(mode));
            let lower = mode.name().to_ascii_lowercase();
            assert_eq!(SubMode::from_name(&lower), Some(mode));
        }
        assert_eq!(SubMode::from_custom_mode(5), None);
        assert_eq!(SubMode::from_name("POS_HOLD"), None);
        assert_eq!(SubMode::Manual as u32, 19);
        assert_eq!(mode_name(5), "mode 5");
        let bad = ArduSubConfig {
            joystick_gain: 2.0,
            ..Default::default()
        };
        assert_eq!(
            bad.validate("vehicle_link.ardusub")
                .unwrap_err()
                .to_string(),
            "vehicle_link.ardusub.joystick_gain = 2: must be in [0.1, 1] (ArduSub's JS_GAIN range)"
        );
        let bad = ArduSubConfig {
            manual_control_hz: 0.0,
            ..Default::default()
        };
        assert_eq!(
            bad.validate("v").unwrap_err().to_string(),
            "v.manual_control_hz = 0: must be > 0"
        );
        let bad = ArduSubConfig {
            attitude_hz: 10.0,
            ..Default::default()
        };
        assert_eq!(
            bad.validate("v").unwrap_err().to_string(),
            "v.attitude_hz = 10: must be >= manual_control_hz (20): its stamps pace \
             MANUAL_CONTROL"
        );
        let bad = ArduSubConfig {
            gcs_system_id: 0,
            ..Default::default()
        };
        assert_eq!(
            bad.validate("v").unwrap_err(),
            ValidationError::new("v.gcs_system_id", 0, "must be in [1, 255]")
        );
        ArduSubConfig::default().validate("v").unwrap();
    }

    #[test]
    fn the_bluerov2_ardusub_config_loads() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/config/bluerov2_ardusub.toml");
        let loaded =
            crate::service::config::ServiceConfig::load(std::path::Path::new(path)).unwrap();
        let link = &loaded.config.vehicle_link;
        assert_eq!(link.protocol, Protocol::Ardusub);
        assert_eq!(link.ardusub.gcs_system_id, 255);
        assert_eq!(link.ardusub.manual_control_hz, 20.0);
        assert_eq!(link.ardusub.mode, LinkMode::DepthHold);
        assert_eq!(link.ardusub.depth_hold.depth_m, 1.0);
        assert!(!loaded.config.start.armed);
        let bad = std::fs::read_to_string(path)
            .unwrap()
            .replace("manual_control_hz = 20.0", "manual_control_hz = -1.0");
        let error =
            crate::service::config::ServiceConfig::load_str(&bad, std::path::Path::new(path))
                .unwrap_err()
                .to_string();
        assert!(
            error.contains("vehicle_link.ardusub.manual_control_hz = -1"),
            "{error}"
        );
    }
}
