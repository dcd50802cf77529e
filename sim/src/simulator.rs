//! The simulator: a vehicle in its environment, stepped by RK4 with the wrench held over the step.

use nalgebra::Vector3;

use crate::allocation::Allocation;
use crate::environment::{Environment, EnvironmentConfig};
use crate::model::{rk4_step, rotation_from, sin_cos_near, Plant, PlantState, RkStage};
use crate::vehicle::{VehicleError, VehicleSpec};

/// What the sensors report: NED position and velocity, heading and yaw rate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MeasuredState {
    pub time_s: f64,
    pub north_m: f64,
    pub east_m: f64,
    pub yaw_rad: f64,
    pub north_velocity_m_s: f64,
    pub east_velocity_m_s: f64,
    pub yaw_rate_rad_s: f64,
}

#[derive(Debug, Clone)]
pub struct Simulator {
    pub plant: Plant,
    pub allocation: Allocation,
    pub environment: Environment,
    state: PlantState,
    /// `(sin, cos)` of the state's heading, kept with the state.
    heading_sin_cos: (f64, f64),
    step_index: u64,
    dt_s: f64,
}

impl Simulator {
    pub fn new(
        vehicle: &VehicleSpec,
        environment: EnvironmentConfig,
        initial: PlantState,
        dt_s: f64,
    ) -> Result<Self, VehicleError> {
        let allocation = Allocation::from_spec(&vehicle.actuator)
            .map_err(|error| VehicleError::Invalid(format!("vehicle.actuator: {error}")))?;
        Ok(Simulator {
            plant: Plant::from_spec(vehicle),
            allocation,
            environment: Environment::new(environment),
            state: initial,
            heading_sin_cos: initial.eta_ned[2].sin_cos(),
            step_index: 0,
            dt_s,
        })
    }

    /// Simulation time, counted in whole steps so that it never drifts.
    pub fn time_s(&self) -> f64 {
        self.step_index as f64 * self.dt_s
    }

    pub fn step_index(&self) -> u64 {
        self.step_index
    }

    pub fn dt_s(&self) -> f64 {
        self.dt_s
    }

    pub fn state(&self) -> &PlantState {
        &self.state
    }

    /// One RK4 step with `wrench_body` held and the disturbance evaluated at the stage times.
    pub fn step(&mut self, wrench_body: &Vector3<f64>) {
        let time_s = self.time_s();
        let current = self.environment.current_ned();
        let plant = self.plant;
        let forces = self.environment.disturbance_at_stages(time_s, self.dt_s);
        let base_yaw = self.state.eta_ned[2];
        let base = self.heading_sin_cos;
        self.state = rk4_step(&self.state, self.dt_s, |stage, stage_state| {
            let force = match stage {
                RkStage::Start => &forces[0],
                RkStage::Middle => &forces[1],
                RkStage::End => &forces[2],
            };
            let heading = sin_cos_near(stage_state.eta_ned[2], base_yaw, base);
            plant.derivative_with_heading(stage_state, heading, wrench_body, force, &current)
        });
        self.heading_sin_cos = sin_cos_near(self.state.eta_ned[2], base_yaw, base);
        self.environment.advance(self.dt_s);
        self.step_index += 1;
    }

    /// One step driven by normalised thruster commands, as the vehicle link delivers them.
    /// Returns the wrench actually applied.
    pub fn step_with_commands(&mut self, commands: &[f32]) -> Vector3<f64> {
        let wrench = self.allocation.wrench_from_commands(commands);
        self.step(&wrench);
        wrench
    }

    /// The sensors' view of the current state, with the configured noise.
    pub fn measure(&mut self) -> MeasuredState {
        let noise = self.environment.config().noise.clone();
        let eta = self.state.eta_ned;
        let (sin, cos) = self.heading_sin_cos;
        let velocity_ned = rotation_from(sin, cos) * self.state.nu_body;
        let mut draw = |sigma| self.environment.gaussian(sigma);
        MeasuredState {
            time_s: self.step_index as f64 * self.dt_s,
            north_m: eta[0] + draw(noise.position_m),
            east_m: eta[1] + draw(noise.position_m),
            yaw_rad: crate::wrap_angle_rad(eta[2] + draw(noise.heading_rad)),
            north_velocity_m_s: velocity_ned[0] + draw(noise.velocity_m_s),
            east_velocity_m_s: velocity_ned[1] + draw(noise.velocity_m_s),
            yaw_rate_rad_s: velocity_ned[2] + draw(noise.yaw_rate_rad_s),
        }
    }
}
