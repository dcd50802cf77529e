//! auvpilot: a MAVLink autopilot for AUVs that tracks time-parameterised trajectories on the
//! horizontal plane with the dual-layer adaptive sliding-mode controller of Zendehdel, Sadati &
//! Ranjbar (2019).
//!
//! This crate is the edges: the service runtime, the simulator endpoint, the SITL and campaign
//! runners, the reports and the CLI. The autopilot itself (guidance, controllers, allocation,
//! the pilot and the sans-IO link state machines) is the `auvpilot_core` crate, the plant the
//! `auvpilot_sim` crate. The core's modules are re-exported here under their own names.

pub use auvpilot_core::{clock, control, gcs, guidance, nav, pilot, vehicle_link};

pub mod ardusub;
pub mod campaign;
pub mod config;
pub mod endpoint;
pub mod fuzzing;
pub mod output;
pub mod runtime;
pub mod service;
pub mod signing;
pub mod sitl;
pub mod state;
pub mod tlog;
