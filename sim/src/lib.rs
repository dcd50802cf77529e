//! The plant side of auvpilot: the 3-DOF horizontal-plane AUV model of Zendehdel, Sadati &
//! Ranjbar (2019) eqs. (1)-(13), its thrusters and their allocation, the environment (the paper's
//! disturbance, ocean currents, sensor noise) and the RK4 integrator that steps them.
//!
//! Frames: `eta_ned = [x north m, y east m, psi yaw rad]`, `nu_body = [u m/s, v m/s, r rad/s]`.

pub mod allocation;
pub mod endpoint;
pub mod environment;
pub mod model;
pub mod sensors;
pub mod simulator;
pub mod thrusters;
pub mod vehicle;

pub use allocation::{Allocation, AllocationError, AllocationResult};
pub use environment::{Environment, EnvironmentConfig};
pub use model::{rotation, Plant, PlantState};
pub use simulator::{MeasuredState, Simulator};
pub use thrusters::{ThrusterDynamics, ThrusterDynamicsSpec};
pub use vehicle::{ThrusterSpec, VehicleError, VehicleSpec};

/// A body-frame wrench `[surge force N, sway force N, yaw moment N m]`.
pub type Wrench = nalgebra::Vector3<f64>;

/// Wraps an angle to (-pi, pi].
#[inline]
pub fn wrap_angle_rad(angle_rad: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    // `%` is a call to a software fmod (about 100 instructions). Headings and heading errors
    // are nearly always within two turns, where it has a cheaper exact form: the identity below
    // 2 pi, and one subtraction of 2 pi below 4 pi (exact there, by Sterbenz's lemma).
    let magnitude = angle_rad.abs();
    let mut wrapped = if magnitude < two_pi {
        angle_rad
    } else if magnitude < 2.0 * two_pi {
        angle_rad - two_pi.copysign(angle_rad)
    } else {
        angle_rad % two_pi
    };
    if wrapped <= -std::f64::consts::PI {
        wrapped += two_pi;
    } else if wrapped > std::f64::consts::PI {
        wrapped -= two_pi;
    }
    wrapped
}
