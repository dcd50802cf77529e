//! The plant side of auvpilot: the 3-DOF horizontal-plane AUV model of Zendehdel, Sadati &
//! Ranjbar (2019) eqs. (1)-(13), its thrusters, the environment (the paper's disturbance, ocean
//! currents, sensor noise) and the RK4 integrator that steps them. The vehicle description and
//! the thrust allocation are the autopilot core's (`auvpilot_core`): the plant applies the same
//! allocation the pilot computes with; no autopilot code lives here.
//!
//! Frames: `eta_ned = [x north m, y east m, psi yaw rad]`, `nu_body = [u m/s, v m/s, r rad/s]`.

pub mod environment;
pub mod model;
pub mod sensors;
pub mod simulator;
pub mod thrusters;

pub use auvpilot_core::thrusters::ThrusterDynamicsSpec;
pub use auvpilot_core::vehicle::{ThrusterSpec, VehicleError, VehicleSpec};
pub use environment::{Environment, EnvironmentConfig};
pub use model::{Plant, PlantState};
pub use simulator::{MeasuredState, Simulator};
pub use thrusters::ThrusterDynamics;
