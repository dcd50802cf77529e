//! The autopilot core of auvpilot: everything that decides what the thrusters do, as plain state
//! machines that take a message or a state and a time and return what to send. No sockets, no
//! tasks, no simulator: the edges (service runtime, simulator endpoint, SITL and campaign
//! runners) move these structs over UDP or in process.
//!
//! - [`vehicle`] and [`allocation`]: the vehicle description and the thrust allocation;
//! - [`maths`]: the planar rotation, angle wrapping, cheap exact `(sin, cos)`;
//! - [`guidance`], [`control`], [`pilot`]: reference, controller, state sample in -> setpoint out;
//! - [`vehicle_link`] and [`gcs`]: the sans-IO vehicle link and GCS link, and [`vehicle_side`],
//!   the vehicle side of the service (link, watchdog, pilot, arming and mode) as one state machine;
//! - [`clock`]: the injected monotonic clock the GCS protocol timers and the watchdog read;
//! - [`validation`]: the one configuration error, naming key, value and rule.

pub mod allocation;
pub mod clock;
pub mod control;
pub mod gcs;
pub mod guidance;
pub mod maths;
pub mod nav;
pub mod pilot;
pub mod thrust_curve;
pub mod thrusters;
pub mod validation;
pub mod vehicle;
pub mod vehicle_link;
pub mod vehicle_side;

pub use maths::{wrap_angle_rad, Wrench};
