//! auvpilot: a MAVLink autopilot for AUVs that tracks time-parameterised trajectories on the
//! horizontal plane with the dual-layer adaptive sliding-mode controller of Zendehdel, Sadati &
//! Ranjbar (2019), and with the improvements of `shared/spec/beyond.md`.

pub mod ardusub;
pub mod campaign;
pub mod clock;
pub mod config;
pub mod control;
pub mod gcs;
pub mod guidance;
pub mod nav;
pub mod pilot;
pub mod service;
pub mod sitl;
pub mod vehicle_link;
