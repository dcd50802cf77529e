//! DO_SET_MODE, DO_SET_STANDARD_MODE and the SET_MODE message.
//!
//! DO_SET_MODE never arms or disarms: MAVSDK's param1 carries its stale idea of the armed bit.
//! How a mode request is read is in [`crate::gcs::modes`], in the numbering of the peer that
//! sent it; a request that names no mode of ours is DENIED with a STATUSTEXT that names the
//! request, the numbering and our modes.

use std::net::SocketAddr;

use auvpilot_dialect::auvpilot::SET_MODE_DATA;

use super::{done, Outcome, DO_SET_MODE};
use crate::gcs::modes::{FlightMode, CUSTOM_MODE_ENABLED};
use crate::gcs::{Datagrams, Gcs, Refusal, VehicleControl};

impl Gcs {
    pub(super) fn do_set_mode(
        &mut self,
        p: &[f32; 7],
        from: SocketAddr,
        vehicle: &mut dyn VehicleControl,
        datagrams: &mut Datagrams,
    ) -> Outcome {
        let mode = self
            .peers
            .numbering(from)
            .from_do_set_mode(p[0], p[1], p[2])
            .map_err(Refusal::denied)?;
        self.switch_mode(mode, vehicle, datagrams)
    }

    pub(super) fn do_set_standard_mode(
        &mut self,
        standard_mode: f32,
        vehicle: &mut dyn VehicleControl,
        datagrams: &mut Datagrams,
    ) -> Outcome {
        let mode = (standard_mode.is_finite() && (0.0..=255.0).contains(&standard_mode))
            .then(|| FlightMode::from_standard_mode(standard_mode as u8))
            .flatten()
            .ok_or_else(|| {
                Refusal::denied(format!(
                    "DO_SET_STANDARD_MODE {standard_mode}: not a standard mode of ours (MISSION 6)"
                ))
            })?;
        self.switch_mode(mode, vehicle, datagrams)
    }

    /// SET_MODE (the message): answered, as ArduPilot does, by a COMMAND_ACK for DO_SET_MODE,
    /// which is what pymavlink scripts that send it wait for.
    pub(in crate::gcs) fn on_set_mode(
        &mut self,
        d: &SET_MODE_DATA,
        from: SocketAddr,
        target: (u8, u8),
        vehicle: &mut dyn VehicleControl,
        datagrams: &mut Datagrams,
    ) {
        let request = format!("SET_MODE {} {}", d.base_mode.bits(), d.custom_mode);
        let numbering = self.peers.numbering(from);
        let outcome = if d.base_mode.bits() & CUSTOM_MODE_ENABLED == 0 {
            Err(Refusal::denied(format!(
                "{request}: base_mode must carry MAV_MODE_FLAG_CUSTOM_MODE_ENABLED (1)"
            )))
        } else {
            match numbering.from_custom_mode(d.custom_mode) {
                Some(mode) => self.switch_mode(mode, vehicle, datagrams),
                None => Err(Refusal::denied(numbering.not_ours(&request))),
            }
        };
        self.acknowledge(DO_SET_MODE, outcome, from, target, datagrams);
    }

    /// Enters `mode` (MISSION resumes the stored mission) and tells every ground station.
    pub(super) fn switch_mode(
        &mut self,
        mode: FlightMode,
        vehicle: &mut dyn VehicleControl,
        datagrams: &mut Datagrams,
    ) -> Outcome {
        let was = self.snapshot.mode;
        self.enter_mode(mode, vehicle)?;
        self.snapshot.mode = mode;
        if was != mode {
            self.mode_changed(datagrams);
        }
        done()
    }
}
