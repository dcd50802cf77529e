//! COMPONENT_ARM_DISARM: param1 1 arms (refused while a failsafe is active), 0 disarms.

use super::{done, Outcome};
use crate::gcs::{Gcs, Refusal, VehicleControl};

impl Gcs {
    pub(super) fn arm_disarm(&mut self, arm: f32, vehicle: &mut dyn VehicleControl) -> Outcome {
        let armed = if arm == 1.0 {
            true
        } else if arm == 0.0 {
            false
        } else {
            return Err(Refusal::denied(format!(
                "ARM_DISARM: param1 = {arm}: must be 0 or 1"
            )));
        };
        vehicle.set_armed(armed)?;
        self.snapshot.armed = armed;
        done()
    }
}
