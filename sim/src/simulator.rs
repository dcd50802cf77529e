//! The simulator: a vehicle in its environment, stepped by RK4 with the wrench held over the step.

use nalgebra::Vector3;

use crate::environment::{Environment, EnvironmentConfig};
use crate::model::{current_in_body, rk4_combine, Plant, PlantState};
use crate::thrusters::ThrusterDynamics;
use auvpilot_core::allocation::{Allocation, MAX_THRUSTERS};
use auvpilot_core::maths::{sin_cos_near, wrap_angle_rad, SinCosGrid};
use auvpilot_core::vehicle::{VehicleError, VehicleSpec};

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
    /// Remembers `sin_cos` of the disturbance phase from step to step.
    disturbance_phase: SinCosGrid,
    step_index: u64,
    dt_s: f64,
    /// The vehicle's thruster dynamics (`None`: commands applied at once).
    thrusters: Option<ThrusterDynamics>,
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
            disturbance_phase: SinCosGrid::new(),
            step_index: 0,
            dt_s,
            thrusters: vehicle
                .thruster_dynamics
                .map(|spec| ThrusterDynamics::new(spec, dt_s)),
        })
    }

    /// Simulation time, counted in whole steps so that it never drifts.
    #[inline]
    pub fn time_s(&self) -> f64 {
        self.step_index as f64 * self.dt_s
    }

    pub fn step_index(&self) -> u64 {
        self.step_index
    }

    pub fn dt_s(&self) -> f64 {
        self.dt_s
    }

    /// The thruster dynamics, when the vehicle has them.
    pub fn thrusters(&self) -> Option<&ThrusterDynamics> {
        self.thrusters.as_ref()
    }

    pub fn state(&self) -> &PlantState {
        &self.state
    }

    /// One RK4 step with `wrench_body` held and the disturbance evaluated at the stage times.
    #[inline]
    pub fn step(&mut self, wrench_body: &Vector3<f64>) {
        let dt_s = self.dt_s;
        let half = 0.5 * dt_s;
        let forces = self.environment.disturbance_at_stages_with(
            self.time_s(),
            dt_s,
            &mut self.disturbance_phase,
        );
        // What the stages share: tau + tau_E at the three stage times, and the current (none in
        // still water, the paper's scenario, which then skips its rotation into the body frame).
        let applied = [
            wrench_body + forces[0],
            wrench_body + forces[1],
            wrench_body + forces[2],
        ];
        let current = self.environment.current_ned();
        let current = (current[0] != 0.0 || current[1] != 0.0).then_some(current);
        let state = self.state;
        let (yaw, heading) = (state.eta_ned[2], self.heading_sin_cos);
        // The classical RK4 of `rk4_step`, written out so that the four stage derivatives inline
        // (through `rk4_step`'s closure they stayed calls), each stage heading's (sin, cos) from
        // the step's start by angle addition.
        let stage = |x: &PlantState| sin_cos_near(x.eta_ned[2], yaw, heading);
        let k1 = self.stage_derivative(&state, heading, &applied[0], &current);
        let x2 = state.add_scaled(&k1, half);
        let k2 = self.stage_derivative(&x2, stage(&x2), &applied[1], &current);
        let x3 = state.add_scaled(&k2, half);
        let k3 = self.stage_derivative(&x3, stage(&x3), &applied[1], &current);
        let x4 = state.add_scaled(&k3, dt_s);
        let k4 = self.stage_derivative(&x4, stage(&x4), &applied[2], &current);
        self.state = rk4_combine(&state, [&k1, &k2, &k3, &k4], dt_s);
        self.heading_sin_cos = sin_cos_near(self.state.eta_ned[2], yaw, heading);
        self.environment.advance(dt_s);
        self.step_index += 1;
    }

    /// The plant's derivative at one RK4 stage: `Plant::derivative_with_heading` with the
    /// applied force `tau + tau_E` already summed and the current already known to be zero or not.
    #[inline(always)]
    fn stage_derivative(
        &self,
        stage_state: &PlantState,
        heading_sin_cos: (f64, f64),
        applied_force_body: &Vector3<f64>,
        current_ned: &Option<[f64; 2]>,
    ) -> PlantState {
        let nu_relative = match current_ned {
            None => stage_state.nu_body,
            Some(current) => stage_state.nu_body - current_in_body(heading_sin_cos, current),
        };
        self.plant.derivative_relative(
            stage_state,
            heading_sin_cos,
            &nu_relative,
            applied_force_body,
        )
    }

    /// One step driven by normalised thruster commands, as the vehicle link delivers them.
    /// Returns the wrench actually applied.
    #[inline]
    pub fn step_with_commands(&mut self, commands: &[f32]) -> Vector3<f64> {
        let wrench = match &mut self.thrusters {
            None => self.allocation.wrench_from_commands(commands),
            Some(dynamics) => {
                // The thrust the lagged, dead-banded channels deliver over this step.
                let mut applied = [0.0f32; MAX_THRUSTERS];
                dynamics.step(commands, &mut applied);
                self.allocation
                    .wrench_from_commands(&applied[..self.allocation.channels])
            }
        };
        self.step(&wrench);
        wrench
    }

    /// The sensors' view of the current state, with the configured noise.
    #[inline]
    pub fn measure(&mut self) -> MeasuredState {
        let eta = self.state.eta_ned;
        let nu = self.state.nu_body;
        let (sin, cos) = self.heading_sin_cos;
        // eq. (2): the NED velocity J(psi) nu (the zero entries of J left out).
        let velocity_ned = [cos * nu[0] - sin * nu[1], sin * nu[0] + cos * nu[1], nu[2]];
        let time_s = self.time_s();
        if self.environment.is_noise_free() {
            // The common case, without the six calls that would each return 0.
            return MeasuredState {
                time_s,
                north_m: eta[0],
                east_m: eta[1],
                yaw_rad: wrap_angle_rad(eta[2]),
                north_velocity_m_s: velocity_ned[0],
                east_velocity_m_s: velocity_ned[1],
                yaw_rate_rad_s: velocity_ned[2],
            };
        }
        let noise = self.environment.config().noise.clone();
        let mut draw = |sigma| self.environment.gaussian(sigma);
        MeasuredState {
            time_s,
            north_m: eta[0] + draw(noise.position_m),
            east_m: eta[1] + draw(noise.position_m),
            yaw_rad: wrap_angle_rad(eta[2] + draw(noise.heading_rad)),
            north_velocity_m_s: velocity_ned[0] + draw(noise.velocity_m_s),
            east_velocity_m_s: velocity_ned[1] + draw(noise.velocity_m_s),
            yaw_rate_rad_s: velocity_ned[2] + draw(noise.yaw_rate_rad_s),
        }
    }
}
