//! The vehicle side of the autopilot as a sans-IO state machine: a state sample in (exactly
//! what the vehicle link carries), a thruster setpoint out. Guidance, the controller and the
//! allocation run here, on the time the state carries; the links and the SITL runner only move
//! these structs.

use nalgebra::Vector3;

use crate::allocation::Allocation;
use crate::control::{ControlError, Controller, ControllerConfig, VehicleState};
use crate::guidance::join::Join;
use crate::guidance::{GuidanceSample, Reference, Trajectory};
use crate::maths::{rotation_from, SinCosGrid, Wrench};

/// Number of actuator channels HIL_ACTUATOR_CONTROLS carries.
pub const CONTROL_CHANNELS: usize = 16;

/// One state sample as the vehicle link carries it. The bundled simulator sends our dialect's
/// AUV_STATE (double-precision pose, time in microseconds) next to the standard ATTITUDE and
/// LOCAL_POSITION_NED; a bridge that only sends the standard pair gives f32 values and ms stamps.
/// The in-process SITL rounds through this struct exactly as AUV_STATE does, so that a socket is
/// the only difference between the transports. (f32 positions would not do for the controller:
/// at 100 m their 7.6 um steps alone add about 7 N/s of total variation to the wrench.)
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StateSample {
    pub time_usec: u64,
    pub north_m: f64,
    pub east_m: f64,
    pub yaw_rad: f64,
    pub north_velocity_m_s: f64,
    pub east_velocity_m_s: f64,
    pub yaw_rate_rad_s: f64,
}

impl StateSample {
    #[inline]
    pub fn time_s(&self) -> f64 {
        self.time_usec as f64 / 1e6
    }

    pub fn is_finite(&self) -> bool {
        [
            self.north_m,
            self.east_m,
            self.north_velocity_m_s,
            self.east_velocity_m_s,
            self.yaw_rad,
            self.yaw_rate_rad_s,
        ]
        .iter()
        .all(|v| v.is_finite())
    }

    /// `eta` and `nu = J(psi)^T [vx, vy, r]` from the sample, `J(psi)` by `SinCosGrid` (the
    /// same bits as the pilot's step, which keeps its grid from sample to sample).
    pub fn vehicle_state(&self) -> VehicleState {
        self.vehicle_state_with_heading(SinCosGrid::new().sin_cos(self.yaw_rad))
    }

    /// As `vehicle_state`, with `(sin psi, cos psi)` of the sample's heading already known.
    #[inline]
    pub fn vehicle_state_with_heading(&self, heading_sin_cos: (f64, f64)) -> VehicleState {
        let (sin, cos) = heading_sin_cos;
        let (north, east) = (self.north_velocity_m_s, self.east_velocity_m_s);
        VehicleState {
            eta_ned: Vector3::new(self.north_m, self.east_m, self.yaw_rad),
            // J(psi)^T of eq. (2) written out (a full 3x3 product would multiply six zeros).
            nu_body: Vector3::new(
                cos * north + sin * east,
                -sin * north + cos * east,
                self.yaw_rate_rad_s,
            ),
            rotation: rotation_from(sin, cos),
        }
    }
}

/// A state time in seconds as the link carries it, whole microseconds (rounded to nearest):
/// the one conversion both ends of the vehicle link and the in-process SITL use.
#[inline]
pub fn time_usec_from_s(time_s: f64) -> u64 {
    round_to_u64(time_s * 1e6)
}

/// `value.round() as u64`, bit for bit, without the call to libm's `round` (baseline x86-64 has
/// no rounding instruction; this runs once per state sample). The cast truncates and
/// saturates; below 2^52 the fraction `value - trunc` is exact, above it `value` is integral.
#[inline]
fn round_to_u64(value: f64) -> u64 {
    let truncated = value as u64;
    if value - truncated as f64 >= 0.5 {
        truncated.saturating_add(1)
    } else {
        truncated
    }
}

/// A thruster setpoint as HIL_ACTUATOR_CONTROLS carries it, plus the wrench it stands for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Setpoint {
    /// The state time it answers, in microseconds.
    pub time_usec: u64,
    /// Normalised thruster commands in [-1, 1].
    pub controls: [f32; CONTROL_CHANNELS],
    /// The wrench the controller asked for (before allocation limits).
    pub wrench: Wrench,
    pub saturated: bool,
    /// The reference the controller tracked for this setpoint (none: no control step ran, the
    /// thrusters are off). The link reports it as POSITION_TARGET_LOCAL_NED, so a plant can
    /// measure the truth against what was flown rather than against a mission it never saw.
    pub reference: Option<Reference>,
}

impl Setpoint {
    /// All thrusters off.
    pub fn zero(time_usec: u64) -> Self {
        Setpoint {
            time_usec,
            controls: [0.0; CONTROL_CHANNELS],
            wrench: Wrench::zeros(),
            saturated: false,
            reference: None,
        }
    }
}

/// What one control step produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutput {
    pub setpoint: Setpoint,
    pub guidance: GuidanceSample,
}

/// Guidance + controller + allocation.
#[derive(Debug, Clone)]
pub struct Pilot {
    pub controller: Controller,
    pub allocation: Allocation,
    plant_inertia_diag: Vector3<f64>,
    trajectory: Trajectory,
    /// Join duration (0 = off); a join is built at the first step on a new trajectory.
    join_time_s: f64,
    join_pending: bool,
    join: Option<Join>,
    /// `sin_cos` of the sample heading and of the reference's path phase, remembered on a grid
    /// from step to step: the two `sin_cos` calls were a tenth of a control step. (Values depend
    /// only on the angles, so a fresh pilot computes the same bits.)
    heading_sin_cos: SinCosGrid,
    phase_sin_cos: SinCosGrid,
}

impl Pilot {
    pub fn new(
        controller_config: &ControllerConfig,
        allocation: Allocation,
        plant_inertia_diag: Vector3<f64>,
        trajectory: Trajectory,
        join_time_s: f64,
    ) -> Self {
        Pilot {
            controller: Controller::new(controller_config, plant_inertia_diag),
            allocation,
            plant_inertia_diag,
            trajectory,
            join_time_s,
            join_pending: join_time_s > 0.0,
            join: None,
            heading_sin_cos: SinCosGrid::new(),
            phase_sin_cos: SinCosGrid::new(),
        }
    }

    pub fn trajectory(&self) -> &Trajectory {
        &self.trajectory
    }

    /// Flies `trajectory` from the next step on, joined from wherever the vehicle then is.
    pub fn set_trajectory(&mut self, trajectory: Trajectory) {
        self.trajectory = trajectory;
        self.join_pending = self.join_time_s > 0.0;
        self.join = None;
    }

    pub fn set_join_time(&mut self, join_time_s: f64) {
        self.join_time_s = join_time_s;
    }

    pub fn plant_inertia_diag(&self) -> Vector3<f64> {
        self.plant_inertia_diag
    }

    /// New gains, effective from the next step.
    pub fn reconfigure(&mut self, config: &ControllerConfig) {
        self.controller.reconfigure(config, self.plant_inertia_diag);
    }

    /// One control step for `sample`, tracking the current trajectory.
    #[inline]
    pub fn step(&mut self, sample: &StateSample) -> Result<StepOutput, ControlError> {
        let time_s = sample.time_s();
        let mut guidance = self.trajectory.sample_with(time_s, &mut self.phase_sin_cos);
        if self.join_pending {
            self.join_pending = false;
            self.start_join(sample, &guidance.reference);
        }
        if let Some(join) = &self.join {
            if time_s < join.end_time_s() {
                guidance.reference = join.apply(time_s, &guidance.reference);
            } else {
                self.join = None;
            }
        }
        // `track` by reference and `guidance` moved into the output only at the end: moving it
        // into `step_with_reference` first copied it while its stores were still in flight.
        let setpoint = self.track(sample, &guidance.reference)?;
        Ok(StepOutput { setpoint, guidance })
    }

    /// The configured join (`join_time_s`) from the vehicle at `sample` onto `reference`; none
    /// when the trajectory is in its own join from the vehicle's motion already (a mission
    /// started from the ground is not joined twice).
    #[cold]
    fn start_join(&mut self, sample: &StateSample, reference: &Reference) {
        let time_s = sample.time_s();
        if self.trajectory.joining_at(time_s) {
            return;
        }
        let state = self.vehicle_state(sample);
        self.join = Some(Join::new(
            time_s,
            self.join_time_s,
            &state.eta_ned,
            &state.nu_body,
            reference,
        ));
    }

    /// One control step tracking a given reference (HOLD, the join, ...).
    #[inline]
    pub fn step_with_reference(
        &mut self,
        sample: &StateSample,
        guidance: GuidanceSample,
    ) -> Result<StepOutput, ControlError> {
        let setpoint = self.track(sample, &guidance.reference)?;
        Ok(StepOutput { setpoint, guidance })
    }

    /// The controller and the allocation for `sample` and `reference`.
    #[inline]
    fn track(
        &mut self,
        sample: &StateSample,
        reference: &Reference,
    ) -> Result<Setpoint, ControlError> {
        let state = self.vehicle_state(sample);
        let wrench = self.controller.step(sample.time_s(), &state, reference)?;
        Ok(Setpoint {
            reference: Some(*reference),
            ..self.setpoint_for(sample.time_usec, &wrench)
        })
    }

    /// The sample's state, with `J(psi)` from the remembered grid.
    #[inline]
    fn vehicle_state(&mut self, sample: &StateSample) -> VehicleState {
        sample.vehicle_state_with_heading(self.heading_sin_cos.sin_cos(sample.yaw_rad))
    }

    /// Allocates `wrench` and packs the commands as the link carries them (f32).
    #[inline]
    pub fn setpoint_for(&self, time_usec: u64, wrench: &Wrench) -> Setpoint {
        let allocated = self.allocation.allocate(wrench);
        let mut controls = [0.0f32; CONTROL_CHANNELS];
        for (channel, command) in controls.iter_mut().zip(allocated.commands.iter()) {
            *channel = *command as f32;
        }
        Setpoint {
            time_usec,
            controls,
            wrench: *wrench,
            saturated: allocated.saturated,
            reference: None,
        }
    }
}

/// The reference a HOLD keeps: the given pose, standing still.
pub fn hold_reference(pose: Vector3<f64>) -> GuidanceSample {
    GuidanceSample {
        reference: Reference::hold(pose),
        mission_index: None,
        finished: true,
    }
}

#[cfg(test)]
mod tests {
    use super::round_to_u64;

    #[test]
    fn round_to_u64_is_round_as_u64() {
        let mut values = vec![
            0.0,
            -0.0,
            0.5,
            1.5,
            2.5,
            0.49999999999999994,
            -0.4,
            -0.5,
            -2.5,
            4503599627370495.5,
            4503599627370497.0,
            9007199254740993.0,
            1.8446744073709552e19,
            3e19,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
        ];
        // State times of a 1 kHz run: n ms in microseconds, as the simulator forms them.
        values.extend((0..200_000u64).map(|n| n as f64 * 0.001 * 1e6));
        values.extend((0..10_000u64).map(|n| n as f64 * 0.37 + 0.25));
        for value in values {
            assert_eq!(round_to_u64(value), value.round() as u64, "{value:e}");
        }
    }
}
