//! auvpilot's MAVLink dialect and codec.
//!
//! The dialect module [`auvpilot`] is generated at build time by `mavlink-bindgen` from
//! `auvpilot.xml` (which includes `common.xml`), so it holds every common message plus
//! `AUV_CONTROLLER_STATE` (id 31000) and `AUV_WRENCH_SETPOINT` (id 31001).
//! [`codec`] is the sans-IO encoder / datagram decoder every link uses.

include!(concat!(env!("OUT_DIR"), "/mod.rs"));

pub mod codec;
pub mod foreign;

pub use mavlink_core;
pub mod signing;
