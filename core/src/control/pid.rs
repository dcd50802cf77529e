//! An earth-frame PID tracker with acceleration feed-forward, the kind of loop ArduSub-style
//! autopilots run: `a = eta_d_ddot - Kp e - Ki int(e) - Kd e_dot`, `tau = M_hat J^T a`.

use nalgebra::Vector3;

use super::{
    ControlError, ControllerConfig, ControllerTelemetry, TrackingError, VehicleState, AXIS_NAMES,
};
use crate::guidance::Reference;
use crate::maths::Wrench;

#[derive(Debug, Clone)]
pub struct PidTracker {
    config: ControllerConfig,
    nominal_inertia: Vector3<f64>,
    integral: Vector3<f64>,
    previous: Option<(f64, Vector3<f64>)>,
    telemetry: ControllerTelemetry,
}

impl PidTracker {
    pub fn new(config: &ControllerConfig, plant_inertia_diag: Vector3<f64>) -> Self {
        PidTracker {
            config: config.clone(),
            nominal_inertia: config.nominal_inertia(&plant_inertia_diag),
            integral: Vector3::zeros(),
            previous: None,
            telemetry: ControllerTelemetry::default(),
        }
    }

    pub fn reset(&mut self) {
        self.integral = Vector3::zeros();
        self.previous = None;
        self.telemetry = ControllerTelemetry::default();
    }

    pub fn reconfigure(&mut self, config: &ControllerConfig, plant_inertia_diag: Vector3<f64>) {
        self.config = config.clone();
        self.nominal_inertia = config.nominal_inertia(&plant_inertia_diag);
    }

    #[inline]
    pub fn telemetry(&self) -> ControllerTelemetry {
        self.telemetry
    }

    #[inline]
    pub fn telemetry_ref(&self) -> &ControllerTelemetry {
        &self.telemetry
    }

    pub fn step(
        &mut self,
        time_s: f64,
        state: &VehicleState,
        reference: &Reference,
    ) -> Result<Wrench, ControlError> {
        if let Some((previous_time_s, previous_error)) = self.previous {
            let dt_s = time_s - previous_time_s;
            if dt_s > 0.0 {
                self.integral += previous_error * dt_s;
            }
        }
        let c = &self.config;
        let tracking = TrackingError::new(state, reference);
        let acceleration = reference.eta_ddot
            - tracking.error * c.pid_kp
            - self.integral * c.pid_ki
            - tracking.error_rate * c.pid_kd;
        let wrench = tracking.wrench(&self.nominal_inertia, &acceleration);
        for axis in 0..3 {
            let value = wrench[axis];
            if !value.is_finite() || value.abs() > c.divergence_limit {
                return Err(ControlError::Diverged {
                    time_s,
                    axis: AXIS_NAMES[axis],
                    quantity: "tau",
                    value,
                });
            }
        }
        self.previous = Some((time_s, tracking.error));
        self.telemetry = ControllerTelemetry {
            sliding_surface: tracking.error_rate + tracking.error * c.lambda,
            adaptive_gain: Vector3::zeros(),
            adaptation_rate: Vector3::zeros(),
            equivalent_control: self.integral,
            wrench,
            tracking_error: tracking.error,
        };
        Ok(wrench)
    }
}
