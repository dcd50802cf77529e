//! The campaign file (`missions/campaign_*.toml`): a base scenario, overrides applied to every
//! run, and the lists of variations whose cartesian product is the campaign. Parsed with
//! `deny_unknown_fields`; every check names the key and the value.

use std::collections::HashSet;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::CampaignError;
use crate::config::{apply_override, deserialize_table, LoadedScenario, Scenario};
use auvpilot_core::control::ControllerKind;
use auvpilot_core::validation::{self, ValidationError};
use auvpilot_sim::VehicleSpec;

/// `CAMPAIGN.toml` as written.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CampaignFile {
    pub name: String,
    /// The base scenario, relative to the campaign file.
    pub scenario: PathBuf,
    /// `KEY=VALUE` overrides applied to every run before the variations (as `sitl --set`).
    #[serde(default)]
    pub set: Vec<String>,
    /// The measurement noise at `noise_level = 1` (standard deviations).
    #[serde(default)]
    pub noise: NoiseProfile,
    pub variations: Variations,
}

/// Noise standard deviations at level 1; a run at level `L` gets `L` times each.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NoiseProfile {
    pub position_m: f64,
    pub heading_rad: f64,
    pub velocity_m_s: f64,
    pub yaw_rate_rad_s: f64,
}

impl Default for NoiseProfile {
    /// A DVL-aided INS at 1 kHz, roughly: centimetre position, milliradian heading.
    fn default() -> Self {
        NoiseProfile {
            position_m: 0.01,
            heading_rad: 0.001,
            velocity_m_s: 0.005,
            yaw_rate_rad_s: 0.0005,
        }
    }
}

/// The lists to vary. A key left out keeps the base scenario's value; a key listed must have at
/// least one value.
#[derive(Debug, Clone, PartialEq, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Variations {
    /// Controller names (`dlasmc`, `dlasmc+`, `ci-dlasmc`, `fixed-smc`, `pid`).
    pub controller: Option<Vec<String>>,
    /// The controller's nominal inertia `M_hat` as a multiple of the plant's.
    pub nominal_inertia_factor: Option<Vec<f64>>,
    pub current_speed_m_s: Option<Vec<f64>>,
    /// Direction the water flows towards, clockwise from north.
    pub current_direction_deg: Option<Vec<f64>>,
    /// Amplitude of the paper's disturbance (56) on all three axes: N on surge and sway, N m on yaw.
    pub disturbance_amplitude: Option<Vec<f64>>,
    /// Multiple of `[noise]`; 0 = noise-free.
    pub noise_level: Option<Vec<f64>>,
    /// Probability that a state sample is lost, in [0, 1).
    pub sample_loss_rate: Option<Vec<f64>>,
    pub seed: Option<Vec<u64>>,
    /// Plant models: the vehicle the simulator flies (relative to the scenario file, as its
    /// `[plant] vehicle`) and its inertia factor, each kept from the scenario when left out.
    pub plant: Option<Vec<PlantVariation>>,
    /// Sensor stream rates and latency (ATTITUDE and LOCAL_POSITION_NED).
    pub streams: Option<Vec<StreamsCase>>,
}

/// One plant model of `variations.plant` as written.
#[derive(Debug, Clone, PartialEq, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantVariation {
    pub vehicle: Option<PathBuf>,
    pub inertia_factor: Option<f64>,
}

/// The plant of one run: its vehicle file (`None`: the scenario's plant vehicle) and its
/// inertia factor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlantCase {
    pub vehicle: Option<PathBuf>,
    pub inertia_factor: f64,
}

impl PlantCase {
    /// The vehicle file's stem (`base`: the scenario's), with the factor when not 1.
    pub fn label(&self) -> String {
        let file = self
            .vehicle
            .as_ref()
            .and_then(|path| path.file_stem())
            .map_or_else(
                || "base".to_string(),
                |stem| stem.to_string_lossy().into_owned(),
            );
        if self.inertia_factor == 1.0 {
            file
        } else {
            format!("{file} M x{}", self.inertia_factor)
        }
    }
}

/// The sensor streams of one run: both streams' rates and their common latency.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StreamsCase {
    pub attitude_hz: f64,
    pub local_position_hz: f64,
    /// From sampling to arrival, both streams.
    pub latency_s: f64,
}

impl StreamsCase {
    /// `10/3 Hz 100 ms`.
    pub fn label(&self) -> String {
        format!(
            "{}/{} Hz {} ms",
            self.attitude_hz,
            self.local_position_hz,
            (self.latency_s * 1e3 * 1e6).round() / 1e6
        )
    }
}

/// The variation values of one run (a row's left-hand columns).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunCase {
    pub controller: ControllerKind,
    pub nominal_inertia_factor: f64,
    pub current_speed_m_s: f64,
    pub current_direction_deg: f64,
    /// `[surge N, sway N, yaw N m]`.
    pub disturbance_amplitude: [f64; 3],
    /// `None`: the base scenario's own noise settings (no `noise_level` variation).
    pub noise_level: Option<f64>,
    pub sample_loss_rate: f64,
    pub seed: u64,
    /// `None`: the scenario's plant (no `plant` variation).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plant: Option<PlantCase>,
    /// `None`: the scenario's streams (no `streams` variation).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub streams: Option<StreamsCase>,
}

impl RunCase {
    /// A short human label, e.g. `ci-dlasmc M x1.3 current 0.5 m/s @ 0 deg ...`, with the plant
    /// and the streams when the campaign varies them.
    pub fn label(&self) -> String {
        let mut label = self.base_label();
        if let Some(plant) = &self.plant {
            label.push_str(&format!(" plant {}", plant.label()));
        }
        if let Some(streams) = &self.streams {
            label.push_str(&format!(" streams {}", streams.label()));
        }
        label
    }

    fn base_label(&self) -> String {
        format!(
            "{} M x{} current {} m/s @ {} deg disturbance {} noise {} loss {} seed {}",
            self.controller.name(),
            self.nominal_inertia_factor,
            self.current_speed_m_s,
            self.current_direction_deg,
            amplitude_text(&self.disturbance_amplitude),
            self.noise_level
                .map_or_else(|| "base".to_string(), |level| level.to_string()),
            self.sample_loss_rate,
            self.seed
        )
    }
}

impl RunCase {
    /// Sets the case's values in `scenario` (as parsed, before its checks): each varied
    /// quantity lands in the one field the scenario file would give it. The noise standard
    /// deviations are `noise_level` times `noise`'s, when the campaign varies the level.
    pub fn apply(&self, scenario: &mut Scenario, noise: &NoiseProfile) {
        let controller = &mut scenario.autopilot.controller;
        controller.kind = self.controller;
        controller.nominal_inertia_factor = self.nominal_inertia_factor;
        let environment = &mut scenario.plant.environment;
        environment.current.speed_m_s = self.current_speed_m_s;
        environment.current.direction_deg = self.current_direction_deg;
        environment.disturbance.amplitude = self.disturbance_amplitude;
        environment.seed = self.seed;
        let state = &mut scenario.plant.sensors.state;
        state.sample_loss_rate = self.sample_loss_rate;
        if let Some(level) = self.noise_level {
            state.position_m = level * noise.position_m;
            state.heading_rad = level * noise.heading_rad;
            state.velocity_m_s = level * noise.velocity_m_s;
            state.yaw_rate_rad_s = level * noise.yaw_rate_rad_s;
        }
        if let Some(plant) = &self.plant {
            let vehicle = &mut scenario.plant.vehicle;
            if plant.vehicle.is_some() {
                vehicle.vehicle.clone_from(&plant.vehicle);
            }
            vehicle.inertia_factor = plant.inertia_factor;
        }
        if let Some(streams) = &self.streams {
            // Both streams exist: `validate_streams` checked the base scenario.
            let sensors = &mut scenario.plant.sensors;
            for (stream, rate_hz) in [
                (&mut sensors.attitude, streams.attitude_hz),
                (&mut sensors.local_position, streams.local_position_hz),
            ] {
                if let Some(stream) = stream {
                    stream.rate_hz = rate_hz;
                    stream.latency_s = streams.latency_s;
                }
            }
        }
    }
}

/// `450` when the three axes agree, `150/150/100` otherwise.
pub fn amplitude_text(amplitude: &[f64; 3]) -> String {
    if amplitude[0] == amplitude[1] && amplitude[1] == amplitude[2] {
        amplitude[0].to_string()
    } else {
        format!("{}/{}/{}", amplitude[0], amplitude[1], amplitude[2])
    }
}

/// One run of the campaign: where it sits in the product and its values, which make its
/// scenario from the base ([`RunCase::apply`]).
#[derive(Debug, Clone, PartialEq)]
pub struct RunSpec {
    pub index: usize,
    pub case: RunCase,
}

/// A parsed and checked campaign, expanded into its runs.
#[derive(Debug, Clone)]
pub struct CampaignPlan {
    pub name: String,
    /// The campaign file (or the path named for text given directly).
    pub source: PathBuf,
    pub scenario_path: PathBuf,
    /// The base scenario as parsed, with the campaign's `set` applied and before its checks:
    /// every run applies its case to a copy, then checks it.
    base: Scenario,
    /// The noise at level 1 the cases scale.
    noise: NoiseProfile,
    vehicle: VehicleSpec,
    pub runs: Vec<RunSpec>,
    /// Identifies the campaign in shard parts, so that parts of different campaigns (or of a
    /// changed scenario) are never merged.
    pub fingerprint: String,
    /// The scenario and vehicle alone: tells a part run from an older scenario file from a
    /// part of another campaign.
    pub scenario_fingerprint: String,
    /// When the scenario file was last changed (seconds since 1970), if the system says.
    pub scenario_modified_unix_s: Option<u64>,
}

impl CampaignPlan {
    /// Reads `path`; `extra_overrides` (`auvpilot campaign --set`) come after the file's `set`.
    pub fn load(path: &Path, extra_overrides: &[String]) -> Result<Self, CampaignError> {
        let text = std::fs::read_to_string(path).map_err(|error| CampaignError::Io {
            path: path.display().to_string(),
            error,
        })?;
        Self::load_str(&text, path, extra_overrides)
    }

    /// As `load`, from text; `path` names the source and anchors the scenario path.
    pub fn load_str(
        text: &str,
        path: &Path,
        extra_overrides: &[String],
    ) -> Result<Self, CampaignError> {
        let shown = path.display().to_string();
        let invalid = |message: String| CampaignError::Invalid {
            path: shown.clone(),
            message,
        };
        let file = parse_file(text, &shown, extra_overrides)?;
        let base_dir = path.parent().unwrap_or_else(|| Path::new("."));
        let scenario_path = base_dir.join(&file.scenario);
        let (scenario_text, parsed, base) = load_base(&file, &shown, &scenario_path)?;
        if file.variations.nominal_inertia_factor.is_some()
            && base.scenario.autopilot.controller.nominal_inertia.is_some()
        {
            return Err(invalid(format!(
                "variations.nominal_inertia_factor: the scenario {} sets controller.nominal_inertia, which takes precedence over the factor; remove it to vary the factor",
                scenario_path.display()
            )));
        }
        validate_streams(&file, &base, &scenario_path).map_err(invalid)?;
        let runs = expand(&file, &base).map_err(invalid)?;
        // The vehicle file is not in the scenario text; its parsed form stands for it, and the
        // plant's vehicles' (when the scenario or the campaign gives any) follow it.
        let mut vehicle = format!("{:?}", base.vehicle);
        for plant in plant_vehicles(&file, &shown, &base, &parsed, &scenario_path)? {
            vehicle.push_str(&format!("{plant:?}"));
        }
        let scenario_fingerprint = fingerprint(&[&scenario_text, &vehicle], &[]);
        let assignments: Vec<String> = runs
            .iter()
            .flat_map(|run| case_assignments(&file, &run.case))
            .collect();
        let fingerprint = fingerprint(&[&file.name, &scenario_text, &vehicle], &assignments);
        Ok(CampaignPlan {
            name: file.name,
            source: path.to_path_buf(),
            scenario_modified_unix_s: modified_unix_s(&scenario_path),
            scenario_path,
            base: parsed,
            noise: file.noise,
            vehicle: base.vehicle,
            runs,
            fingerprint,
            scenario_fingerprint,
        })
    }

    /// The scenario of one run, checked.
    pub fn load_run(&self, run: &RunSpec) -> Result<LoadedScenario, CampaignError> {
        let mut scenario = self.base.clone();
        run.case.apply(&mut scenario, &self.noise);
        let scenario =
            scenario
                .checked(&self.scenario_path)
                .map_err(|error| CampaignError::RunConfig {
                    index: run.index,
                    case: run.case.label(),
                    error,
                })?;
        let plant_vehicle = scenario
            .load_plant_vehicle(&self.scenario_path, &self.vehicle)
            .map_err(|error| CampaignError::RunConfig {
                index: run.index,
                case: run.case.label(),
                error,
            })?;
        Ok(LoadedScenario {
            scenario,
            vehicle: self.vehicle.clone(),
            plant_vehicle,
            source: self.scenario_path.clone(),
        })
    }
}

/// The plant vehicles other than the autopilot's: the scenario's `[plant]` one, then each of
/// `variations.plant` (loaded, so that a bad file is named before anything runs).
fn plant_vehicles(
    file: &CampaignFile,
    shown: &str,
    base: &LoadedScenario,
    parsed: &Scenario,
    scenario_path: &Path,
) -> Result<Vec<VehicleSpec>, CampaignError> {
    let mut vehicles = Vec::new();
    if !base.scenario.plant.vehicle.is_same() {
        vehicles.push(base.plant_vehicle.clone());
    }
    for (index, plant) in file.variations.plant.iter().flatten().enumerate() {
        let Some(path) = &plant.vehicle else { continue };
        let mut scenario = parsed.clone();
        scenario.plant.vehicle.vehicle = Some(path.clone());
        let spec = scenario
            .load_plant_vehicle(scenario_path, &base.vehicle)
            .map_err(|error| CampaignError::Invalid {
                path: shown.to_string(),
                message: format!("variations.plant[{index}].vehicle: {error}"),
            })?;
        vehicles.push(spec);
    }
    Ok(vehicles)
}

/// `variations.streams` needs both streams in the base scenario.
fn validate_streams(
    file: &CampaignFile,
    base: &LoadedScenario,
    scenario_path: &Path,
) -> Result<(), String> {
    let sensors = &base.scenario.plant.sensors;
    if file.variations.streams.is_some()
        && (sensors.attitude.is_none() || sensors.local_position.is_none())
    {
        return Err(format!(
            "variations.streams: the scenario {} has no [sensors.attitude] and \
             [sensors.local_position] whose rates to vary",
            scenario_path.display()
        ));
    }
    Ok(())
}

/// The campaign file's text parsed and checked, `extra_overrides` appended to its `set`.
fn parse_file(
    text: &str,
    shown: &str,
    extra_overrides: &[String],
) -> Result<CampaignFile, CampaignError> {
    let table: toml::Table =
        text.parse()
            .map_err(|error: toml::de::Error| CampaignError::Syntax {
                path: shown.to_string(),
                message: error.to_string(),
            })?;
    let mut file: CampaignFile = deserialize_table(table, shown)?;
    file.set.extend(extra_overrides.iter().cloned());
    file.validate().map_err(|message| CampaignError::Invalid {
        path: shown.to_string(),
        message,
    })?;
    Ok(file)
}

/// The base scenario's text, the scenario with the base overrides, and it checked with its
/// vehicle. The overrides are checked on their own first, so that a bad `set` entry is reported
/// as such and not as a failure of the first run.
fn load_base(
    file: &CampaignFile,
    shown: &str,
    scenario_path: &Path,
) -> Result<(String, Scenario, LoadedScenario), CampaignError> {
    let scenario_text =
        std::fs::read_to_string(scenario_path).map_err(|error| CampaignError::Io {
            path: scenario_path.display().to_string(),
            error,
        })?;
    let scenario_error = |error| CampaignError::Scenario {
        campaign: shown.to_string(),
        error,
    };
    let parsed =
        Scenario::parse(&scenario_text, scenario_path, &file.set).map_err(scenario_error)?;
    let scenario = parsed
        .clone()
        .checked(scenario_path)
        .map_err(scenario_error)?;
    let vehicle = parsed.load_vehicle(scenario_path).map_err(scenario_error)?;
    let plant_vehicle = scenario
        .load_plant_vehicle(scenario_path, &vehicle)
        .map_err(scenario_error)?;
    let base = LoadedScenario {
        scenario,
        vehicle,
        plant_vehicle,
        source: scenario_path.to_path_buf(),
    };
    Ok((scenario_text, parsed, base))
}

/// When the file was last modified, in whole seconds since the Unix epoch.
fn modified_unix_s(path: &Path) -> Option<u64> {
    std::fs::metadata(path)
        .and_then(|metadata| metadata.modified())
        .ok()
        .and_then(|time| time.duration_since(std::time::UNIX_EPOCH).ok())
        .map(|age| age.as_secs())
}

impl CampaignFile {
    fn validate(&self) -> Result<(), String> {
        self.validate_name()?;
        for assignment in &self.set {
            // The same parser the runs use, on a scratch table: reports `set` entries that are
            // not KEY=VALUE before anything else.
            apply_override(&mut toml::Table::new(), assignment)
                .map_err(|error| format!("set: {error}"))?;
        }
        let p = &self.noise;
        for (key, value) in [
            ("noise.position_m", p.position_m),
            ("noise.heading_rad", p.heading_rad),
            ("noise.velocity_m_s", p.velocity_m_s),
            ("noise.yaw_rate_rad_s", p.yaw_rate_rad_s),
        ] {
            validation::non_negative(key, value)?;
        }
        self.validate_controllers()?;
        self.validate_numeric()?;
        self.validate_plant_and_streams()?;
        if let Some(seeds) = &self.variations.seed {
            non_empty("seed", seeds)?;
            no_duplicates("seed", seeds.iter().map(|seed| seed.to_string()))?;
        }
        Ok(())
    }

    fn validate_name(&self) -> Result<(), String> {
        // The name is also the default output directory's last component.
        let name_ok = !self.name.is_empty()
            && self
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))
            && !self.name.starts_with('.');
        if !name_ok {
            return Err(format!(
                "name = {:?}: use letters, digits, '-', '_' and '.' (not first)",
                self.name
            ));
        }
        Ok(())
    }

    /// Each listed controller is known, and listed once.
    fn validate_controllers(&self) -> Result<(), String> {
        if let Some(names) = &self.variations.controller {
            non_empty("controller", names)?;
            for (index, name) in names.iter().enumerate() {
                if ControllerKind::from_name(name).is_none() {
                    return Err(ValidationError::new(
                        format!("variations.controller[{index}]"),
                        format!("\"{name}\""),
                        format!("unknown controller (known: {})", ControllerKind::names()),
                    )
                    .into());
                }
            }
            no_duplicates("controller", names.iter().map(|name| name.to_string()))?;
        }
        Ok(())
    }

    /// Each numeric list is non-empty, its values keep their key's rule, none is listed twice.
    fn validate_numeric(&self) -> Result<(), String> {
        let v = &self.variations;
        let numeric: [NumericCheck; 6] = [
            (
                "nominal_inertia_factor",
                &v.nominal_inertia_factor,
                validation::positive,
            ),
            (
                "current_speed_m_s",
                &v.current_speed_m_s,
                validation::non_negative,
            ),
            (
                "current_direction_deg",
                &v.current_direction_deg,
                validation::finite,
            ),
            (
                "disturbance_amplitude",
                &v.disturbance_amplitude,
                validation::non_negative,
            ),
            ("noise_level", &v.noise_level, validation::non_negative),
            ("sample_loss_rate", &v.sample_loss_rate, |key, value| {
                validation::check(key, value, (0.0..1.0).contains(&value), "must be in [0, 1)")
            }),
        ];
        for (key, values, check) in numeric {
            let Some(values) = values else { continue };
            non_empty(key, values)?;
            for (index, value) in values.iter().enumerate() {
                check(&format!("variations.{key}[{index}]"), *value)?;
            }
            no_duplicates(key, values.iter().map(|value| value.to_string()))?;
        }
        Ok(())
    }
}

impl CampaignFile {
    /// Each plant model's factor is positive and the streams' rates too; neither list is
    /// empty nor lists an entry twice.
    fn validate_plant_and_streams(&self) -> Result<(), String> {
        let v = &self.variations;
        if let Some(plants) = &v.plant {
            non_empty("plant", plants)?;
            for (index, plant) in plants.iter().enumerate() {
                if let Some(factor) = plant.inertia_factor {
                    let key = format!("variations.plant[{index}].inertia_factor");
                    validation::positive(&key, factor)?;
                }
            }
            no_duplicates("plant", plants.iter().map(|plant| format!("{plant:?}")))?;
        }
        if let Some(streams) = &v.streams {
            non_empty("streams", streams)?;
            for (index, case) in streams.iter().enumerate() {
                let key = |name: &str| format!("variations.streams[{index}].{name}");
                validation::positive(&key("attitude_hz"), case.attitude_hz)?;
                validation::positive(&key("local_position_hz"), case.local_position_hz)?;
                validation::non_negative(&key("latency_s"), case.latency_s)?;
            }
            no_duplicates("streams", streams.iter().map(|case| case.label()))?;
        }
        Ok(())
    }
}

/// A numeric variation's key, its list, and the check each value must pass.
type NumericCheck<'a> = (
    &'static str,
    &'a Option<Vec<f64>>,
    fn(&str, f64) -> Result<f64, ValidationError>,
);

fn non_empty<T>(key: &str, values: &[T]) -> Result<(), String> {
    if values.is_empty() {
        Err(format!(
            "variations.{key} = []: list at least one value, or leave the key out to keep the scenario's value"
        ))
    } else {
        Ok(())
    }
}

/// A value listed twice would run the same case twice under two row numbers: a typo, surely.
fn no_duplicates(key: &str, values: impl Iterator<Item = String>) -> Result<(), String> {
    let mut seen = HashSet::new();
    for (index, value) in values.enumerate() {
        if !seen.insert(value.clone()) {
            return Err(format!("variations.{key}[{index}] = {value}: listed twice"));
        }
    }
    Ok(())
}

/// The values each varied key takes (the scenario's own where the campaign does not vary it).
struct Axes {
    controllers: Vec<ControllerKind>,
    inertia: Vec<f64>,
    speeds: Vec<f64>,
    directions: Vec<f64>,
    amplitudes: Vec<[f64; 3]>,
    noise_levels: Vec<Option<f64>>,
    losses: Vec<f64>,
    seeds: Vec<u64>,
    plants: Vec<Option<PlantCase>>,
    streams: Vec<Option<StreamsCase>>,
}

impl Axes {
    fn of(file: &CampaignFile, base: &LoadedScenario) -> Self {
        let s = &base.scenario;
        let environment = &s.plant.environment;
        let v = &file.variations;
        let pick = |list: &Option<Vec<f64>>, base_value: f64| {
            list.clone().unwrap_or_else(|| vec![base_value])
        };
        Axes {
            controllers: match &v.controller {
                // Every name was checked in `CampaignFile::validate`.
                Some(names) => names
                    .iter()
                    .filter_map(|name| ControllerKind::from_name(name))
                    .collect(),
                None => vec![s.autopilot.controller.kind],
            },
            inertia: pick(
                &v.nominal_inertia_factor,
                s.autopilot.controller.nominal_inertia_factor,
            ),
            speeds: pick(&v.current_speed_m_s, environment.current.speed_m_s),
            directions: pick(&v.current_direction_deg, environment.current.direction_deg),
            amplitudes: match &v.disturbance_amplitude {
                Some(list) => list.iter().map(|a| [*a; 3]).collect(),
                None => vec![environment.disturbance.amplitude],
            },
            noise_levels: match &v.noise_level {
                Some(list) => list.iter().copied().map(Some).collect(),
                None => vec![None],
            },
            losses: pick(&v.sample_loss_rate, environment.noise.sample_loss_rate),
            seeds: v.seed.clone().unwrap_or_else(|| vec![environment.seed]),
            plants: match &v.plant {
                Some(list) => list
                    .iter()
                    .map(|plant| {
                        Some(PlantCase {
                            vehicle: plant.vehicle.clone(),
                            inertia_factor: plant
                                .inertia_factor
                                .unwrap_or(s.plant.vehicle.inertia_factor),
                        })
                    })
                    .collect(),
                None => vec![None],
            },
            streams: match &v.streams {
                Some(list) => list.iter().copied().map(Some).collect(),
                None => vec![None],
            },
        }
    }

    /// How many values each key takes, the controller first (the plant and the streams
    /// after it, so that a campaign without them keeps its run order).
    fn lens(&self) -> [usize; 10] {
        [
            self.controllers.len(),
            self.plants.len(),
            self.streams.len(),
            self.inertia.len(),
            self.speeds.len(),
            self.directions.len(),
            self.amplitudes.len(),
            self.noise_levels.len(),
            self.losses.len(),
            self.seeds.len(),
        ]
    }

    /// Combination `index`, counted as a mixed-radix number whose last digit (the seed's) is
    /// the fastest-changing.
    fn case(&self, index: usize) -> RunCase {
        let lens = self.lens();
        let mut rest = index;
        let mut place = |axis: usize| {
            let digit = rest % lens[axis];
            rest /= lens[axis];
            digit
        };
        let seed = self.seeds[place(9)];
        let sample_loss_rate = self.losses[place(8)];
        let noise_level = self.noise_levels[place(7)];
        let disturbance_amplitude = self.amplitudes[place(6)];
        let current_direction_deg = self.directions[place(5)];
        let current_speed_m_s = self.speeds[place(4)];
        let nominal_inertia_factor = self.inertia[place(3)];
        let streams = self.streams[place(2)];
        let plant = self.plants[place(1)].clone();
        RunCase {
            controller: self.controllers[place(0)],
            nominal_inertia_factor,
            current_speed_m_s,
            current_direction_deg,
            disturbance_amplitude,
            noise_level,
            sample_loss_rate,
            seed,
            plant,
            streams,
        }
    }
}

/// Every combination, the controller outermost and the seed innermost, so that the rows of one
/// controller are contiguous and in the same case order for each controller.
fn expand(file: &CampaignFile, base: &LoadedScenario) -> Result<Vec<RunSpec>, String> {
    let axes = Axes::of(file, base);
    let total = axes
        .lens()
        .iter()
        .try_fold(1usize, |product, n| product.checked_mul(*n));
    let Some(total) = total else {
        return Err("variations: the number of combinations overflows".to_string());
    };
    let runs = (0..total)
        .map(|index| RunSpec {
            index,
            case: axes.case(index),
        })
        .collect();
    Ok(runs)
}

/// `{:?}` prints an f64 so that it reads back as a TOML float (`1.0`, `1e-7`), never as an integer.
fn float(value: f64) -> String {
    format!("{value:?}")
}

/// The base `set`, then the case's values, as the `KEY=VALUE` assignments they stand for: the
/// text the campaign's fingerprint is computed over (never parsed back; runs apply the case
/// typed). The text is fixed so that fingerprints stay the same across releases, and values the
/// campaign does not vary are in it too (the base scenario's own).
fn case_assignments(file: &CampaignFile, case: &RunCase) -> Vec<String> {
    let mut overrides = file.set.clone();
    let [a0, a1, a2] = case.disturbance_amplitude;
    overrides.extend([
        format!("controller.kind=\"{}\"", case.controller.name()),
        format!(
            "controller.nominal_inertia_factor={}",
            float(case.nominal_inertia_factor)
        ),
        format!(
            "environment.current.speed_m_s={}",
            float(case.current_speed_m_s)
        ),
        format!(
            "environment.current.direction_deg={}",
            float(case.current_direction_deg)
        ),
        format!(
            "environment.disturbance.amplitude=[{}, {}, {}]",
            float(a0),
            float(a1),
            float(a2)
        ),
        format!(
            "sensors.state.sample_loss_rate={}",
            float(case.sample_loss_rate)
        ),
        format!("environment.seed={}", case.seed),
    ]);
    if let Some(plant) = &case.plant {
        if let Some(vehicle) = &plant.vehicle {
            overrides.push(format!("plant.vehicle={:?}", vehicle.display().to_string()));
        }
        overrides.push(format!(
            "plant.inertia_factor={}",
            float(plant.inertia_factor)
        ));
    }
    if let Some(streams) = &case.streams {
        for stream in ["attitude", "local_position"] {
            overrides.push(format!(
                "sensors.{stream}.latency_s={}",
                float(streams.latency_s)
            ));
        }
        overrides.extend([
            format!("sensors.attitude.rate_hz={}", float(streams.attitude_hz)),
            format!(
                "sensors.local_position.rate_hz={}",
                float(streams.local_position_hz)
            ),
        ]);
    }
    if let Some(level) = case.noise_level {
        let p = &file.noise;
        overrides.extend([
            format!("sensors.state.position_m={}", float(level * p.position_m)),
            format!("sensors.state.heading_rad={}", float(level * p.heading_rad)),
            format!(
                "sensors.state.velocity_m_s={}",
                float(level * p.velocity_m_s)
            ),
            format!(
                "sensors.state.yaw_rate_rad_s={}",
                float(level * p.yaw_rate_rad_s)
            ),
        ]);
    }
    overrides
}

/// FNV-1a (64 bit) over the name, the scenario, the vehicle and every run's assignments: stable
/// across platforms and releases, unlike `std`'s hasher, and needs no dependency.
fn fingerprint(texts: &[&str], assignments: &[String]) -> String {
    let mut hash: u64 = 0xcbf2_9ce4_8422_2325;
    let mut feed = |bytes: &[u8]| {
        for byte in bytes {
            hash ^= u64::from(*byte);
            hash = hash.wrapping_mul(0x0000_0100_0000_01b3);
        }
        // A separator, so that ("ab", "c") and ("a", "bc") differ.
        hash ^= 0xff;
        hash = hash.wrapping_mul(0x0000_0100_0000_01b3);
    };
    for text in texts {
        feed(text.as_bytes());
    }
    for assignment in assignments {
        feed(assignment.as_bytes());
    }
    format!("{hash:016x}")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write_campaign(dir: &Path, variations: &str) -> PathBuf {
        let scenario = Path::new(env!("CARGO_MANIFEST_DIR")).join("missions/paper_circle.toml");
        let text = format!(
            "name = \"t\"\nscenario = {:?}\nset = [\"run.duration_s=1\", \"run.metric_start_s=0.5\"]\n[variations]\n{variations}\n",
            scenario.display().to_string()
        );
        let path = dir.join("campaign.toml");
        std::fs::write(&path, text).unwrap();
        path
    }

    #[test]
    fn product_order_and_overrides() {
        let dir = tempfile::tempdir().unwrap();
        let path = write_campaign(
            dir.path(),
            "controller = [\"dlasmc\", \"ci-dlasmc\"]\nseed = [1, 2]\nnoise_level = [0.0, 2.0]",
        );
        let plan = CampaignPlan::load(&path, &[]).unwrap();
        assert_eq!(plan.runs.len(), 8);
        assert_eq!(plan.runs[0].case.controller, ControllerKind::Dlasmc);
        assert_eq!(plan.runs[1].case.seed, 2);
        assert_eq!(plan.runs[2].case.noise_level, Some(2.0));
        assert_eq!(plan.runs[4].case.controller, ControllerKind::CiDlasmc);
        let loaded = plan.load_run(&plan.runs[7]).unwrap();
        assert_eq!(loaded.scenario.plant.environment.seed, 2);
        assert_eq!(loaded.scenario.plant.environment.noise.position_m, 0.02);
        assert_eq!(loaded.scenario.run.duration_s, 1.0);
        // Not varied: the base scenario's own values.
        assert_eq!(plan.runs[0].case.disturbance_amplitude, [150.0; 3]);
        assert_eq!(plan.runs[0].case.nominal_inertia_factor, 1.0);
    }

    /// Every law is a campaign variation, fftc (the paper's comparator class) included: the
    /// run's scenario flies it.
    #[test]
    fn fftc_is_a_controller_variation() {
        let dir = tempfile::tempdir().unwrap();
        let path = write_campaign(dir.path(), "controller = [\"pid\", \"fftc\"]");
        let plan = CampaignPlan::load(&path, &[]).unwrap();
        assert_eq!(plan.runs.len(), 2);
        assert_eq!(plan.runs[1].case.controller, ControllerKind::Fftc);
        let loaded = plan.load_run(&plan.runs[1]).unwrap();
        assert_eq!(
            loaded.scenario.autopilot.controller.kind,
            ControllerKind::Fftc
        );
    }

    #[test]
    fn bad_values_are_named() {
        let dir = tempfile::tempdir().unwrap();
        for (variations, expected) in [
            (
                "controller = [\"dlasmc\", \"lqr\"]",
                "variations.controller[1] = \"lqr\"",
            ),
            ("seed = []", "variations.seed = []"),
            (
                "sample_loss_rate = [0.0, -0.1]",
                "variations.sample_loss_rate[1] = -0.1",
            ),
            ("seed = [1, 1]", "variations.seed[1] = 1: listed twice"),
            ("sead = [1]", "sead"),
        ] {
            let path = write_campaign(dir.path(), variations);
            let error = CampaignPlan::load(&path, &[]).unwrap_err().to_string();
            assert!(error.contains(expected), "{variations}: {error}");
        }
    }
}
