//! The adaptive finite-time tracker `fftc`: a nonsingular fast terminal sliding mode on the
//! earth-frame pose errors with an adaptive switching bound, of the class of the paper's
//! reference [25] (closest match: Wang, Qian, Sun & Liu, IEEE TCST 24(4), 2016). The paper
//! gives no equations or gains for its FFTC; `docs/controller.md` derives this one.
//!
//! Per axis, with `e1 = e`, `e2 = e_dot` and `sig^a(x) = |x|^a sign(x)`:
//! - surface `s = e1 + G1 sig^g1(e1) + G2 sig^g2(e2)`, `1 < g2 < 2`, `g1 > g2`;
//! - `e2_dot = a + J_dot nu - eta_d_ddot + d`, `a` the commanded earth-frame acceleration
//!   (`tau = M_hat J^T a`, eq. (24)), `d` what the nominal model leaves out;
//! - `a = eta_d_ddot - J_dot nu - sig^(2-g2)(e2) (1 + G1 g1 |e1|^(g1-1)) / (G2 g2)
//!   - (k_hat + k0) sigma(s)`, so that `s_dot = G2 g2 |e2|^(g2-1) (d - (k_hat + k0) sigma(s))`;
//! - `k_hat_dot = c G2 g2 |e2|^(g2-1) |s|`, outside the boundary layer only when there is one.
//!
//! Every exponent applied to `e1` or `e2` is positive, so the law is finite at `e1 = 0` and at
//! `e2 = 0` (the nonsingular form: a plain terminal surface `e2 + sig^(q/p)(e1)` would need
//! `|e1|^(q/p - 1)`, unbounded at `e1 = 0`).

use nalgebra::Vector3;

use super::{
    sign, ControlError, ControllerConfig, ControllerTelemetry, TrackingError, VehicleState,
};
use crate::guidance::Reference;
use crate::maths::Wrench;

/// `sig^a(x) = |x|^a sign(x)`.
#[inline]
pub fn sig(value: f64, exponent: f64) -> f64 {
    value.abs().powf(exponent) * sign(value)
}

/// The fftc gains, read once from the configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Gains {
    error_gain: f64,
    error_exponent: f64,
    rate_gain: f64,
    rate_exponent: f64,
    switching_gain: f64,
    adaptation_gain: f64,
    initial_bound: f64,
    boundary_layer: f64,
}

impl Gains {
    fn of(config: &ControllerConfig) -> Self {
        Gains {
            error_gain: config.fftc_error_gain,
            error_exponent: config.fftc_error_exponent,
            rate_gain: config.fftc_rate_gain,
            rate_exponent: config.fftc_rate_exponent,
            switching_gain: config.fftc_switching_gain,
            adaptation_gain: config.fftc_adaptation_gain,
            initial_bound: config.fftc_initial_bound,
            boundary_layer: config.fftc_boundary_layer,
        }
    }

    /// `s = e1 + G1 sig^g1(e1) + G2 sig^g2(e2)`.
    #[inline]
    fn surface(&self, e1: f64, e2: f64) -> f64 {
        e1 + self.error_gain * sig(e1, self.error_exponent)
            + self.rate_gain * sig(e2, self.rate_exponent)
    }

    /// `rho = G2 g2 |e2|^(g2-1)`, the factor `s_dot` carries on the acceleration: >= 0, and
    /// 0 only at `e2 = 0`.
    #[inline]
    fn rate_factor(&self, e2: f64) -> f64 {
        self.rate_gain * self.rate_exponent * e2.abs().powf(self.rate_exponent - 1.0)
    }

    /// The part of `a` that cancels the surface's own motion:
    /// `-sig^(2-g2)(e2) (1 + G1 g1 |e1|^(g1-1)) / (G2 g2)`.
    #[inline]
    fn surface_cancellation(&self, e1: f64, e2: f64) -> f64 {
        let error_slope =
            1.0 + self.error_gain * self.error_exponent * e1.abs().powf(self.error_exponent - 1.0);
        -sig(e2, 2.0 - self.rate_exponent) * error_slope / (self.rate_gain * self.rate_exponent)
    }

    /// `sigma(s)`: `sign(s)` without a boundary layer, `sat(s / phi)` with one.
    #[inline]
    fn switching(&self, surface: f64) -> f64 {
        if self.boundary_layer > 0.0 {
            (surface / self.boundary_layer).clamp(-1.0, 1.0)
        } else {
            sign(surface)
        }
    }

    /// `k_hat_dot = c rho |s|`, zero inside the boundary layer (there the layer, not the
    /// bound, holds `s`: adapting on would integrate noise without end).
    #[inline]
    fn bound_rate(&self, surface: f64, rate_factor: f64) -> f64 {
        if surface.abs() > self.boundary_layer {
            self.adaptation_gain * rate_factor * surface.abs()
        } else {
            0.0
        }
    }
}

#[derive(Debug, Clone)]
pub struct FiniteTimeTracker {
    gains: Gains,
    nominal_inertia: Vector3<f64>,
    divergence_limit: f64,
    /// The adaptive part `k_hat` of the switching bound (earth-frame acceleration).
    adaptive_bound: Vector3<f64>,
    /// The previous step's time and `k_hat_dot`, for the forward-Euler update at this step.
    previous: Option<(f64, Vector3<f64>)>,
    telemetry: ControllerTelemetry,
}

impl FiniteTimeTracker {
    pub fn new(config: &ControllerConfig, plant_inertia_diag: Vector3<f64>) -> Self {
        let gains = Gains::of(config);
        FiniteTimeTracker {
            gains,
            nominal_inertia: config.nominal_inertia(&plant_inertia_diag),
            divergence_limit: config.divergence_limit,
            adaptive_bound: Vector3::repeat(gains.initial_bound),
            previous: None,
            telemetry: ControllerTelemetry::default(),
        }
    }

    pub fn reset(&mut self) {
        self.adaptive_bound = Vector3::repeat(self.gains.initial_bound);
        self.previous = None;
        self.telemetry = ControllerTelemetry::default();
    }

    /// New gains from the next step on; the adapted bound is kept.
    pub fn reconfigure(&mut self, config: &ControllerConfig, plant_inertia_diag: Vector3<f64>) {
        self.gains = Gains::of(config);
        self.nominal_inertia = config.nominal_inertia(&plant_inertia_diag);
        self.divergence_limit = config.divergence_limit;
    }

    #[inline]
    pub fn telemetry_ref(&self) -> &ControllerTelemetry {
        &self.telemetry
    }

    /// The adaptive part of the switching bound, `k_hat` per axis.
    pub fn adaptive_bound(&self) -> Vector3<f64> {
        self.adaptive_bound
    }

    fn check(&self, time_s: f64, wrench: &Wrench) -> Result<(), ControlError> {
        let quantities = [("k_hat", &self.adaptive_bound), ("tau", wrench)];
        super::first_diverged(time_s, &quantities, self.divergence_limit)
    }

    pub fn step(
        &mut self,
        time_s: f64,
        state: &VehicleState,
        reference: &Reference,
    ) -> Result<Wrench, ControlError> {
        if let Some((previous_time_s, bound_rate)) = self.previous {
            let dt_s = time_s - previous_time_s;
            if dt_s > 0.0 {
                self.adaptive_bound += bound_rate * dt_s;
            }
        }
        let g = self.gains;
        let tracking = TrackingError::new(state, reference);
        let (e1, e2) = (&tracking.error, &tracking.error_rate);
        // J_dot nu = r J(psi) [-v, u, 0]: the rotation's part of e2_dot, known exactly.
        let nu = &state.nu_body;
        let rotation_rate = state.rotation * Vector3::new(-nu[1], nu[0], 0.0) * nu[2];
        let surface = e1.zip_map(e2, |e1, e2| g.surface(e1, e2));
        let rate_factor = e2.map(|e2| g.rate_factor(e2));
        let cancellation = e1.zip_map(e2, |e1, e2| g.surface_cancellation(e1, e2));
        let bound = self.adaptive_bound.map(|k| k + g.switching_gain);
        let switching = surface.map(|s| g.switching(s));
        let equivalent = reference.eta_ddot - rotation_rate + cancellation;
        let acceleration = equivalent - bound.component_mul(&switching);
        let wrench = tracking.wrench(&self.nominal_inertia, &acceleration);
        self.check(time_s, &wrench)?;
        let bound_rate = surface.zip_map(&rate_factor, |s, rho| g.bound_rate(s, rho));
        self.previous = Some((time_s, bound_rate));
        self.telemetry = ControllerTelemetry {
            sliding_surface: surface,
            adaptive_gain: bound,
            adaptation_rate: bound_rate,
            equivalent_control: equivalent,
            wrench,
            tracking_error: tracking.error,
        };
        Ok(wrench)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::{Controller, ControllerKind};

    fn config() -> ControllerConfig {
        ControllerConfig {
            kind: ControllerKind::Fftc,
            ..ControllerConfig::default()
        }
    }

    /// A still reference at the origin.
    fn origin() -> Reference {
        Reference {
            eta: Vector3::zeros(),
            eta_dot: Vector3::zeros(),
            eta_ddot: Vector3::zeros(),
        }
    }

    /// The nominal plant of the law, one earth-frame double integrator per axis
    /// (`M_hat = M`, no damping, heading held at zero so `J = I`) plus `disturbance(t)` in
    /// m/s^2, flown by `law` at 1 kHz for `duration_s`. Returns the time `|e|` first stays
    /// below `band` (to the end), and the controller.
    fn fly(
        controller: &mut Controller,
        start: [f64; 2],
        duration_s: f64,
        band: f64,
        disturbance: impl Fn(f64) -> f64,
    ) -> Option<f64> {
        let inertia = Vector3::new(215.0, 265.0, 80.0);
        let dt_s = 0.001;
        let (mut position, mut velocity) = (start[0], start[1]);
        let mut settled_since = None;
        for step in 0..(duration_s / dt_s) as u64 {
            let time_s = step as f64 * dt_s;
            let state = VehicleState::new(
                Vector3::new(position, 0.0, 0.0),
                Vector3::new(velocity, 0.0, 0.0),
            );
            let wrench = controller.step(time_s, &state, &origin()).unwrap();
            let acceleration = wrench[0] / inertia[0] + disturbance(time_s);
            velocity += acceleration * dt_s;
            position += velocity * dt_s;
            match (position.abs() < band, settled_since) {
                (true, None) => settled_since = Some(time_s),
                (false, Some(_)) => settled_since = None,
                _ => {}
            }
        }
        settled_since
    }

    fn fftc_controller(config: &ControllerConfig) -> Controller {
        Controller::new(config, Vector3::new(215.0, 265.0, 80.0))
    }

    /// Finite time against exponential, on the nominal plant from 1 m off at rest: the
    /// terminal surface (no boundary layer, `G2 = 1`: on it `e2 = -(e1 + G1 e1^2)^(2/3)`, a
    /// slope of 1.1 /s at 1 m that steepens as the error shrinks) brings the error within
    /// 1 cm sooner than the linear surface `s = e_dot + lambda e` with `lambda = 1` (the
    /// fixed-gain SMC, boundary layer 1 cm/s so that it settles exactly), and from 1 cm to
    /// 0.1 mm it needs a fraction of the exponential's ln(100) / lambda = 4.6 s.
    #[test]
    fn converges_in_finite_time_faster_than_a_linear_surface() {
        let terminal = ControllerConfig {
            fftc_rate_gain: 1.0,
            fftc_boundary_layer: 0.0,
            ..config()
        };
        let linear = ControllerConfig {
            kind: ControllerKind::FixedSmc,
            lambda: 1.0,
            fixed_gain: 0.5,
            boundary_layer: 0.01,
            ..config()
        };
        let calm = |_| 0.0;
        let time_to = |law: &ControllerConfig, band: f64| {
            fly(&mut fftc_controller(law), [1.0, 0.0], 30.0, band, calm)
                .unwrap_or_else(|| panic!("{:?} never within {band} m", law.kind))
        };
        let (fftc_cm, smc_cm) = (time_to(&terminal, 1e-2), time_to(&linear, 1e-2));
        let (fftc_fine, smc_fine) = (time_to(&terminal, 1e-4), time_to(&linear, 1e-4));
        assert!(
            fftc_cm < smc_cm,
            "to 1 cm: fftc {fftc_cm} s, linear {smc_cm} s"
        );
        assert!(smc_fine - smc_cm > 4.0, "linear {smc_cm} -> {smc_fine} s");
        assert!(fftc_fine - fftc_cm < 1.0, "fftc {fftc_cm} -> {fftc_fine} s");
    }

    /// No bound is known: under a constant 0.8 m/s^2 that the fixed part k0 = 0.3 cannot
    /// hold, the adaptive part grows until it does, then stops (the boundary layer), and the
    /// error settles inside the layer. Without the disturbance it stays where it started.
    #[test]
    fn adaptive_bound_grows_under_a_disturbance_and_holds_it() {
        let law = ControllerConfig {
            fftc_switching_gain: 0.3,
            fftc_initial_bound: 0.0,
            fftc_boundary_layer: 0.02,
            ..config()
        };
        let mut disturbed = fftc_controller(&law);
        let settled = fly(&mut disturbed, [0.0, 0.0], 60.0, 0.03, |_| 0.8);
        assert!(settled.is_some_and(|t| t < 40.0), "{settled:?}");
        let bound = disturbed.telemetry().adaptive_gain[0];
        assert!(bound > 0.8 && bound < 5.0, "k_hat + k0 = {bound}");
        let mut calm = fftc_controller(&law);
        fly(&mut calm, [0.0, 0.0], 10.0, 0.03, |_| 0.0);
        assert_eq!(calm.telemetry().adaptive_gain[0], 0.3);
    }

    /// At `e1 = 0` with `e2 != 0` (and at `e2 = 0` with `e1 != 0`) every term is finite:
    /// the nonsingular form never divides by a power of the error.
    #[test]
    fn finite_at_zero_error_with_nonzero_rate() {
        let g = Gains::of(&config());
        for (e1, e2) in [
            (0.0, 0.7),
            (0.0, -1e-12),
            (0.4, 0.0),
            (0.0, 0.0),
            (-0.0, 3.0),
        ] {
            let values = [
                g.surface(e1, e2),
                g.rate_factor(e2),
                g.surface_cancellation(e1, e2),
            ];
            assert!(
                values.iter().all(|v| v.is_finite()),
                "{e1}, {e2}: {values:?}"
            );
        }
        assert_eq!(g.surface_cancellation(0.0, 0.0), 0.0);
        // At e1 = 0 the cancellation is -sig^(2-g2)(e2) / (G2 g2) exactly.
        let expected = -(0.7f64.powf(2.0 - g.rate_exponent)) / (g.rate_gain * g.rate_exponent);
        assert_eq!(g.surface_cancellation(0.0, 0.7), expected);
        let mut controller = fftc_controller(&config());
        let state = VehicleState::new(Vector3::zeros(), Vector3::new(0.5, -0.2, 0.1));
        let wrench = controller.step(0.0, &state, &origin()).unwrap();
        assert!(
            wrench.iter().all(|v| v.is_finite()) && wrench.norm() > 0.0,
            "{wrench}"
        );
    }

    #[test]
    fn sig_keeps_the_sign_and_raises_the_magnitude() {
        assert_eq!(sig(-4.0, 0.5), -2.0);
        assert_eq!(sig(9.0, 1.5), 27.0);
        assert_eq!(sig(0.0, 0.5), 0.0);
    }
}
