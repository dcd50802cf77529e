//! The vehicle side of the autopilot as a sans-IO state machine: a state sample in (exactly
//! what the vehicle link carries), a thruster setpoint out. Guidance, the controller and the
//! allocation run here, on the time the state carries; the links and the SITL runner only move
//! these structs.

use nalgebra::Vector3;

use crate::control::{ControlError, Controller, ControllerConfig, VehicleState};
use crate::guidance::join::Join;
use crate::guidance::{GuidanceSample, Reference, Trajectory};
use auvpilot_sim::allocation::Allocation;
use auvpilot_sim::{rotation, MeasuredState, Wrench};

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
    pub fn from_measured(measured: &MeasuredState) -> Self {
        StateSample {
            time_usec: (measured.time_s * 1e6).round() as u64,
            north_m: measured.north_m,
            east_m: measured.east_m,
            yaw_rad: measured.yaw_rad,
            north_velocity_m_s: measured.north_velocity_m_s,
            east_velocity_m_s: measured.east_velocity_m_s,
            yaw_rate_rad_s: measured.yaw_rate_rad_s,
        }
    }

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

    /// `eta` and `nu = J(psi)^T [vx, vy, r]` from the sample.
    pub fn vehicle_state(&self) -> VehicleState {
        let yaw = self.yaw_rad;
        let velocity_ned = Vector3::new(
            self.north_velocity_m_s,
            self.east_velocity_m_s,
            self.yaw_rate_rad_s,
        );
        let rotation = rotation(yaw);
        VehicleState {
            eta_ned: Vector3::new(self.north_m, self.east_m, yaw),
            nu_body: rotation.transpose() * velocity_ned,
            rotation,
        }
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
}

impl Setpoint {
    /// All thrusters off.
    pub fn zero(time_usec: u64) -> Self {
        Setpoint {
            time_usec,
            controls: [0.0; CONTROL_CHANNELS],
            wrench: Wrench::zeros(),
            saturated: false,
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
    pub fn step(&mut self, sample: &StateSample) -> Result<StepOutput, ControlError> {
        let time_s = sample.time_s();
        let mut guidance = self.trajectory.sample(time_s);
        if self.join_pending {
            self.join_pending = false;
            let state = sample.vehicle_state();
            self.join = Some(Join::new(
                time_s,
                self.join_time_s,
                &state.eta_ned,
                &state.nu_body,
                &guidance.reference,
            ));
        }
        if let Some(join) = &self.join {
            if time_s < join.end_time_s() {
                guidance.reference = join.apply(time_s, &guidance.reference);
            } else {
                self.join = None;
            }
        }
        self.step_with_reference(sample, guidance)
    }

    /// One control step tracking a given reference (HOLD, the join, ...).
    pub fn step_with_reference(
        &mut self,
        sample: &StateSample,
        guidance: GuidanceSample,
    ) -> Result<StepOutput, ControlError> {
        let state = sample.vehicle_state();
        let wrench = self
            .controller
            .step(sample.time_s(), &state, &guidance.reference)?;
        Ok(StepOutput {
            setpoint: self.setpoint_for(sample.time_usec, &wrench),
            guidance,
        })
    }

    /// Allocates `wrench` and packs the commands as the link carries them (f32).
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
