//! The parameter protocol's table, generated from the typed configuration.
//!
//! One table of (name, TOML key, type, getter, setter) over [`Tunables`], which holds the very
//! structs the TOML files parse into. A PARAM_SET applies the setter to a copy and runs the same
//! `validate()` the TOML files go through, so the range a ground station meets is the range a
//! config file meets, with the same message. A test checks that every key of those structs has
//! its parameter (or is listed as not tunable), so the table cannot drift from the TOML.

use auvpilot_dialect::auvpilot::{MavParamType, PARAM_VALUE_DATA};
use serde::{Deserialize, Serialize};

use crate::control::{ControllerConfig, ControllerKind, Switching};
use crate::validation::check;

use super::failsafe::{GcsLinkFailsafe, LinkLossAction};
use super::telemetry::TelemetryRates;

/// Failsafe settings the ground station may change: the loss-of-state timeout (from
/// `vehicle_link.state_timeout_s`) and the GCS link-loss failsafe (`[failsafe]`). Never read
/// from a file as a whole (each part comes from its own table).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct FailsafeSettings {
    /// Zero thrust and CRITICAL when no vehicle state came for this long (wall clock).
    pub state_timeout_s: f64,
    #[serde(flatten)]
    pub link: GcsLinkFailsafe,
}

impl Default for FailsafeSettings {
    fn default() -> Self {
        FailsafeSettings {
            state_timeout_s: 0.5,
            link: GcsLinkFailsafe::default(),
        }
    }
}

impl FailsafeSettings {
    pub fn validate(&self, key: &str) -> Result<(), String> {
        let value = self.state_timeout_s;
        let ok = (0.01..=60.0).contains(&value);
        check(
            &format!("{key}.state_timeout_s"),
            value,
            ok,
            "must be in [0.01, 60]",
        )?;
        self.link.validate(key)
    }
}

/// Everything a ground station may change at run time.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Tunables {
    pub controller: ControllerConfig,
    pub telemetry: TelemetryRates,
    pub failsafe: FailsafeSettings,
}

impl Tunables {
    /// The same checks as the configuration files.
    pub fn validate(&self) -> Result<(), String> {
        self.controller.validate()?;
        self.telemetry.validate("gcs.telemetry")?;
        self.failsafe.validate("failsafe")
    }
}

/// How a value travels. Every parameter is REAL32, integer-valued ones included (with
/// integral values): MAVProxy and ArduPilot's tools cast INT32 values to the float field,
/// MAVSDK and QGC (for a non-ArduPilot autopilot) copy their bytes, and no INT32 encoding
/// satisfies both, whereas a REAL32 reads the same in every client.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ParamKind {
    Real32,
    /// REAL32 on the wire, but only integral values are accepted (an index or a choice).
    Integer,
}

impl ParamKind {
    pub fn wire_type(self) -> MavParamType {
        MavParamType::MAV_PARAM_TYPE_REAL32
    }

    /// The float field's value for `value`.
    pub fn encode(self, value: f64) -> f32 {
        value as f32
    }

    /// The value a float field carries.
    pub fn decode(self, wire: f32) -> f64 {
        f64::from(wire)
    }
}

type Getter = fn(&Tunables) -> f64;
type Setter = fn(&mut Tunables, f64) -> Result<(), String>;

pub struct ParamSpec {
    /// At most 16 characters.
    pub name: &'static str,
    /// The dotted TOML key it stands for.
    pub key: &'static str,
    pub kind: ParamKind,
    pub get: Getter,
    pub set: Setter,
}

macro_rules! real {
    ($name:literal, $section:ident . $field:ident) => {
        ParamSpec {
            name: $name,
            key: concat!(stringify!($section), ".", stringify!($field)),
            kind: ParamKind::Real32,
            get: |t| t.$section.$field,
            set: |t, v| {
                t.$section.$field = v;
                Ok(())
            },
        }
    };
}

/// An enum parameter's value: the variant whose index is `value` (which must be a whole number
/// when `whole`), else `key = value: must be one of 0 (name), 1 (name), ...`.
fn choice<T>(key: &str, value: f64, whole: bool, index: fn(T) -> u8) -> Result<T, String>
where
    T: Copy + strum::VariantArray + Into<&'static str>,
{
    let wanted = (!whole || value.fract() == 0.0).then_some(value as i64);
    let found = T::VARIANTS
        .iter()
        .copied()
        .find(|variant| Some(i64::from(index(*variant))) == wanted);
    found.ok_or_else(|| {
        let choices: Vec<String> = T::VARIANTS
            .iter()
            .map(|variant| format!("{} ({})", index(*variant), (*variant).into()))
            .collect();
        format!("{key} = {value}: must be one of {}", choices.join(", "))
    })
}

fn set_switching(t: &mut Tunables, value: f64) -> Result<(), String> {
    t.controller.switching = choice("controller.switching", value, false, Switching::index)?;
    Ok(())
}

fn set_kind(t: &mut Tunables, value: f64) -> Result<(), String> {
    t.controller.kind = choice("controller.kind", value, false, ControllerKind::index)?;
    Ok(())
}

fn set_link_action(key: &str, value: f64, field: &mut LinkLossAction) -> Result<(), String> {
    *field = choice(key, value, true, LinkLossAction::index)?;
    Ok(())
}

/// Keys deliberately not exposed: a model description, not a gain.
pub const NOT_TUNABLE: [&str; 1] = ["controller.nominal_inertia"];

/// The table. Order is the parameter index: new parameters go at the end, so that the
/// indices a ground station has cached keep their meaning.
pub static PARAMS: [ParamSpec; 39] = [
    ParamSpec {
        name: "CTL_KIND",
        key: "controller.kind",
        kind: ParamKind::Integer,
        get: |t| f64::from(t.controller.kind.index()),
        set: set_kind,
    },
    ParamSpec {
        name: "CTL_SWITCHING",
        key: "controller.switching",
        kind: ParamKind::Integer,
        get: |t| f64::from(t.controller.switching.index()),
        set: set_switching,
    },
    real!("CTL_BOUNDARY", controller.boundary_layer),
    real!("CTL_LAMBDA", controller.lambda),
    real!("CTL_EPSILON", controller.epsilon),
    real!("CTL_DELTA0", controller.delta0),
    real!("CTL_ALPHA", controller.alpha),
    real!("CTL_R0", controller.r0),
    real!("CTL_GAMMA", controller.gamma),
    real!("CTL_FILTER_TAU", controller.filter_time_constant_s),
    real!("CTL_BETA", controller.beta),
    real!("CTL_INIT_GAIN", controller.initial_gain),
    real!("CTL_INIT_RATE", controller.initial_rate),
    real!("CTL_INIT_UEQ", controller.initial_equivalent_control),
    real!("CTL_INTEG_GAIN", controller.integrator_gain),
    real!("CTL_FIXED_GAIN", controller.fixed_gain),
    real!("CTL_PID_KP", controller.pid_kp),
    real!("CTL_PID_KI", controller.pid_ki),
    real!("CTL_PID_KD", controller.pid_kd),
    real!("CTL_INERTIA_FAC", controller.nominal_inertia_factor),
    real!("CTL_DIVERGE_LIM", controller.divergence_limit),
    real!("TEL_LPOS_HZ", telemetry.local_position_hz),
    real!("TEL_ATT_HZ", telemetry.attitude_hz),
    real!("TEL_MCUR_HZ", telemetry.mission_current_hz),
    real!("TEL_SYS_HZ", telemetry.sys_status_hz),
    real!("TEL_CTRL_HZ", telemetry.controller_state_hz),
    real!("FS_STATE_TMO", failsafe.state_timeout_s),
    ParamSpec {
        name: "FS_GCS_TMO",
        key: "failsafe.gcs_timeout_s",
        kind: ParamKind::Real32,
        get: |t| t.failsafe.link.gcs_timeout_s,
        set: |t, v| {
            t.failsafe.link.gcs_timeout_s = v;
            Ok(())
        },
    },
    ParamSpec {
        name: "FS_GCS_ACT",
        key: "failsafe.gcs_action",
        kind: ParamKind::Integer,
        get: |t| f64::from(t.failsafe.link.gcs_action.index()),
        set: |t, v| set_link_action("failsafe.gcs_action", v, &mut t.failsafe.link.gcs_action),
    },
    ParamSpec {
        name: "FS_GCS_ACT_MIS",
        key: "failsafe.gcs_action_mission",
        kind: ParamKind::Integer,
        get: |t| f64::from(t.failsafe.link.gcs_action_mission.index()),
        set: |t, v| {
            set_link_action(
                "failsafe.gcs_action_mission",
                v,
                &mut t.failsafe.link.gcs_action_mission,
            )
        },
    },
    real!("CTL_FT_ERR_GAIN", controller.fftc_error_gain),
    real!("CTL_FT_ERR_EXP", controller.fftc_error_exponent),
    real!("CTL_FT_RATE_GAIN", controller.fftc_rate_gain),
    real!("CTL_FT_RATE_EXP", controller.fftc_rate_exponent),
    real!("CTL_FT_K0", controller.fftc_switching_gain),
    real!("CTL_FT_ADAPT", controller.fftc_adaptation_gain),
    real!("CTL_FT_INIT_K", controller.fftc_initial_bound),
    real!("CTL_FT_BOUNDARY", controller.fftc_boundary_layer),
    real!("CTL_MODEL_FF", controller.model_feedforward),
];

/// Why a PARAM_SET was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamError {
    #[error("{name}: no such parameter")]
    Unknown { name: String },
    #[error("{name}: wrong type {got:?}, the parameter is {expected:?}")]
    WrongType {
        name: &'static str,
        got: MavParamType,
        expected: MavParamType,
    },
    #[error("{name}: {message}")]
    OutOfRange { name: &'static str, message: String },
}

pub fn count() -> u16 {
    PARAMS.len() as u16
}

/// Index of a name as PARAM_REQUEST_READ / PARAM_SET carry it (NUL-padded, up to 16 bytes).
pub fn find(name: &[u8]) -> Option<usize> {
    let end = name.iter().position(|b| *b == 0).unwrap_or(name.len());
    let name = &name[..end];
    PARAMS.iter().position(|p| p.name.as_bytes() == name)
}

/// PARAM_VALUE of parameter `index`.
pub fn value(index: usize, tunables: &Tunables) -> Option<PARAM_VALUE_DATA> {
    let spec = PARAMS.get(index)?;
    let mut id = [0u8; 16];
    id[..spec.name.len()].copy_from_slice(spec.name.as_bytes());
    Some(PARAM_VALUE_DATA {
        param_value: spec.kind.encode((spec.get)(tunables)),
        param_count: count(),
        param_index: index as u16,
        param_id: id.into(),
        param_type: spec.kind.wire_type(),
    })
}

/// Applies a PARAM_SET: type check, setter on a copy, the configuration's validation, and
/// only then the new value. `tunables` is unchanged on error.
pub fn set(
    index: usize,
    wire_value: f32,
    wire_type: MavParamType,
    tunables: &mut Tunables,
) -> Result<(), ParamError> {
    let spec = PARAMS.get(index).ok_or_else(|| ParamError::Unknown {
        name: format!("#{index}"),
    })?;
    if wire_type != spec.kind.wire_type() {
        return Err(ParamError::WrongType {
            name: spec.name,
            got: wire_type,
            expected: spec.kind.wire_type(),
        });
    }
    let value = spec.kind.decode(wire_value);
    if spec.kind == ParamKind::Integer && value.fract() != 0.0 {
        return Err(ParamError::OutOfRange {
            name: spec.name,
            message: format!("{} = {value}: must be a whole number", spec.key),
        });
    }
    let mut candidate = tunables.clone();
    (spec.set)(&mut candidate, value)
        .and_then(|()| candidate.validate())
        .map_err(|message| ParamError::OutOfRange {
            name: spec.name,
            message,
        })?;
    *tunables = candidate;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn keys_of<T: Serialize>(section: &str, value: &T) -> Vec<String> {
        let table = toml::Value::try_from(value).expect("serialises");
        table
            .as_table()
            .expect("a table")
            .keys()
            .map(|k| format!("{section}.{k}"))
            .collect()
    }

    #[test]
    fn every_config_key_has_a_parameter() {
        let controller = ControllerConfig {
            // Serialised only when set.
            nominal_inertia: Some([1.0, 1.0, 1.0]),
            ..ControllerConfig::default()
        };
        let mut keys = keys_of("controller", &controller);
        keys.extend(keys_of("telemetry", &TelemetryRates::default()));
        keys.extend(keys_of("failsafe", &FailsafeSettings::default()));
        let missing: Vec<_> = keys
            .iter()
            .filter(|k| {
                !PARAMS.iter().any(|p| p.key == k.as_str()) && !NOT_TUNABLE.contains(&k.as_str())
            })
            .collect();
        assert!(missing.is_empty(), "keys without a parameter: {missing:?}");
        for p in &PARAMS {
            assert!(p.name.len() <= 16, "{} is longer than 16", p.name);
            assert_eq!(
                PARAMS.iter().filter(|q| q.name == p.name).count(),
                1,
                "{}",
                p.name
            );
        }
    }

    #[test]
    fn values_round_trip_and_validate() {
        let mut tunables = Tunables::default();
        for (index, spec) in PARAMS.iter().enumerate() {
            let v = value(index, &tunables).expect("in range");
            assert_eq!(v.param_index as usize, index);
            assert_eq!(v.param_count, count());
            assert_eq!(find(&<[u8; 16]>::from(v.param_id)), Some(index));
            set(index, v.param_value, v.param_type, &mut tunables)
                .unwrap_or_else(|e| panic!("{}: {e}", spec.name));
        }
    }

    #[test]
    fn out_of_range_and_wrong_type_are_refused() {
        let mut tunables = Tunables::default();
        let alpha = find(b"CTL_ALPHA").unwrap();
        let error = set(
            alpha,
            1.3,
            MavParamType::MAV_PARAM_TYPE_REAL32,
            &mut tunables,
        )
        .unwrap_err();
        assert!(error.to_string().contains("must be in (0, 1)"), "{error}");
        assert_eq!(tunables, Tunables::default());
        let kind = find(b"CTL_KIND\0\0\0").unwrap();
        assert!(matches!(
            set(kind, 2.0, MavParamType::MAV_PARAM_TYPE_INT32, &mut tunables),
            Err(ParamError::WrongType { .. })
        ));
        assert!(set(
            kind,
            9.0,
            MavParamType::MAV_PARAM_TYPE_REAL32,
            &mut tunables
        )
        .is_err());
        let half = set(
            kind,
            1.5,
            MavParamType::MAV_PARAM_TYPE_REAL32,
            &mut tunables,
        )
        .unwrap_err();
        assert!(half.to_string().contains("whole number"), "{half}");
        assert_eq!(tunables, Tunables::default());
        set(
            kind,
            2.0,
            MavParamType::MAV_PARAM_TYPE_REAL32,
            &mut tunables,
        )
        .unwrap();
        assert_eq!(tunables.controller.kind, ControllerKind::Pid);
        assert_eq!(value(kind, &tunables).unwrap().param_value, 2.0);
        // The next free index is fftc's; one past it is refused with every choice listed.
        set(
            kind,
            5.0,
            MavParamType::MAV_PARAM_TYPE_REAL32,
            &mut tunables,
        )
        .unwrap();
        assert_eq!(tunables.controller.kind, ControllerKind::Fftc);
        let past = set(
            kind,
            6.0,
            MavParamType::MAV_PARAM_TYPE_REAL32,
            &mut tunables,
        )
        .unwrap_err();
        assert!(past.to_string().ends_with("2 (pid), 5 (fftc)"), "{past}");
        // An fftc exponent out of its range is refused naming key, value and rule, and
        // nothing changes.
        let before = tunables.clone();
        let exponent = find(b"CTL_FT_RATE_EXP").unwrap();
        let refused = set(
            exponent,
            2.5,
            MavParamType::MAV_PARAM_TYPE_REAL32,
            &mut tunables,
        )
        .unwrap_err();
        assert_eq!(
            refused.to_string(),
            "CTL_FT_RATE_EXP: controller.fftc_rate_exponent = 2.5: must be in (1, 2)"
        );
        assert_eq!(tunables, before);
        // REAL32 values are exact as f32.
        let gamma = find(b"CTL_GAMMA").unwrap();
        set(
            gamma,
            0.35,
            MavParamType::MAV_PARAM_TYPE_REAL32,
            &mut tunables,
        )
        .unwrap();
        assert_eq!(
            value(gamma, &tunables).unwrap().param_value.to_bits(),
            0.35f32.to_bits()
        );
    }
}
