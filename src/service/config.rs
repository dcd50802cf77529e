//! The service's configuration (`auvpilot serve --config FILE`): TOML, `deny_unknown_fields`,
//! defaults for everything but what to fly, and validation that names the key and the value.
//!
//! ```toml
//! # What to fly: a SITL scenario supplies the vehicle, controller, guidance and mission (its
//! # [run], [environment] and [initial] tables belong to the plant; [initial] is used only as
//! # the start of a guidance transit). Paths are relative to this file.
//! scenario = "../missions/paper_circle.toml"
//! # Any of these replaces the scenario's (or stands in for a scenario):
//! # vehicle = "../sim/vehicles/paper_auv.toml"
//! # [controller] / [guidance] / [[mission.items]]
//!
//! [vehicle_link]
//! plant = "127.0.0.1:4560"       # the simulator endpoint or the vehicle's bridge
//! bind = "127.0.0.1:0"           # our socket (port 0: any free port)
//! state_timeout_s = 0.5          # no good state for longer: failsafe, thrusters to zero
//! heartbeat_interval_s = 1.0
//! status_interval_s = 1.0        # a status line in the log (0 = none)
//!
//! # signing_key_file = "vehicle.key" # MAVLink 2 signing of the vehicle link (sim --signing-key-file)
//! protocol = "hil"               # or "ardusub": MANUAL_CONTROL to ArduSub, with
//!                                # [vehicle_link.ardusub] (config/bluerov2_ardusub.toml)
//!
//! [vehicle_link.limits]          # plausibility of a state sample
//! max_position_m = 100000.0
//! max_speed_m_s = 20.0
//! max_yaw_rate_rad_s = 10.0
//! max_time_jump_s = 10.0
//!
//! [start]
//! armed = true                   # fly from the first state, as the SITL runner does
//! mode = "mission"               # "mission", "hold" or "manual" (zero thrust)
//! ```
//!
//!
//! ```toml
//! [gcs]                          # the GCS link (absent: no GCS link)
//! system_id = 1
//! listen = "127.0.0.1:14560"     # for ground stations that send first (udpout: clients)
//! targets = ["127.0.0.1:14550"]  # ground stations that listen (QGC 14550, MAVSDK 14540)
//! peer_timeout_s = 10.0
//! mission_retry_s = 1.5
//! mission_tries = 5
//! mode_numbers = "per_peer"      # custom_mode per ground station: PX4's layout for MAVSDK,
//! px4_mode_system_ids = [245]    # ArduSub's for the rest ("ardusub" / "px4" force one)
//! [gcs.origin]                   # local NED (0, 0), for mission items in global frames
//! latitude_deg = 47.0
//! longitude_deg = 8.0
//! [gcs.telemetry]                # default stream rates, Hz (0 = off)
//! local_position_hz = 10.0
//! attitude_hz = 10.0
//! mission_current_hz = 10.0
//! sys_status_hz = 10.0
//! controller_state_hz = 10.0
//! [gcs.signing]                  # MAVLink 2 signing (absent: unsigned)
//! key_file = "gcs.key"           # 64 hex digits; `auvpilot keygen gcs.key` makes one
//! unsigned_ids = [109]           # accepted unsigned (default: RADIO_STATUS)
//! link_id = 0                    # our link id in signatures
//! # timestamp_file = "gcs.key.timestamp"  # default; DIR/signing_timestamp with --state-dir
//!
//! [failsafe]                     # GCS link loss (wall clock), once a ground station was heard
//! gcs_timeout_s = 5.0            # no GCS HEARTBEAT this long while armed: the link is lost
//! gcs_action_mission = "continue" # in MISSION: "continue", "hold" or "disarm"
//! gcs_action = "hold"            # in any other mode
//!
//! [fence]                        # optional horizontal inclusion fence (needs the GCS link)
//! action = "hold"                # on breach: "hold", "disarm" or "report"
//! circle = { center = { north_m = 0.0, east_m = 0.0 }, radius_m = 150.0 }
//! # polygon = [{ latitude_deg = 47.0, longitude_deg = 8.0 }, ...]   # or a polygon
//! ```
//!
//! `[gcs] tlog = "flight.tlog"` (or `--tlog`) writes every GCS-link frame to a .tlog;
//! `tlog_vehicle_link = true` adds the vehicle link's.

use std::net::{SocketAddr, ToSocketAddrs};
use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::ardusub::{ArduSubConfig, Protocol};
use crate::config::{
    deserialize_table, AutopilotScenario, ConfigError, InitialConfig, LoadedAutopilot,
    MissionConfig, Scenario,
};
use auvpilot_core::control::ControllerConfig;
use auvpilot_core::gcs::modes::FlightMode as Mode;
use auvpilot_core::guidance::GuidanceConfig;
use auvpilot_core::validation::{self, ValidationError};
use auvpilot_core::vehicle_link::StateLimits;
pub use auvpilot_core::vehicle_side::LinkSettings;
use auvpilot_sim::VehicleSpec;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServiceConfig {
    /// A SITL scenario to take the vehicle, controller, guidance and mission from.
    #[serde(default)]
    pub scenario: Option<PathBuf>,
    /// Vehicle description (replaces the scenario's).
    #[serde(default)]
    pub vehicle: Option<PathBuf>,
    #[serde(default)]
    pub controller: Option<ControllerConfig>,
    #[serde(default)]
    pub guidance: Option<GuidanceConfig>,
    #[serde(default)]
    pub mission: Option<MissionConfig>,
    /// The navigation filter's model of the loop (replaces the scenario's `[navigation]`).
    #[serde(default)]
    pub navigation: Option<auvpilot_core::nav::NavConfig>,
    #[serde(default)]
    pub vehicle_link: VehicleLinkConfig,
    #[serde(default)]
    pub start: StartConfig,
    /// The GCS link (`[gcs]`): on when the table is present (or `serve --gcs-listen/--gcs-target`).
    #[serde(default)]
    pub gcs: Option<auvpilot_core::gcs::GcsConfig>,
    /// The GCS link-loss failsafe (`[failsafe]`; also the FS_GCS_* parameters).
    #[serde(default)]
    pub failsafe: auvpilot_core::gcs::failsafe::GcsLinkFailsafe,
    /// An optional horizontal geofence (`[fence]`), watched by the GCS link.
    #[serde(default)]
    pub fence: Option<auvpilot_core::gcs::fence::FenceConfig>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VehicleLinkConfig {
    /// Address of the plant (host:port).
    pub plant: String,
    /// Local address of the vehicle-link socket.
    pub bind: String,
    pub state_timeout_s: f64,
    pub heartbeat_interval_s: f64,
    /// A status line in the log every so often (0 = none).
    pub status_interval_s: f64,
    /// Control rate on the plant's time base for a plant that sends standard state streams
    /// (ATTITUDE, LOCAL_POSITION_NED); a plant that sends AUV_STATE is answered state by state.
    pub control_rate_hz: f64,
    pub limits: StateLimits,
    /// MAVLink 2 signing of the vehicle link (the simulator or bridge needs the same key):
    /// 64 hex digits on one line, relative to this file. Absent: unsigned.
    pub signing_key_file: Option<PathBuf>,
    /// `"hil"` (HIL_ACTUATOR_CONTROLS) or `"ardusub"` (MANUAL_CONTROL to ArduSub).
    pub protocol: Protocol,
    /// `[vehicle_link.ardusub]`: the ArduSub session (with `protocol = "ardusub"`).
    pub ardusub: ArduSubConfig,
}

impl Default for VehicleLinkConfig {
    fn default() -> Self {
        VehicleLinkConfig {
            plant: "127.0.0.1:4560".to_string(),
            bind: "127.0.0.1:0".to_string(),
            state_timeout_s: LinkSettings::DEFAULT_STATE_TIMEOUT_S,
            heartbeat_interval_s: LinkSettings::DEFAULT_HEARTBEAT_INTERVAL_S,
            status_interval_s: 1.0,
            control_rate_hz: 50.0,
            limits: StateLimits::default(),
            signing_key_file: None,
            protocol: Protocol::Hil,
            ardusub: ArduSubConfig::default(),
        }
    }
}

/// How the vehicle side starts.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StartConfig {
    pub armed: bool,
    pub mode: Mode,
}

impl Default for StartConfig {
    fn default() -> Self {
        StartConfig {
            armed: true,
            mode: Mode::Mission,
        }
    }
}

/// A service configuration, loaded and checked: what to fly and how to reach the plant.
#[derive(Debug, Clone)]
pub struct LoadedServiceConfig {
    pub config: ServiceConfig,
    /// The vehicle, controller, guidance and mission: a scenario's autopilot part (the service
    /// has no plant).
    pub scenario: LoadedAutopilot,
    pub link: LinkSettings,
    pub source: PathBuf,
}

impl ServiceConfig {
    pub fn load(path: &Path) -> Result<LoadedServiceConfig, ConfigError> {
        Self::load_with_scenario(path, None)
    }

    /// As `load`, with `scenario` (a path relative to the working directory, as given on the
    /// command line) in place of the file's `scenario` key.
    pub fn load_with_scenario(
        path: &Path,
        scenario: Option<&Path>,
    ) -> Result<LoadedServiceConfig, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|error| ConfigError::Io {
            path: path.display().to_string(),
            error,
        })?;
        Self::load_str_with_scenario(&text, path, scenario)
    }

    /// As `load`, from text; `path` names the source and anchors relative paths.
    pub fn load_str(text: &str, path: &Path) -> Result<LoadedServiceConfig, ConfigError> {
        Self::load_str_with_scenario(text, path, None)
    }

    fn load_str_with_scenario(
        text: &str,
        path: &Path,
        scenario: Option<&Path>,
    ) -> Result<LoadedServiceConfig, ConfigError> {
        let shown = path.display().to_string();
        let invalid = |message: String| invalid_in(&shown, message);
        let table: toml::Table =
            text.parse()
                .map_err(|error: toml::de::Error| ConfigError::Syntax {
                    path: shown.clone(),
                    message: error.to_string(),
                })?;
        let mut config: ServiceConfig = deserialize_table(table, &shown)?;
        if let Some(scenario) = scenario {
            config.scenario =
                Some(std::path::absolute(scenario).unwrap_or_else(|_| scenario.to_path_buf()));
        }
        let mut link = config.vehicle_link.resolve().map_err(invalid)?;
        config.failsafe.validate("failsafe").map_err(invalid)?;
        if let Some(fence) = &config.fence {
            // Points in degrees are checked once the origin is known (it may come from
            // --gcs-origin); everything else now.
            let origin = auvpilot_core::gcs::mission::GeoOrigin {
                latitude_deg: 0.0,
                longitude_deg: 0.0,
            };
            let origin = config.gcs.as_ref().and_then(|g| g.origin).unwrap_or(origin);
            fence.resolve(Some(&origin)).map_err(invalid)?;
        }
        let base = path.parent().unwrap_or_else(|| Path::new("."));
        link.signing_key_file = config
            .vehicle_link
            .signing_key_file
            .as_ref()
            .map(|file| base.join(file));
        if let Some(gcs) = &mut config.gcs {
            gcs.validate().map_err(invalid)?;
            gcs.resolve_paths(base);
        }
        let scenario = config.scenario_for(base, &shown)?;
        if config.start.mode == Mode::Mission && scenario.autopilot.mission.items.is_empty() {
            return Err(invalid(
                "start.mode = \"mission\": no mission to fly".to_string(),
            ));
        }
        Ok(LoadedServiceConfig {
            config,
            scenario,
            link,
            source: path.to_path_buf(),
        })
    }

    /// The scenario the service flies: the referenced one with this file's tables over it, or
    /// one made of this file's tables alone.
    fn scenario_for(&self, base: &Path, shown: &str) -> Result<LoadedAutopilot, ConfigError> {
        let mut loaded = match &self.scenario {
            Some(scenario_path) => referenced_scenario(base, scenario_path, shown)?,
            None => self.inline_scenario(base, shown)?,
        };
        self.apply_tables(&mut loaded, base, shown)?;
        Ok(loaded)
    }

    /// The scenario of this file's `vehicle` and mission alone (no `scenario = ...`).
    fn inline_scenario(&self, base: &Path, shown: &str) -> Result<LoadedAutopilot, ConfigError> {
        let vehicle_path = self.vehicle.as_ref().ok_or_else(|| {
            invalid_in(
                shown,
                "vehicle: missing (set `scenario = \"...\"` or `vehicle = \"...\"`)".to_string(),
            )
        })?;
        let mission = self.mission.clone().ok_or_else(|| {
            invalid_in(
                shown,
                "mission: missing (set `scenario = \"...\"` or [[mission.items]])".to_string(),
            )
        })?;
        let vehicle_path = base.join(vehicle_path);
        let vehicle = VehicleSpec::from_file(&vehicle_path)?;
        let name = Path::new(shown)
            .file_stem()
            .map(|stem| stem.to_string_lossy().into_owned())
            .unwrap_or_else(|| "serve".to_string());
        Ok(LoadedAutopilot {
            name,
            autopilot: AutopilotScenario::with_defaults(vehicle_path, mission),
            vehicle,
            start_eta: InitialConfig::default().eta,
            source: PathBuf::from(shown),
        })
    }

    /// Puts this file's vehicle, navigation, controller, guidance and mission tables over
    /// `loaded` and checks the result.
    fn apply_tables(
        &self,
        loaded: &mut LoadedAutopilot,
        base: &Path,
        shown: &str,
    ) -> Result<(), ConfigError> {
        let invalid = |message: String| invalid_in(shown, message);
        if let Some(vehicle_path) = &self.vehicle {
            let vehicle_path = base.join(vehicle_path);
            loaded.vehicle = VehicleSpec::from_file(&vehicle_path)?;
            loaded.autopilot.vehicle = vehicle_path;
        }
        if let Some(navigation) = &self.navigation {
            navigation.validate("navigation").map_err(invalid)?;
            loaded.autopilot.navigation = *navigation;
        }
        if let Some(controller) = &self.controller {
            loaded.autopilot.controller = controller.clone();
        }
        if let Some(guidance) = &self.guidance {
            loaded.autopilot.guidance = guidance.clone();
        }
        if let Some(mission) = &self.mission {
            loaded.autopilot.mission = mission.clone();
        }
        loaded.autopilot.validate().map_err(invalid)
    }
}

/// The scenario file `scenario_path` (relative to this file's directory `base`); a file that
/// cannot be read is named as resolved, with the cause once.
fn referenced_scenario(
    base: &Path,
    scenario_path: &Path,
    shown: &str,
) -> Result<LoadedAutopilot, ConfigError> {
    let joined = base.join(scenario_path);
    let resolved = std::path::absolute(&joined).unwrap_or(joined);
    let scenario = Scenario::load(&resolved, &[]).map_err(|error| match error {
        ConfigError::Io { path, error } => invalid_in(
            shown,
            format!(
                "scenario = {:?} (relative to this file's directory): cannot read {path}: {error}",
                scenario_path.display().to_string()
            ),
        ),
        other => other,
    })?;
    Ok(scenario.into_autopilot())
}

/// `message` as an error of the service file shown as `shown`.
fn invalid_in(shown: &str, message: String) -> ConfigError {
    ConfigError::Invalid {
        path: shown.to_string(),
        message,
    }
}

impl VehicleLinkConfig {
    /// Checks the values and resolves the addresses; the message names the key and the value.
    pub fn resolve(&self) -> Result<LinkSettings, String> {
        let positive = |key: &str, value: f64| {
            validation::positive(&format!("vehicle_link.{key}"), value).map(Duration::from_secs_f64)
        };
        let state_timeout = positive("state_timeout_s", self.state_timeout_s)?;
        let heartbeat_interval = positive("heartbeat_interval_s", self.heartbeat_interval_s)?;
        let status_interval = if self.status_interval_s == 0.0 {
            None
        } else {
            Some(positive("status_interval_s", self.status_interval_s)?)
        };
        self.limits.validate("vehicle_link.limits")?;
        self.ardusub.validate("vehicle_link.ardusub")?;
        validation::positive("vehicle_link.control_rate_hz", self.control_rate_hz)?;
        let plant = resolve_address("vehicle_link.plant", &self.plant)?;
        if plant.ip().is_unspecified() || plant.port() == 0 {
            return Err(ValidationError::new(
                "vehicle_link.plant",
                format!("{:?}", self.plant),
                "needs a concrete address and port",
            )
            .into());
        }
        let bind = resolve_address("vehicle_link.bind", &self.bind)?;
        Ok(LinkSettings {
            plant,
            bind,
            state_timeout,
            heartbeat_interval,
            status_interval,
            control_rate_hz: self.control_rate_hz,
            limits: self.limits,
            signing_key_file: None,
        })
    }
}

fn resolve_address(key: &str, text: &str) -> Result<SocketAddr, ValidationError> {
    if let Ok(address) = text.parse::<SocketAddr>() {
        return Ok(address);
    }
    let invalid = |rule: String| ValidationError::new(key, format!("{text:?}"), rule);
    text.to_socket_addrs()
        .map_err(|error| invalid(error.to_string()))?
        .next()
        .ok_or_else(|| invalid("resolves to no address".into()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn root() -> PathBuf {
        PathBuf::from(env!("CARGO_MANIFEST_DIR"))
    }

    fn load(text: &str) -> Result<LoadedServiceConfig, ConfigError> {
        ServiceConfig::load_str(text, &root().join("config/test.toml"))
    }

    #[test]
    fn example_config_loads() {
        let loaded = ServiceConfig::load(&root().join("config/serve.toml")).unwrap();
        assert_eq!(loaded.scenario.name, "paper_circle");
        assert_eq!(loaded.link.plant, "127.0.0.1:4560".parse().unwrap());
        assert_eq!(loaded.link.state_timeout, Duration::from_millis(500));
        assert!(loaded.config.start.armed);
    }

    #[test]
    fn tables_override_the_scenario() {
        let loaded = load(
            "scenario = \"../missions/paper_circle.toml\"\n\
             [controller]\nkind = \"pid\"\n\
             [vehicle_link]\nplant = \"localhost:15000\"\nstate_timeout_s = 2.0\n",
        )
        .unwrap();
        assert_eq!(loaded.scenario.autopilot.controller.kind.name(), "pid");
        assert_eq!(loaded.link.plant.port(), 15000);
        assert_eq!(loaded.link.state_timeout, Duration::from_secs(2));
    }

    #[test]
    fn without_a_scenario_vehicle_and_mission_are_needed() {
        let error = load("[vehicle_link]\n").unwrap_err().to_string();
        assert!(error.contains("vehicle: missing"), "{error}");
        let error = load("vehicle = \"../sim/vehicles/paper_auv.toml\"\n")
            .unwrap_err()
            .to_string();
        assert!(error.contains("mission: missing"), "{error}");
        let loaded = load(
            "vehicle = \"../sim/vehicles/paper_auv.toml\"\n\
             [[mission.items]]\nkind = \"waypoint\"\nnorth_m = 10.0\neast_m = 0.0\n",
        )
        .unwrap();
        assert_eq!(loaded.scenario.name, "test");
        assert_eq!(loaded.scenario.vehicle.name, "paper_auv");
        assert_eq!(loaded.scenario.autopilot.mission.items.len(), 1);
    }

    #[test]
    fn failsafe_and_fence_tables_load() {
        let loaded = load(
            "scenario = \"../missions/paper_circle.toml\"\n\
             [failsafe]\ngcs_timeout_s = 3.0\ngcs_action_mission = \"hold\"\ngcs_action = \"disarm\"\n\
             [fence]\naction = \"report\"\n\
             polygon = [{ north_m = 0.0, east_m = 0.0 }, { north_m = 0.0, east_m = 10.0 }, { north_m = 10.0, east_m = 0.0 }]\n",
        )
        .unwrap();
        let failsafe = &loaded.config.failsafe;
        assert_eq!(failsafe.gcs_timeout_s, 3.0);
        use auvpilot_core::gcs::failsafe::LinkLossAction;
        assert_eq!(failsafe.gcs_action_mission, LinkLossAction::Hold);
        assert_eq!(failsafe.gcs_action, LinkLossAction::Disarm);
        let fence = loaded.config.fence.as_ref().unwrap().resolve(None).unwrap();
        assert!(fence.contains([2.0, 2.0]) && !fence.contains([8.0, 8.0]));
        // Defaults: continue in MISSION, hold otherwise, 5 s; no fence.
        let loaded = load("scenario = \"../missions/paper_circle.toml\"\n").unwrap();
        assert_eq!(
            loaded.config.failsafe,
            auvpilot_core::gcs::failsafe::GcsLinkFailsafe::default()
        );
        assert!(loaded.config.fence.is_none());
    }

    #[test]
    fn bad_values_name_the_key_and_value() {
        for (text, needles) in [
            (
                "scenario = \"../missions/paper_circle.toml\"\n[vehicle_link]\nstate_timeout_s = -1.0\n",
                vec!["vehicle_link.state_timeout_s", "-1"],
            ),
            (
                "scenario = \"../missions/paper_circle.toml\"\n[vehicle_link]\nplant = \"nowhere\"\n",
                vec!["vehicle_link.plant", "nowhere"],
            ),
            (
                "scenario = \"../missions/paper_circle.toml\"\n[vehicle_link]\nplant = \"0.0.0.0:0\"\n",
                vec!["vehicle_link.plant"],
            ),
            (
                "scenario = \"../missions/paper_circle.toml\"\n[vehicle_link.limits]\nmax_speed_m_s = 0.0\n",
                vec!["vehicle_link.limits.max_speed_m_s", "0"],
            ),
            (
                "scenario = \"../missions/paper_circle.toml\"\n[vehicle_link]\ntimeout = 1.0\n",
                vec!["vehicle_link", "timeout"],
            ),
            (
                "scenario = \"../missions/paper_circle.toml\"\n[start]\nmode = \"loiter\"\n",
                vec!["start.mode", "loiter"],
            ),
            (
                "scenario = \"../missions/paper_circle.toml\"\n[controller]\nalpha = 1.3\n",
                vec!["controller.alpha", "1.3"],
            ),
            (
                "scenario = \"../missions/paper_circle.toml\"\n[failsafe]\ngcs_timeout_s = 0.0\n",
                vec!["failsafe.gcs_timeout_s = 0"],
            ),
            (
                "scenario = \"../missions/paper_circle.toml\"\n[failsafe]\ngcs_action = \"land\"\n",
                vec!["gcs_action", "land"],
            ),
            (
                "scenario = \"../missions/paper_circle.toml\"\n[fence]\ncircle = { center = { north_m = 0.0, east_m = 0.0 }, radius_m = 0.0 }\n",
                vec!["fence.circle.radius_m = 0"],
            ),
            (
                "scenario = \"../missions/paper_circle.toml\"\n[fence]\naction = \"hold\"\n",
                vec!["fence: needs a circle or a polygon"],
            ),
        ] {
            let error = load(text).unwrap_err().to_string();
            for needle in needles {
                assert!(error.contains(needle), "{text}: {error} lacks {needle}");
            }
        }
    }
}
