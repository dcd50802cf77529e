//! MISSION_START and DO_SET_MISSION_CURRENT.
//!
//! MISSION_START while the mission is being flown restarts it from `param1` (default 0), joined
//! from the vehicle's current position *and velocity* (see `Trajectory::build_from_motion`), so
//! the vehicle does not brake to a standstill first.

use super::{done, Outcome};
use crate::gcs::modes::FlightMode;
use crate::gcs::{Datagrams, Gcs, Refusal, VehicleControl};

impl Gcs {
    pub(super) fn mission_start(
        &mut self,
        first: f32,
        vehicle: &mut dyn VehicleControl,
        datagrams: &mut Datagrams,
    ) -> Outcome {
        let len = self.mission.mission().len();
        if len == 0 {
            return Err(Refusal::denied("mission start refused: no mission stored"));
        }
        let seq = if first.is_finite() && first >= 0.0 && (first as u32) < u32::from(len) {
            first as u16
        } else {
            0
        };
        let was = self.snapshot.mode;
        vehicle.start_mission(seq)?;
        self.snapshot.mode = FlightMode::Mission;
        self.resume_seq = seq;
        if was != FlightMode::Mission {
            self.mode_changed(datagrams);
        }
        done()
    }

    pub(super) fn set_mission_current(
        &mut self,
        seq: f32,
        vehicle: &mut dyn VehicleControl,
        datagrams: &mut Datagrams,
    ) -> Outcome {
        let len = self.mission.mission().len();
        if !(seq.is_finite() && seq >= 0.0 && (seq as u32) < u32::from(len)) {
            return Err(Refusal::denied(format!(
                "DO_SET_MISSION_CURRENT {seq}: the mission has {len} items"
            )));
        }
        if let Some(event) = self.mission.on_set_current(seq as u16) {
            self.on_mission_event(event, vehicle, datagrams);
        }
        done()
    }
}
