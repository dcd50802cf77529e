//! The sliding-mode family: the paper's dual-layer adaptive SMC (eqs. (14)-(43)), its two
//! improvements of `docs/controller.md` (implicit first layer; conditional integrator) and
//! the fixed-gain SMC. One struct, since they share the surface, the wrench mapping and the
//! discretisation; the kind selects the gain law.

use nalgebra::Vector3;

use super::{
    sign, ControlError, ControllerConfig, ControllerKind, ControllerTelemetry, Divisor, Switching,
    TrackingError, VehicleState,
};
use crate::guidance::Reference;
use crate::maths::Wrench;

#[derive(Debug, Clone)]
pub struct AdaptiveSmc {
    config: ControllerConfig,
    nominal_inertia: Vector3<f64>,
    /// `phi` and `tau_f` as divisors (see `Divisor`).
    boundary_layer: Divisor,
    filter_time_constant: Divisor,
    /// Equivalent-control estimate `u_eq`, eq. (34).
    equivalent_control: Vector3<f64>,
    /// Adaptive gain `k`, eq. (40).
    adaptive_gain: Vector3<f64>,
    /// Second-layer rate `r_c`, eq. (42).
    adaptation_rate_extra: Vector3<f64>,
    /// Conditional-integrator state `sigma_i` (ci-dlasmc only).
    integrator: Vector3<f64>,
    /// What the previous step computed, for the forward-Euler update at this step.
    previous: Option<PreviousStep>,
    telemetry: ControllerTelemetry,
}

#[derive(Debug, Clone, Copy)]
struct PreviousStep {
    time_s: f64,
    virtual_control: Vector3<f64>,
    /// `sat(z / phi)` of the conditional integrator.
    saturated_surface: Vector3<f64>,
}

impl AdaptiveSmc {
    pub fn new(config: &ControllerConfig, plant_inertia_diag: Vector3<f64>) -> Self {
        let mut controller = AdaptiveSmc {
            config: config.clone(),
            nominal_inertia: config.nominal_inertia(&plant_inertia_diag),
            boundary_layer: Divisor::new(config.boundary_layer),
            filter_time_constant: Divisor::new(config.filter_time_constant_s),
            equivalent_control: Vector3::zeros(),
            adaptive_gain: Vector3::zeros(),
            adaptation_rate_extra: Vector3::zeros(),
            integrator: Vector3::zeros(),
            previous: None,
            telemetry: ControllerTelemetry::default(),
        };
        controller.reset();
        controller
    }

    pub fn reset(&mut self) {
        self.equivalent_control = Vector3::repeat(self.config.initial_equivalent_control);
        self.adaptive_gain = Vector3::repeat(self.config.initial_gain);
        self.adaptation_rate_extra = Vector3::repeat(self.config.initial_rate);
        self.integrator = Vector3::zeros();
        self.previous = None;
        self.telemetry = ControllerTelemetry::default();
    }

    pub fn reconfigure(&mut self, config: &ControllerConfig, plant_inertia_diag: Vector3<f64>) {
        self.config = config.clone();
        self.nominal_inertia = config.nominal_inertia(&plant_inertia_diag);
        self.boundary_layer = Divisor::new(config.boundary_layer);
        self.filter_time_constant = Divisor::new(config.filter_time_constant_s);
    }

    pub fn kind(&self) -> ControllerKind {
        self.config.kind
    }

    #[inline]
    pub fn telemetry(&self) -> ControllerTelemetry {
        self.telemetry
    }

    #[inline]
    pub fn telemetry_ref(&self) -> &ControllerTelemetry {
        &self.telemetry
    }

    fn is_adaptive(&self) -> bool {
        !matches!(self.config.kind, ControllerKind::FixedSmc)
    }

    /// Advances `u_eq`, `k`, `r_c` (and `sigma_i`) from the previous step's values over `dt_s`.
    /// Written on whole vectors, with the law chosen once rather than per axis.
    #[inline]
    fn advance_states(&mut self, previous: &PreviousStep, dt_s: f64) {
        let c = &self.config;
        let gain = self.adaptive_gain;
        let equivalent = self.equivalent_control;
        if self.is_adaptive() {
            // eq. (38): the gain error.
            let gain_error = (gain - equivalent.abs() / c.alpha).map(|v| v - c.epsilon);
            // eq. (41): rho = r0 + r_c.
            let rate = self.adaptation_rate_extra.map(|extra| c.r0 + extra);
            self.adaptive_gain = match c.kind {
                // eq. (40) by forward Euler, as the paper.
                ControllerKind::Dlasmc => gain.zip_zip_map(&rate, &gain_error, |k, rate, error| {
                    k - dt_s * rate * sign(error)
                }),
                // The same law by backward Euler with k* held over the step (docs/controller.md).
                _ => gain.zip_zip_map(&rate, &gain_error, |k, rate, error| {
                    k - error.clamp(-rate * dt_s, rate * dt_s)
                }),
            };
            // eq. (42): the second layer, with its dead zone.
            self.adaptation_rate_extra =
                self.adaptation_rate_extra
                    .zip_map(&gain_error, |extra, error| {
                        if error.abs() > c.delta0 {
                            extra + dt_s * c.gamma * error.abs()
                        } else {
                            extra
                        }
                    });
        }
        // eq. (34): tau_f du_eq/dt = u_c - u_eq.
        self.equivalent_control = equivalent.zip_map(&previous.virtual_control, |u_eq, u_c| {
            u_eq + self.filter_time_constant.divide(dt_s * (u_c - u_eq))
        });
        if c.kind == ControllerKind::CiDlasmc {
            self.integrator =
                self.integrator
                    .zip_map(&previous.saturated_surface, |sigma_i, sat| {
                        sigma_i + dt_s * (-c.integrator_gain * sigma_i + c.boundary_layer * sat)
                    });
        }
    }

    #[inline]
    fn check(&self, time_s: f64, wrench: &Wrench) -> Result<(), ControlError> {
        let limit = self.config.divergence_limit;
        // Every step passes: check all 15 values in one pass first, and look for the culprit (in
        // the order of the message) only when one is out. `|v| <= bound` alone is that pass: it
        // fails for NaN, and for infinities since the bound is finite (an infinite or NaN limit
        // only rules out non-finite values, as `within` does).
        let bound = limit.min(f64::MAX);
        let all_within = [
            &self.adaptive_gain,
            &self.adaptation_rate_extra,
            &self.equivalent_control,
            &self.integrator,
            wrench,
        ]
        .iter()
        .fold(true, |all, values| {
            all & (values[0].abs() <= bound)
                & (values[1].abs() <= bound)
                & (values[2].abs() <= bound)
        });
        if all_within {
            return Ok(());
        }
        let quantities: [(&'static str, &Vector3<f64>); 5] = [
            ("k", &self.adaptive_gain),
            ("r_c", &self.adaptation_rate_extra),
            ("u_eq", &self.equivalent_control),
            ("sigma_i", &self.integrator),
            ("tau", wrench),
        ];
        super::first_diverged(time_s, &quantities, limit)
    }

    #[inline]
    pub fn step(
        &mut self,
        time_s: f64,
        state: &VehicleState,
        reference: &Reference,
    ) -> Result<Wrench, ControlError> {
        if let Some(previous) = self.previous {
            let dt_s = time_s - previous.time_s;
            if dt_s > 0.0 {
                self.advance_states(&previous, dt_s);
            }
        }
        let c = &self.config;
        let tracking = TrackingError::new(state, reference);
        // eq. (14): s = e_dot + lambda e.
        let surface = tracking.error_rate + tracking.error * c.lambda;
        let gain = match c.kind {
            ControllerKind::FixedSmc => Vector3::repeat(c.fixed_gain),
            // eq. (25): u_c = -(k + beta) sigma(s).
            _ => self.adaptive_gain.map(|k| k + c.beta),
        };
        let (switching, saturated_surface) = if c.kind == ControllerKind::CiDlasmc {
            // Conditional integrator: z = s + k0 sigma_i, u_c = -(k + beta) sat(z / phi).
            let z = surface.zip_map(&self.integrator, |s, sigma_i| {
                s + c.integrator_gain * sigma_i
            });
            let saturated = z.map(|z| Switching::Sat.apply_with(z, &self.boundary_layer));
            (saturated, saturated)
        } else {
            let switching = surface.map(|s| c.switching.apply_with(s, &self.boundary_layer));
            (switching, Vector3::zeros())
        };
        let virtual_control = gain.zip_map(&switching, |gain, switching| -gain * switching);
        let wrench = tracking.wrench(&self.nominal_inertia, &virtual_control);
        self.check(time_s, &wrench)?;
        self.previous = Some(PreviousStep {
            time_s,
            virtual_control,
            saturated_surface,
        });
        let rate = Vector3::repeat(c.r0) + self.adaptation_rate_extra;
        self.telemetry = ControllerTelemetry {
            sliding_surface: surface,
            adaptive_gain: match c.kind {
                ControllerKind::FixedSmc => Vector3::repeat(c.fixed_gain),
                _ => self.adaptive_gain,
            },
            adaptation_rate: if self.is_adaptive() {
                rate
            } else {
                Vector3::zeros()
            },
            equivalent_control: self.equivalent_control,
            wrench,
            tracking_error: tracking.error,
        };
        Ok(wrench)
    }
}
