//! Vehicle descriptions (TOML): rigid body, hydrodynamic derivatives and actuators.

use std::path::Path;

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

// The actuator part of the description is the allocation's input, defined next to it.
pub use crate::allocation::{ActuatorSpec, ThrusterSpec};
use crate::allocation::{Allocation, MAX_THRUSTERS};
use crate::validation::{self, ValidationError};

/// Errors reading or validating a vehicle description.
#[derive(Debug, thiserror::Error)]
pub enum VehicleError {
    #[error("cannot read vehicle file {path}: {error}")]
    Io { path: String, error: std::io::Error },
    #[error("vehicle file {path}: {message}")]
    Parse { path: String, message: String },
    #[error("{0}")]
    Invalid(String),
    #[error(transparent)]
    Value(#[from] ValidationError),
}

/// A vehicle as described in `sim/vehicles/*.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleSpec {
    pub name: String,
    pub mass_kg: f64,
    pub yaw_inertia_kg_m2: f64,
    pub hydrodynamics: Hydrodynamics,
    pub actuator: ActuatorSpec,
    /// How each actuator channel follows its command (absent: at once, the paper's actuator).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub thruster_dynamics: Option<crate::thrusters::ThrusterDynamicsSpec>,
    /// What a motor's normalised output gives as thrust (absent: linear). Read by links that
    /// command motor outputs (ArduSub); HIL commands are thrust fractions already.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub thrust_curve: Option<crate::thrust_curve::ThrustCurve>,
}

/// Hydrodynamic derivatives in SNAME notation (added mass negative, damping negative).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Hydrodynamics {
    pub x_udot: f64,
    pub y_vdot: f64,
    pub n_rdot: f64,
    pub x_u: f64,
    pub y_v: f64,
    pub n_r: f64,
    pub x_uu: f64,
    pub y_vv: f64,
    pub n_rr: f64,
}

impl VehicleSpec {
    pub fn from_file(path: &Path) -> Result<Self, VehicleError> {
        let text = std::fs::read_to_string(path).map_err(|error| VehicleError::Io {
            path: path.display().to_string(),
            error,
        })?;
        let spec: VehicleSpec = toml::from_str(&text).map_err(|error| VehicleError::Parse {
            path: path.display().to_string(),
            message: error.to_string(),
        })?;
        spec.validate()?;
        Ok(spec)
    }

    pub fn validate(&self) -> Result<(), VehicleError> {
        positive("mass_kg", self.mass_kg)?;
        positive("yaw_inertia_kg_m2", self.yaw_inertia_kg_m2)?;
        self.hydrodynamics.validate()?;
        validate_actuator(&self.actuator)?;
        if let Some(dynamics) = &self.thruster_dynamics {
            dynamics
                .validate("vehicle.thruster_dynamics")
                .map_err(VehicleError::Invalid)?;
        }
        if let Some(curve) = &self.thrust_curve {
            curve
                .validate()
                .map_err(|error| VehicleError::Invalid(format!("vehicle.{error}")))?;
        }
        Allocation::from_spec(&self.actuator)
            .map(|_| ())
            .map_err(|error| VehicleError::Invalid(format!("vehicle.actuator: {error}")))
    }

    /// Diagonal of the inertia matrix `M` of eq. (3), rigid body plus added mass:
    /// `m11 = m - X_udot`, `m22 = m - Y_vdot`, `m33 = I_z - N_rdot`.
    pub fn inertia_diag(&self) -> Vector3<f64> {
        let h = &self.hydrodynamics;
        Vector3::new(
            self.mass_kg - h.x_udot,
            self.mass_kg - h.y_vdot,
            self.yaw_inertia_kg_m2 - h.n_rdot,
        )
    }

    /// Number of actuator channels (thrusters, or 3 for the ideal wrench actuator).
    pub fn actuator_count(&self) -> usize {
        match &self.actuator {
            ActuatorSpec::Wrench { .. } => 3,
            ActuatorSpec::Thrusters { thrusters } => thrusters.len(),
        }
    }
}

/// `vehicle.{name}` must be a positive number.
fn positive(name: &str, value: f64) -> Result<(), ValidationError> {
    let rule = "must be a positive number";
    validation::check(&format!("vehicle.{name}"), value, value > 0.0, rule).map(|_| ())
}

/// Each thruster's limits must be positive and its position and angle finite; a wrench
/// actuator's limits positive; 1 to [`MAX_THRUSTERS`] thrusters.
fn validate_actuator(actuator: &ActuatorSpec) -> Result<(), VehicleError> {
    match actuator {
        ActuatorSpec::Wrench {
            max_surge_force_n,
            max_sway_force_n,
            max_yaw_moment_nm,
        } => {
            positive("actuator.max_surge_force_n", *max_surge_force_n)?;
            positive("actuator.max_sway_force_n", *max_sway_force_n)?;
            positive("actuator.max_yaw_moment_nm", *max_yaw_moment_nm)?;
        }
        ActuatorSpec::Thrusters { thrusters } => {
            if thrusters.is_empty() || thrusters.len() > MAX_THRUSTERS {
                return Err(VehicleError::Invalid(format!(
                    "vehicle.actuator.thrusters has {} entries: must be 1 to {}",
                    thrusters.len(),
                    MAX_THRUSTERS
                )));
            }
            for (index, thruster) in thrusters.iter().enumerate() {
                validate_thruster(index, thruster)?;
            }
        }
    }
    Ok(())
}

fn validate_thruster(index: usize, thruster: &ThrusterSpec) -> Result<(), ValidationError> {
    let key = |name: &str| format!("actuator.thrusters[{index}].{name}");
    positive(&key("max_forward_n"), thruster.max_forward_n)?;
    positive(&key("max_reverse_n"), thruster.max_reverse_n)?;
    for (name, value) in [
        ("x_m", thruster.x_m),
        ("y_m", thruster.y_m),
        ("angle_deg", thruster.angle_deg),
    ] {
        validation::finite(&format!("vehicle.{}", key(name)), value)?;
    }
    Ok(())
}

impl Hydrodynamics {
    /// Every derivative finite and <= 0 (added mass and damping oppose the motion).
    pub fn validate(&self) -> Result<(), ValidationError> {
        for (name, value) in [
            ("x_udot", self.x_udot),
            ("y_vdot", self.y_vdot),
            ("n_rdot", self.n_rdot),
            ("x_u", self.x_u),
            ("y_v", self.y_v),
            ("n_r", self.n_r),
            ("x_uu", self.x_uu),
            ("y_vv", self.y_vv),
            ("n_rr", self.n_rr),
        ] {
            let key = format!("vehicle.hydrodynamics.{name}");
            let rule = "must be finite and <= 0 (SNAME sign)";
            validation::check(&key, value, value <= 0.0, rule)?;
        }
        Ok(())
    }
}
