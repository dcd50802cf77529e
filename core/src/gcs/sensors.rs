//! SYS_STATUS's three bit sets (present, enabled, healthy), built from the vehicle snapshot.
//!
//! # The scheme
//!
//! Each part of the vehicle that a ground station may care about is one [`Part`]: a
//! MAV_SYS_STATUS_SENSOR bit with whether it is present, enabled and healthy. A health bit
//! is set unless the part is present *and* failing: a part this vehicle does not have is not
//! a fault (MAVProxy, for one, reads the geofence's health bit whether or not a fence is
//! present, and says "fence breach" when it is clear).
//!
//! | part | bit | present | enabled | healthy |
//! |---|---|---|---|---|
//! | state estimate | AHRS | always | always | a vehicle state came and the loss-of-state failsafe is not active |
//! | thrusters | MOTOR_OUTPUTS | always | armed (outputs live) | no failsafe is zeroing them |
//! | position control | XY_POSITION_CONTROL | always | armed in HOLD or MISSION | no failsafe |
//! | heading control | YAW_POSITION | always | armed in HOLD or MISSION | no failsafe |
//! | arming checks | PREARM_CHECK | always | always | arming would be accepted now |
//!
//! The failsafe state shows as the unhealthy parts above and as HEARTBEAT's
//! `system_status` CRITICAL.
//!
//! To add a part (a navigation filter's health, a geofence, a battery): give
//! [`VehicleSnapshot`] the field it is computed from and push one more [`Part`] in
//! [`parts`]; nothing else changes.

use auvpilot_dialect::auvpilot::MavSysStatusSensor as Bit;

use super::modes::FlightMode;
use super::telemetry::VehicleSnapshot;

/// One part of the vehicle as SYS_STATUS reports it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Part {
    pub bit: Bit,
    pub present: bool,
    pub enabled: bool,
    pub healthy: bool,
}

/// SYS_STATUS's `onboard_control_sensors_{present, enabled, health}`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorBits {
    pub present: Bit,
    pub enabled: Bit,
    pub health: Bit,
}

impl SensorBits {
    pub fn from_parts(parts: &[Part]) -> SensorBits {
        let mut bits = SensorBits {
            present: Bit::empty(),
            enabled: Bit::empty(),
            health: Bit::all(),
        };
        for part in parts {
            bits.present.set(part.bit, part.present);
            bits.enabled.set(part.bit, part.present && part.enabled);
            bits.health.set(part.bit, !part.present || part.healthy);
        }
        bits
    }
}

/// The parts of this vehicle, from the latest snapshot.
pub fn parts(s: &VehicleSnapshot) -> Vec<Part> {
    let estimate_ok = s.state.is_some() && !s.failsafe;
    let controlling = s.armed && s.mode != FlightMode::Manual;
    let part = |bit, enabled, healthy| Part {
        bit,
        present: true,
        enabled,
        healthy,
    };
    vec![
        part(Bit::MAV_SYS_STATUS_AHRS, true, estimate_ok),
        part(
            Bit::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS,
            s.armed,
            !s.failsafe,
        ),
        part(
            Bit::MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL,
            controlling,
            !s.failsafe,
        ),
        part(
            Bit::MAV_SYS_STATUS_SENSOR_YAW_POSITION,
            controlling,
            !s.failsafe,
        ),
        part(Bit::MAV_SYS_STATUS_PREARM_CHECK, true, !s.failsafe),
    ]
}

pub fn sensor_bits(s: &VehicleSnapshot) -> SensorBits {
    SensorBits::from_parts(&parts(s))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pilot::StateSample;

    #[test]
    fn absent_parts_are_healthy_and_present_ones_tell_the_truth() {
        let mut s = VehicleSnapshot::default();
        let bits = sensor_bits(&s);
        // No fence: not present, and not a breach.
        assert!(!bits.present.contains(Bit::MAV_SYS_STATUS_GEOFENCE));
        assert!(bits.health.contains(Bit::MAV_SYS_STATUS_GEOFENCE));
        // No state yet: the estimate is present but not healthy.
        assert!(bits.present.contains(Bit::MAV_SYS_STATUS_AHRS));
        assert!(!bits.health.contains(Bit::MAV_SYS_STATUS_AHRS));
        assert!(!bits
            .enabled
            .contains(Bit::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS));
        s.state = Some(StateSample {
            time_usec: 1,
            north_m: 0.0,
            east_m: 0.0,
            yaw_rad: 0.0,
            north_velocity_m_s: 0.0,
            east_velocity_m_s: 0.0,
            yaw_rate_rad_s: 0.0,
        });
        s.armed = true;
        s.mode = FlightMode::Mission;
        let bits = sensor_bits(&s);
        assert!(bits.health.contains(Bit::MAV_SYS_STATUS_AHRS));
        assert!(bits.enabled.contains(
            Bit::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
                | Bit::MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
        ));
        s.failsafe = true;
        let bits = sensor_bits(&s);
        for bit in [
            Bit::MAV_SYS_STATUS_AHRS,
            Bit::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS,
            Bit::MAV_SYS_STATUS_PREARM_CHECK,
        ] {
            assert!(!bits.health.contains(bit), "{bit:?}");
        }
    }
}
