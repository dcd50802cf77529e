//! Scenarios: TOML parsed into typed structs with defaults, `deny_unknown_fields`, overrides by
//! dotted path (`--set controller.switching=sign`), and validation whose messages name the key
//! and the value.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use nalgebra::Vector3;

use auvpilot_core::allocation::Allocation;
use auvpilot_core::control::ControllerConfig;
use auvpilot_core::guidance::{GuidanceConfig, MissionItem, Trajectory};
use auvpilot_core::nav::{NavConfig, NavModel};
use auvpilot_core::pilot::Pilot;
use auvpilot_core::validation::{self, ValidationError};
use auvpilot_sim::environment::NoiseConfig;
use auvpilot_sim::sensors::SensorsConfig;
use auvpilot_sim::{EnvironmentConfig, VehicleError, VehicleSpec};

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read {path}: {error}")]
    Io { path: String, error: std::io::Error },
    #[error("{path}: {message}")]
    Syntax { path: String, message: String },
    #[error("{path}: {key}: {message}")]
    Field {
        path: String,
        key: String,
        message: String,
    },
    #[error("{path}: {message}")]
    Invalid { path: String, message: String },
    #[error("--set {assignment}: {message}")]
    Override { assignment: String, message: String },
    #[error(transparent)]
    Vehicle(#[from] VehicleError),
}

/// A SITL scenario (`missions/*.toml`), in the two parts the two ends of the vehicle link read:
/// what the autopilot flies with ([`AutopilotScenario`]: `serve` needs nothing else) and what
/// only the simulated plant knows ([`PlantScenario`]: the truth the autopilot never sees), with
/// the run's own settings (duration, metrics, trace). The file keeps its flat tables
/// ([`ScenarioFile`]); each key lands in exactly one part.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(from = "ScenarioFile", into = "ScenarioFile")]
pub struct Scenario {
    pub name: String,
    pub run: RunConfig,
    pub autopilot: AutopilotScenario,
    pub plant: PlantScenario,
}

/// What the autopilot needs: the vehicle description, the controller, the guidance and mission,
/// the control rate and the navigation filter's model.
#[derive(Debug, Clone, PartialEq)]
pub struct AutopilotScenario {
    /// Vehicle description, relative to the scenario file.
    pub vehicle: PathBuf,
    /// The autopilot's control rate (`run.control_rate_hz`; absent: one control step per plant
    /// step, `1 / run.dt_s`). The control period must be a whole number of plant steps.
    pub control_rate_hz: Option<f64>,
    /// The autopilot's navigation filter (its own model of the loop).
    pub navigation: NavConfig,
    pub controller: ControllerConfig,
    pub guidance: GuidanceConfig,
    pub mission: MissionConfig,
}

/// What only the plant knows: its initial state, the environment (current, disturbance), the
/// sensors' truth (what it tells the autopilot, and when) and its integration step.
#[derive(Debug, Clone, PartialEq)]
pub struct PlantScenario {
    /// Integration step (`run.dt_s`; a whole number of microseconds: state time travels in us).
    pub dt_s: f64,
    pub initial: InitialConfig,
    pub environment: EnvironmentConfig,
    /// What the plant tells the autopilot, and when (the one place for measurement noise and
    /// sample loss).
    pub sensors: SensorsConfig,
    /// The plant's own vehicle, when it is not the autopilot's (`[plant]`).
    pub vehicle: PlantVehicle,
}

/// `[plant]`: the vehicle the simulator flies, apart from the one the autopilot is told about
/// (the top-level `vehicle`), so that model error is a scenario. Both absent: the same vehicle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlantVehicle {
    /// The plant's vehicle file, relative to the scenario file (absent: the top-level
    /// `vehicle`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub vehicle: Option<PathBuf>,
    /// The plant's inertia `M` (rigid body and added mass, every axis) as a multiple of its
    /// file's: a vehicle heavier or lighter than its description.
    pub inertia_factor: f64,
}

impl Default for PlantVehicle {
    fn default() -> Self {
        PlantVehicle {
            vehicle: None,
            inertia_factor: 1.0,
        }
    }
}

impl PlantVehicle {
    /// Whether the plant is the autopilot's vehicle as its file says.
    pub fn is_same(&self) -> bool {
        *self == PlantVehicle::default()
    }
}

/// The run's own settings (`[run]` but for `dt_s` and `control_rate_hz`).
#[derive(Debug, Clone, PartialEq)]
pub struct RunConfig {
    pub duration_s: f64,
    /// Metrics count errors from this time on (Table 1: 30 s).
    pub metric_start_s: f64,
    /// Keep every n-th step in the trace.
    pub trace_every: u32,
    /// Window for the mean wrench and gains (quiet, before the disturbance).
    pub quiet_window_s: [f64; 2],
    /// Radial and heading errors on a circle count from this time on (absent: from
    /// `metric_start_s`).
    pub capture_s: Option<f64>,
    /// This scenario is the paper's (its figures are comparable with the paper's Table 1): the
    /// report then shows the paper's values in brackets. Set only in missions/paper_circle.toml.
    pub compare_with_paper: bool,
}

impl Default for RunConfig {
    fn default() -> Self {
        let file = RunFile::default();
        RunConfig {
            duration_s: file.duration_s,
            metric_start_s: file.metric_start_s,
            trace_every: file.trace_every,
            quiet_window_s: file.quiet_window_s,
            capture_s: file.capture_s,
            compare_with_paper: file.compare_with_paper,
        }
    }
}

/// A scenario file as written: flat tables, every key documented where it lands.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioFile {
    pub name: String,
    pub vehicle: PathBuf,
    #[serde(default)]
    pub run: RunFile,
    #[serde(default)]
    pub initial: InitialConfig,
    #[serde(default)]
    pub environment: EnvironmentConfig,
    #[serde(default)]
    pub sensors: SensorsConfig,
    #[serde(default, skip_serializing_if = "PlantVehicle::is_same")]
    pub plant: PlantVehicle,
    #[serde(default)]
    pub navigation: NavConfig,
    #[serde(default)]
    pub controller: ControllerConfig,
    #[serde(default)]
    pub guidance: GuidanceConfig,
    pub mission: MissionConfig,
}

/// `[run]` as written: the run's settings, the plant's step and the autopilot's rate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunFile {
    pub dt_s: f64,
    pub duration_s: f64,
    pub metric_start_s: f64,
    pub trace_every: u32,
    pub quiet_window_s: [f64; 2],
    pub control_rate_hz: Option<f64>,
    pub capture_s: Option<f64>,
    pub compare_with_paper: bool,
}

impl Default for RunFile {
    fn default() -> Self {
        RunFile {
            dt_s: 0.001,
            duration_s: 600.0,
            metric_start_s: 30.0,
            trace_every: 100,
            quiet_window_s: [100.0, 200.0],
            control_rate_hz: None,
            capture_s: None,
            compare_with_paper: false,
        }
    }
}

impl From<ScenarioFile> for Scenario {
    fn from(file: ScenarioFile) -> Self {
        let run = file.run;
        Scenario {
            name: file.name,
            run: RunConfig {
                duration_s: run.duration_s,
                metric_start_s: run.metric_start_s,
                trace_every: run.trace_every,
                quiet_window_s: run.quiet_window_s,
                capture_s: run.capture_s,
                compare_with_paper: run.compare_with_paper,
            },
            autopilot: AutopilotScenario {
                vehicle: file.vehicle,
                control_rate_hz: run.control_rate_hz,
                navigation: file.navigation,
                controller: file.controller,
                guidance: file.guidance,
                mission: file.mission,
            },
            plant: PlantScenario {
                dt_s: run.dt_s,
                initial: file.initial,
                environment: file.environment,
                sensors: file.sensors,
                vehicle: file.plant,
            },
        }
    }
}

impl From<Scenario> for ScenarioFile {
    fn from(scenario: Scenario) -> Self {
        let Scenario {
            name,
            run,
            autopilot,
            plant,
        } = scenario;
        ScenarioFile {
            name,
            vehicle: autopilot.vehicle,
            run: RunFile {
                dt_s: plant.dt_s,
                duration_s: run.duration_s,
                metric_start_s: run.metric_start_s,
                trace_every: run.trace_every,
                quiet_window_s: run.quiet_window_s,
                control_rate_hz: autopilot.control_rate_hz,
                capture_s: run.capture_s,
                compare_with_paper: run.compare_with_paper,
            },
            initial: plant.initial,
            environment: plant.environment,
            sensors: plant.sensors,
            plant: plant.vehicle,
            navigation: autopilot.navigation,
            controller: autopilot.controller,
            guidance: autopilot.guidance,
            mission: autopilot.mission,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct InitialConfig {
    /// `[x m, y m, psi rad]`.
    pub eta: [f64; 3],
    /// `[u m/s, v m/s, r rad/s]`.
    pub nu: [f64; 3],
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MissionConfig {
    pub items: Vec<MissionItem>,
}

/// A scenario with its vehicles loaded, ready to run.
#[derive(Debug, Clone)]
pub struct LoadedScenario {
    pub scenario: Scenario,
    /// The autopilot's vehicle (the top-level `vehicle`): the pilot's and the filter's model.
    pub vehicle: VehicleSpec,
    /// The vehicle the simulator flies (`[plant]`; the autopilot's when it says nothing).
    pub plant_vehicle: VehicleSpec,
    pub source: PathBuf,
}

/// What the autopilot flies, loaded: the scenario's autopilot part with its vehicle. `serve`
/// holds this alone (it has no plant); a SITL run takes it from its [`LoadedScenario`].
#[derive(Debug, Clone)]
pub struct LoadedAutopilot {
    pub name: String,
    pub autopilot: AutopilotScenario,
    pub vehicle: VehicleSpec,
    /// Where the transit leg starts when `guidance.transit`: the pose the scenario says the
    /// vehicle starts at (`initial.eta`; the origin when no scenario file says).
    pub start_eta: [f64; 3],
    pub source: PathBuf,
}

impl LoadedAutopilot {
    /// The pilot: the vehicle's allocation and inertia, and the mission's trajectory (from
    /// `start_eta` when `guidance.transit`). The SITL runner and the service both build it
    /// here, so a UDP run flies the very same pilot; no simulator needed.
    pub fn pilot(&self) -> Result<Pilot, VehicleError> {
        build_pilot(&self.autopilot, &self.vehicle, self.start_eta)
    }
}

impl LoadedScenario {
    /// The pilot this scenario flies (as [`LoadedAutopilot::pilot`], from the initial pose).
    pub fn pilot(&self) -> Result<Pilot, VehicleError> {
        build_pilot(
            &self.scenario.autopilot,
            &self.vehicle,
            self.scenario.plant.initial.eta,
        )
    }

    /// The plant's vehicle as the report names it, when it is not the autopilot's: its name,
    /// with its inertia factor when that is not 1 (`bluerov2_t200 M x1.3`).
    pub fn plant_label(&self) -> Option<String> {
        let plant = &self.scenario.plant.vehicle;
        if plant.is_same() {
            return None;
        }
        let name = &self.plant_vehicle.name;
        Some(if plant.inertia_factor == 1.0 {
            name.clone()
        } else {
            format!("{name} M x{}", plant.inertia_factor)
        })
    }

    /// The autopilot's part alone, with the vehicle.
    pub fn into_autopilot(self) -> LoadedAutopilot {
        LoadedAutopilot {
            name: self.scenario.name,
            autopilot: self.scenario.autopilot,
            vehicle: self.vehicle,
            start_eta: self.scenario.plant.initial.eta,
            source: self.source,
        }
    }
}

fn build_pilot(
    autopilot: &AutopilotScenario,
    vehicle: &VehicleSpec,
    start_eta: [f64; 3],
) -> Result<Pilot, VehicleError> {
    let allocation = Allocation::from_spec(&vehicle.actuator)
        .map_err(|error| VehicleError::Invalid(format!("vehicle.actuator: {error}")))?;
    let transit_from = autopilot
        .guidance
        .transit
        .then_some(Vector3::from(start_eta));
    let trajectory = Trajectory::build(
        &autopilot.mission.items,
        &autopilot.guidance,
        0.0,
        transit_from,
    );
    Ok(Pilot::new(
        &autopilot.controller,
        allocation,
        vehicle.inertia_diag(),
        trajectory,
        autopilot.guidance.join_time_s,
    )
    .with_model(NavModel::from_spec(vehicle)))
}

impl AutopilotScenario {
    /// The autopilot's part on the vehicle at `vehicle` flying `mission`, every other value its
    /// default (what `serve` flies when its configuration names no scenario file).
    pub fn with_defaults(vehicle: PathBuf, mission: MissionConfig) -> Self {
        AutopilotScenario {
            vehicle,
            control_rate_hz: RunFile::default().control_rate_hz,
            navigation: NavConfig::default(),
            controller: ControllerConfig::default(),
            guidance: GuidanceConfig::default(),
            mission,
        }
    }

    /// The checks of the autopilot's values (the control rate is checked against the plant's
    /// step by [`Scenario::validate`]).
    pub fn validate(&self) -> Result<(), String> {
        self.navigation.validate("navigation")?;
        self.validate_flight()
    }

    /// Controller, guidance and mission.
    fn validate_flight(&self) -> Result<(), String> {
        self.controller.validate()?;
        self.guidance.validate("guidance")?;
        if self.mission.items.is_empty() {
            return Err(ValidationError::new(
                "mission.items",
                "[]",
                "a scenario needs at least one item",
            )
            .into());
        }
        for (index, item) in self.mission.items.iter().enumerate() {
            item.validate(&format!("mission.items[{index}]"))?;
        }
        Ok(())
    }
}

impl Scenario {
    /// Reads `path`, applies `overrides` (`KEY=VALUE`, TOML values, dotted keys), checks it.
    pub fn load(path: &Path, overrides: &[String]) -> Result<LoadedScenario, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|error| ConfigError::Io {
            path: path.display().to_string(),
            error,
        })?;
        Self::load_str(&text, path, overrides)
    }

    /// As `load`, from text; `path` names the source and anchors the vehicle path.
    pub fn load_str(
        text: &str,
        path: &Path,
        overrides: &[String],
    ) -> Result<LoadedScenario, ConfigError> {
        let scenario = Self::parse(text, path, overrides)?.checked(path)?;
        let vehicle = scenario.load_vehicle(path)?;
        let plant_vehicle = scenario.load_plant_vehicle(path, &vehicle)?;
        Ok(LoadedScenario {
            scenario,
            vehicle,
            plant_vehicle,
            source: path.to_path_buf(),
        })
    }

    /// The scenario as written in `text` with `overrides` applied, before the checks: what a
    /// campaign varies typed values of (then [`Scenario::checked`]).
    pub fn parse(text: &str, path: &Path, overrides: &[String]) -> Result<Scenario, ConfigError> {
        let shown = path.display().to_string();
        let mut table: toml::Table =
            text.parse()
                .map_err(|error: toml::de::Error| ConfigError::Syntax {
                    path: shown.clone(),
                    message: error.to_string(),
                })?;
        for assignment in overrides {
            apply_override(&mut table, assignment)?;
        }
        deserialize_table(table, &shown).map_err(|error| match error {
            ConfigError::Field { key, message, .. } if !overrides.is_empty() => {
                blame_override(overrides, &key, &message).unwrap_or(ConfigError::Field {
                    path: shown,
                    key,
                    message,
                })
            }
            other => other,
        })
    }

    /// The parsed scenario with its two spellings of the state noise merged, checked; errors
    /// name `path`.
    pub fn checked(mut self, path: &Path) -> Result<Scenario, ConfigError> {
        let invalid = |message: String| ConfigError::Invalid {
            path: path.display().to_string(),
            message,
        };
        self.merge_noise().map_err(invalid)?;
        self.validate().map_err(invalid)?;
        Ok(self)
    }

    /// The vehicle description the scenario names, relative to the scenario file at `path`.
    pub fn load_vehicle(&self, path: &Path) -> Result<VehicleSpec, ConfigError> {
        let base = path.parent().unwrap_or_else(|| Path::new("."));
        Ok(VehicleSpec::from_file(&base.join(&self.autopilot.vehicle))?)
    }

    /// The vehicle the plant flies: `[plant] vehicle` (relative to the scenario file at `path`)
    /// or else `autopilot` (the autopilot's, loaded), with its inertia scaled by
    /// `plant.inertia_factor`. Errors name the key and the value.
    pub fn load_plant_vehicle(
        &self,
        path: &Path,
        autopilot: &VehicleSpec,
    ) -> Result<VehicleSpec, ConfigError> {
        let plant = &self.plant.vehicle;
        let Some(file) = &plant.vehicle else {
            return Ok(scaled_inertia(autopilot.clone(), plant.inertia_factor));
        };
        let field = |message: String| ConfigError::Field {
            path: path.display().to_string(),
            key: "plant.vehicle".to_string(),
            message: format!("{:?}: {message}", file.display().to_string()),
        };
        let base = path.parent().unwrap_or_else(|| Path::new("."));
        let spec = VehicleSpec::from_file(&base.join(file)).map_err(|e| field(e.to_string()))?;
        if spec.actuator_count() != autopilot.actuator_count() {
            return Err(field(format!(
                "{} has {} actuator channels and the autopilot's vehicle {} has {}: the \
                 commands would not map",
                spec.name,
                spec.actuator_count(),
                autopilot.name,
                autopilot.actuator_count()
            )));
        }
        Ok(scaled_inertia(spec, plant.inertia_factor))
    }

    /// `[environment.noise]` is the old spelling of `[sensors.state]`: the two land in one
    /// place (both given: refused). The simulator reads the environment's copy.
    fn merge_noise(&mut self) -> Result<(), String> {
        let old = self.plant.environment.noise.clone();
        let new = self.plant.sensors.state.clone();
        let default = NoiseConfig::default();
        if old != default && new != default && old != new {
            return Err(
                "environment.noise and sensors.state both set: give the noise in [sensors.state]"
                    .to_string(),
            );
        }
        let merged = if new != default { new } else { old };
        self.plant.environment.noise = merged.clone();
        self.plant.sensors.state = merged;
        Ok(())
    }

    /// The control period as a whole number of plant steps.
    pub fn steps_per_control(&self) -> u64 {
        match self.autopilot.control_rate_hz {
            None => 1,
            Some(rate) => ((1.0 / rate) / self.plant.dt_s).round().max(1.0) as u64,
        }
    }

    /// Whether the run is the paper's ideal loop (one exact state per plant step).
    pub fn is_ideal_loop(&self) -> bool {
        self.plant.sensors.is_ideal() && self.steps_per_control() == 1
    }

    pub fn validate(&self) -> Result<(), String> {
        let run = &self.run;
        let dt_s = self.plant.dt_s;
        validation::positive("run.dt_s", dt_s)?;
        if let Some(rate) = self.autopilot.control_rate_hz {
            let steps = (1.0 / rate) / dt_s;
            validation::check(
                "run.control_rate_hz",
                rate,
                rate > 0.0 && steps >= 1.0 - 1e-9 && (steps - steps.round()).abs() <= 1e-6,
                &format!(
                    "the control period must be a whole number (>= 1) of plant steps of \
                     run.dt_s = {dt_s}"
                ),
            )?;
        }
        if let Some(capture) = run.capture_s {
            validation::check(
                "run.capture_s",
                capture,
                (0.0..run.duration_s).contains(&capture),
                &format!("must be in [0, run.duration_s = {})", run.duration_s),
            )?;
        }
        self.plant.sensors.validate()?;
        self.autopilot.navigation.validate("navigation")?;
        let whole_us = (dt_s * 1e6).round();
        validation::check(
            "run.dt_s",
            dt_s,
            whole_us >= 1.0 && (dt_s * 1e6 - whole_us).abs() <= 1e-6,
            "must be a whole number of microseconds (state time travels in us)",
        )?;
        validation::positive("run.duration_s", run.duration_s)?;
        validation::check(
            "run.metric_start_s",
            run.metric_start_s,
            (0.0..run.duration_s).contains(&run.metric_start_s),
            &format!("must be in [0, run.duration_s = {})", run.duration_s),
        )?;
        if run.trace_every == 0 {
            return Err(ValidationError::new("run.trace_every", 0, "must be >= 1").into());
        }
        let [quiet_start, quiet_end] = run.quiet_window_s;
        if !(quiet_start.is_finite() && quiet_end.is_finite() && quiet_start < quiet_end) {
            return Err(ValidationError::new(
                "run.quiet_window_s",
                format!("[{quiet_start}, {quiet_end}]"),
                "start must be below end",
            )
            .into());
        }
        for (index, value) in self.plant.initial.eta.iter().enumerate() {
            validation::finite(&format!("initial.eta[{index}]"), *value)?;
        }
        for (index, value) in self.plant.initial.nu.iter().enumerate() {
            validation::finite(&format!("initial.nu[{index}]"), *value)?;
        }
        self.plant.environment.validate()?;
        validation::positive("plant.inertia_factor", self.plant.vehicle.inertia_factor)?;
        self.autopilot.validate_flight()?;
        Ok(())
    }
}

/// `spec` with its inertia `M` (eq. 3: mass, yaw inertia and added mass alike) times `factor`.
fn scaled_inertia(mut spec: VehicleSpec, factor: f64) -> VehicleSpec {
    if factor != 1.0 {
        spec.mass_kg *= factor;
        spec.yaw_inertia_kg_m2 *= factor;
        let h = &mut spec.hydrodynamics;
        h.x_udot *= factor;
        h.y_vdot *= factor;
        h.n_rdot *= factor;
    }
    spec
}

/// Typed deserialisation that reports the dotted path of the offending key.
pub fn deserialize_table<T: serde::de::DeserializeOwned>(
    table: toml::Table,
    shown_path: &str,
) -> Result<T, ConfigError> {
    serde_path_to_error::deserialize(toml::Value::Table(table)).map_err(|error| {
        let key = error.path().to_string();
        ConfigError::Field {
            path: shown_path.to_string(),
            key: if key == "." {
                "(top level)".to_string()
            } else {
                key
            },
            message: error.into_inner().to_string(),
        }
    })
}

/// Sets `KEY=VALUE` in `table`; the value is read as TOML (`2`, `"sign"`, `[1, 2]`), or as a
/// bare string when it is not valid TOML (`sign`). The key is a dotted path whose steps may
/// index arrays: `mission.items[0].radius_m` or `mission.items.0.radius_m` (an existing item).
pub fn apply_override(table: &mut toml::Table, assignment: &str) -> Result<(), ConfigError> {
    let fail = |message: String| ConfigError::Override {
        assignment: assignment.to_string(),
        message,
    };
    let (key, raw_value) = assignment
        .split_once('=')
        .ok_or_else(|| fail("expected KEY=VALUE".to_string()))?;
    let steps = parse_key(key.trim()).map_err(fail)?;
    let raw_value = raw_value.trim();
    let value = format!("value = {raw_value}")
        .parse::<toml::Table>()
        .ok()
        .and_then(|mut parsed| parsed.remove("value"))
        .unwrap_or_else(|| toml::Value::String(raw_value.to_string()));
    let mut root = toml::Value::Table(std::mem::take(table));
    let placed = place(&mut root, &steps, value);
    if let toml::Value::Table(back) = root {
        *table = back;
    }
    placed.map_err(fail)
}

/// One step of an override's key: a table key or an array index.
#[derive(Debug, Clone, PartialEq, Eq)]
enum KeyStep {
    Key(String),
    Index(usize),
}

/// `a.b[0].c` and `a.b.0.c` into their steps; the message names a bad key.
fn parse_key(key: &str) -> Result<Vec<KeyStep>, String> {
    let bad = || format!("bad key `{key}`");
    let mut steps = Vec::new();
    for part in key.split('.') {
        let (name, mut indices) = part.find('[').map_or((part, ""), |at| part.split_at(at));
        if name.is_empty() {
            return Err(bad());
        }
        steps.push(match name.parse::<usize>() {
            Ok(index) => KeyStep::Index(index),
            Err(_) => KeyStep::Key(name.to_string()),
        });
        while !indices.is_empty() {
            let (index, rest) = indices
                .strip_prefix('[')
                .and_then(|inner| inner.split_once(']'))
                .ok_or_else(bad)?;
            steps.push(KeyStep::Index(index.parse().map_err(|_| bad())?));
            indices = rest;
        }
    }
    Ok(steps)
}

/// The key as the deserialiser's error paths spell it (`mission.items[0].radius_m`).
fn key_path(steps: &[KeyStep]) -> String {
    let mut path = String::new();
    for step in steps {
        match step {
            KeyStep::Key(name) if path.is_empty() => path.push_str(name),
            KeyStep::Key(name) => {
                path.push('.');
                path.push_str(name);
            }
            KeyStep::Index(index) => path.push_str(&format!("[{index}]")),
        }
    }
    path
}

/// Puts `value` at `steps` below `root`, creating missing tables on the way; an array index
/// must name an existing element.
fn place(root: &mut toml::Value, steps: &[KeyStep], value: toml::Value) -> Result<(), String> {
    let Some((last, parents)) = steps.split_last() else {
        return Err("empty key".to_string());
    };
    let mut current = root;
    for (depth, step) in parents.iter().enumerate() {
        let walked = key_path(&steps[..=depth]);
        current = match step {
            KeyStep::Key(name) => table_of(current, &key_path(&steps[..depth]))?
                .entry(name.clone())
                .or_insert_with(|| toml::Value::Table(toml::Table::new())),
            KeyStep::Index(index) => element_of(current, *index, &walked)?,
        };
    }
    let parent = key_path(parents);
    match last {
        KeyStep::Key(name) => {
            table_of(current, &parent)?.insert(name.clone(), value);
        }
        KeyStep::Index(index) => *element_of(current, *index, &key_path(steps))? = value,
    }
    Ok(())
}

fn table_of<'a>(value: &'a mut toml::Value, walked: &str) -> Result<&'a mut toml::Table, String> {
    value
        .as_table_mut()
        .ok_or_else(|| format!("`{walked}` is not a table"))
}

/// Element `index` of the array `value`; `walked` is the key up to and with the index.
fn element_of<'a>(
    value: &'a mut toml::Value,
    index: usize,
    walked: &str,
) -> Result<&'a mut toml::Value, String> {
    let array_key = walked
        .rsplit_once(['[', '.'])
        .map_or(walked, |(key, _)| key);
    let array = value
        .as_array_mut()
        .ok_or_else(|| format!("`{array_key}` is not an array"))?;
    let len = array.len();
    array.get_mut(index).ok_or_else(|| match len {
        0 => format!("no `{walked}`: `{array_key}` is empty"),
        _ => format!(
            "no `{walked}`: `{array_key}` has {len} element(s), indices 0 to {}",
            len - 1
        ),
    })
}

/// A deserialisation error at `key` that an override caused (it set `key`, or a table that
/// holds it, or a value inside `key`), as that override's error: an unknown key with the
/// closest known name when one is obvious. `None`: no override touched `key`.
fn blame_override(overrides: &[String], key: &str, message: &str) -> Option<ConfigError> {
    let within = |outer: &str, inner: &str| {
        inner == outer
            || inner
                .strip_prefix(outer)
                .is_some_and(|rest| rest.starts_with(['.', '[']))
    };
    let assignment = overrides.iter().rev().find(|assignment| {
        let key_part = assignment.split_once('=').map_or("", |(key, _)| key.trim());
        parse_key(key_part)
            .map(|steps| key_path(&steps))
            .is_ok_and(|set| within(key, &set) || within(&set, key))
    })?;
    Some(ConfigError::Override {
        assignment: assignment.clone(),
        message: unknown_key_message(key, message).unwrap_or_else(|| format!("{key}: {message}")),
    })
}

/// serde's "unknown field `x`, expected one of `a`, `b`" as "unknown key `KEY`", with "did you
/// mean" when a known name is within two edits (else the list).
fn unknown_key_message(key: &str, message: &str) -> Option<String> {
    let rest = message.strip_prefix("unknown field `")?;
    let (field, expected) = rest.split_once('`')?;
    let known: Vec<&str> = expected.split('`').skip(1).step_by(2).collect();
    let closest = known
        .iter()
        .map(|name| (strsim::levenshtein(field, name), *name))
        .min()
        .filter(|(distance, _)| *distance <= 2);
    let shown = if key.ends_with(field) {
        key.to_string()
    } else {
        format!("{key}.{field}")
    };
    Some(match closest {
        Some((_, name)) => format!("unknown key `{shown}` (did you mean `{name}`?)"),
        None => format!("unknown key `{shown}`{}", expected.trim_end()),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn override_sets_nested_values_and_parses_toml() {
        let mut table: toml::Table = "[controller]\ngamma = 400.0\n".parse().unwrap();
        apply_override(&mut table, "controller.gamma=2.5").unwrap();
        apply_override(&mut table, "controller.switching=sign").unwrap();
        apply_override(&mut table, "run.dt_s=0.002").unwrap();
        assert_eq!(table["controller"]["gamma"].as_float(), Some(2.5));
        assert_eq!(table["controller"]["switching"].as_str(), Some("sign"));
        assert_eq!(table["run"]["dt_s"].as_float(), Some(0.002));
        assert!(apply_override(&mut table, "controller.gamma.x=1").is_err());
        assert!(apply_override(&mut table, "novalue").is_err());
    }
}
