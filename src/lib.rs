//! auvpilot: a MAVLink autopilot for AUVs that tracks time-parameterised trajectories on the
//! horizontal plane with the dual-layer adaptive sliding-mode controller of Zendehdel, Sadati &
//! Ranjbar (2019).
//!
//! This crate is the edges: the service runtime, the simulator endpoint, the SITL and campaign
//! runners, the reports and the CLI. The autopilot itself (guidance, controllers, allocation,
//! the pilot and the sans-IO link state machines) is the `auvpilot_core` crate, the plant the
//! `auvpilot_sim` crate; code that needs them names those crates (no re-exports here, so every
//! path says which crate a thing lives in).

pub mod ardusub;
pub mod ardusub_standin;
pub mod campaign;
pub mod config;
pub mod endpoint;
pub mod fuzzing;
pub mod identify;
pub mod output;
pub mod runtime;
pub mod service;
pub mod signing;
pub mod sitl;
pub mod state;
pub mod tlog;
pub mod udp_loop;
