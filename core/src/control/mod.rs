//! Controllers: each a plain state machine that takes the vehicle state, the reference and the
//! time the state carries, and returns the body-frame wrench. All share the earth-frame error of
//! eq. (14) and the wrench mapping `tau = M_hat J(psi)^T u_c` of eq. (24).

mod dlasmc;
mod fftc;
mod pid;

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use crate::guidance::Reference;
use crate::maths::{rotation, wrap_angle_rad, Wrench};
use crate::validation;

pub use dlasmc::AdaptiveSmc;
pub use fftc::{sig, FiniteTimeTracker};
pub use pid::PidTracker;

/// The state the controller sees, with `J(psi)` computed once for everyone who needs it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleState {
    pub eta_ned: Vector3<f64>,
    pub nu_body: Vector3<f64>,
    pub rotation: Matrix3<f64>,
    /// The nominal model's hydrodynamic force at this state's velocity through the water,
    /// `C(nu_r) nu_r + D(nu_r) nu_r` in the body frame (N, N, N m), times
    /// `controller.model_feedforward`: every law adds it to its wrench, so the part of the
    /// lumped disturbance (23) the model knows is cancelled rather than adapted to. None: no
    /// model feed-forward (the paper's laws).
    pub model_force_body: Option<Vector3<f64>>,
}

impl VehicleState {
    pub fn new(eta_ned: Vector3<f64>, nu_body: Vector3<f64>) -> Self {
        VehicleState {
            eta_ned,
            nu_body,
            rotation: rotation(eta_ned[2]),
            model_force_body: None,
        }
    }
}

/// `eta - eta_d` with the heading component wrapped to (-pi, pi].
#[inline]
pub fn pose_error(eta_ned: &Vector3<f64>, reference: &Reference) -> Vector3<f64> {
    let mut error = eta_ned - reference.eta;
    error[2] = wrap_angle_rad(error[2]);
    error
}

/// Which law runs. The name is the scenario's `controller.kind` (and `--controller`), the
/// discriminant the index on the wire (AUV_CONTROLLER_KIND) and in parameters; the
/// declaration order is the order `sitl --compare` runs them in.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Serialize,
    Deserialize,
    strum::IntoStaticStr,
    strum::EnumString,
    strum::FromRepr,
    strum::VariantArray,
)]
#[repr(u8)]
pub enum ControllerKind {
    /// The paper's dual-layer adaptive SMC, eqs. (25)-(43).
    #[serde(rename = "dlasmc")]
    #[strum(serialize = "dlasmc")]
    Dlasmc = 0,
    /// DL-ASMC with the implicit (backward Euler) first layer.
    #[serde(rename = "dlasmc+")]
    #[strum(serialize = "dlasmc+")]
    DlasmcPlus = 3,
    /// DL-ASMC+ with a conditional integrator.
    #[serde(rename = "ci-dlasmc")]
    #[strum(serialize = "ci-dlasmc")]
    CiDlasmc = 4,
    /// Conventional SMC with a fixed gain.
    #[serde(rename = "fixed-smc")]
    #[strum(serialize = "fixed-smc")]
    FixedSmc = 1,
    /// Earth-frame PID with acceleration feed-forward.
    #[serde(rename = "pid")]
    #[strum(serialize = "pid")]
    Pid = 2,
    /// Adaptive nonsingular fast terminal SMC, the class of the paper's comparator "FFTC"
    /// (its reference [25]); `fftc.rs`.
    #[serde(rename = "fftc")]
    #[strum(serialize = "fftc")]
    Fftc = 5,
}

impl ControllerKind {
    pub const ALL: &'static [ControllerKind] = <Self as strum::VariantArray>::VARIANTS;

    pub fn name(self) -> &'static str {
        self.into()
    }

    pub fn from_name(name: &str) -> Option<ControllerKind> {
        name.parse().ok()
    }

    /// Index used on the wire (AUV_CONTROLLER_KIND) and in parameters.
    pub fn index(self) -> u8 {
        self as u8
    }

    pub fn from_index(index: u8) -> Option<ControllerKind> {
        Self::from_repr(index)
    }

    pub fn names() -> String {
        Self::ALL
            .iter()
            .map(|kind| kind.name())
            .collect::<Vec<_>>()
            .join(", ")
    }
}

/// The switching function `sigma` of eq. (25). The discriminant is the parameter value
/// (CTL_SWITCHING), the name the scenario's `controller.switching`.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Serialize,
    Deserialize,
    strum::IntoStaticStr,
    strum::VariantArray,
)]
#[serde(rename_all = "snake_case")]
#[strum(serialize_all = "snake_case")]
#[repr(u8)]
pub enum Switching {
    /// The paper's literal, discontinuous law.
    Sign = 0,
    /// `sat(s / phi)`, a boundary layer of width `phi`.
    Sat = 1,
    /// `tanh(s / phi)`.
    Tanh = 2,
}

impl Switching {
    /// Index in parameters (CTL_SWITCHING).
    pub fn index(self) -> u8 {
        self as u8
    }

    pub fn apply(self, surface: f64, boundary_layer: f64) -> f64 {
        match self {
            Switching::Sign => sign(surface),
            Switching::Sat => (surface / boundary_layer).clamp(-1.0, 1.0),
            Switching::Tanh => (surface / boundary_layer).tanh(),
        }
    }

    /// As `apply`, with the division by `phi` done by `boundary_layer` (the same bits).
    #[inline]
    pub fn apply_with(self, surface: f64, boundary_layer: &Divisor) -> f64 {
        match self {
            Switching::Sign => sign(surface),
            Switching::Sat => boundary_layer.divide(surface).clamp(-1.0, 1.0),
            Switching::Tanh => boundary_layer.divide(surface).tanh(),
        }
    }
}

/// Division by a fixed parameter. A power of two (the paper's `phi = 1` and `tau_f = 0.5`)
/// divides by multiplying with its reciprocal, which is then exact: `x * 2^-k` and `x / 2^k`
/// are the same real number rounded once, so the bits are those of the division, without its
/// latency (the division by `phi` sits on the path from the measured state to the wrench).
/// Any other value divides.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Divisor {
    divisor: f64,
    exact_reciprocal: Option<f64>,
}

impl Divisor {
    pub fn new(divisor: f64) -> Self {
        let reciprocal = 1.0 / divisor;
        let mantissa_bits = divisor.to_bits() & ((1u64 << 52) - 1);
        let power_of_two = divisor.is_normal() && reciprocal.is_normal() && mantissa_bits == 0;
        Divisor {
            divisor,
            exact_reciprocal: power_of_two.then_some(reciprocal),
        }
    }

    /// `value / divisor`, bit for bit.
    #[inline]
    pub fn divide(&self, value: f64) -> f64 {
        match self.exact_reciprocal {
            Some(reciprocal) => value * reciprocal,
            None => value / self.divisor,
        }
    }
}

/// `sign` with `sign(0) = 0` (and 0 for NaN).
#[inline]
pub fn sign(value: f64) -> f64 {
    // Branch-free: the adaptive gain's error changes sign every few steps once it has converged
    // (that is the sliding of the first layer), so a branch here is mispredicted often.
    f64::from(u8::from(value > 0.0)) - f64::from(u8::from(value < 0.0))
}

/// Whether every value is finite: one pass that the compiler keeps branch-free, rather than a
/// short-circuiting chain of iterators (the input check runs on 16 values every step).
/// `|v| <= f64::MAX` is `is_finite` (false for NaN and the infinities) in two instructions.
#[inline]
pub fn all_finite(values: &[f64]) -> bool {
    values
        .iter()
        .fold(true, |all, value| all & (value.abs() <= f64::MAX))
}

/// Every controller parameter (`[controller]` in a scenario). The defaults are the paper's list
/// decoded in the spec.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerConfig {
    pub kind: ControllerKind,
    pub switching: Switching,
    /// Boundary-layer width `phi`.
    pub boundary_layer: f64,
    /// Surface slope `lambda` of eq. (14), every axis.
    pub lambda: f64,
    /// `eps` of eq. (38).
    pub epsilon: f64,
    /// Dead zone `delta0` of the second layer, eq. (42).
    pub delta0: f64,
    /// `alpha` of eq. (38), in (0, 1).
    pub alpha: f64,
    /// Base rate `r0` of eq. (41).
    pub r0: f64,
    /// Second-layer gain `gamma` of eq. (42).
    pub gamma: f64,
    /// Time constant `tau_f` of the equivalent-control filter, eq. (34).
    pub filter_time_constant_s: f64,
    /// `beta` of eq. (25).
    pub beta: f64,
    /// Initial adaptive gain `k(0)`, rate `r_c(0)` and equivalent control `u_eq(0)`.
    pub initial_gain: f64,
    pub initial_rate: f64,
    pub initial_equivalent_control: f64,
    /// Conditional-integrator gain `k0` (ci-dlasmc).
    pub integrator_gain: f64,
    /// Gain `K` of the fixed-gain SMC.
    pub fixed_gain: f64,
    /// PID gains (per unit of acceleration, earth frame).
    pub pid_kp: f64,
    pub pid_ki: f64,
    pub pid_kd: f64,
    /// fftc (`fftc.rs`, docs/controller.md): `G1` of `s = e1 + G1 sig^g1(e1) + G2 sig^g2(e2)`
    /// (m^(1-g1) on x/y; > 0).
    pub fftc_error_gain: f64,
    /// fftc: `g1`, the exponent on the pose error (> `fftc_rate_exponent`).
    pub fftc_error_exponent: f64,
    /// fftc: `G2`, the gain on `sig^g2(e_dot)` (m^(1-g2) s^g2 on x/y; > 0).
    pub fftc_rate_gain: f64,
    /// fftc: `g2`, the exponent on the error rate, in (1, 2).
    pub fftc_rate_exponent: f64,
    /// fftc: `k0`, the fixed part of the switching bound (earth-frame acceleration, m/s^2
    /// on x/y, rad/s^2 on psi; > 0).
    pub fftc_switching_gain: f64,
    /// fftc: `c` of `k_hat_dot = c G2 g2 |e_dot|^(g2-1) |s|` (1/(m s^3) on x/y; > 0).
    pub fftc_adaptation_gain: f64,
    /// fftc: `k_hat(0)`, the adaptive part of the switching bound at the start (m/s^2; >= 0).
    pub fftc_initial_bound: f64,
    /// fftc: boundary-layer width `phi` of `sat(s / phi)` (m on x/y, rad on psi); 0 is the
    /// discontinuous `sign(s)`. The bound adapts only while `|s| > phi`.
    pub fftc_boundary_layer: f64,
    /// The controller's nominal inertia `M_hat` as a multiple of the plant's.
    pub nominal_inertia_factor: f64,
    /// How much of the vehicle file's hydrodynamic force `C(nu_r) nu_r + D(nu_r) nu_r`, at the
    /// velocity through the water the navigation filter estimates, is fed forward into the
    /// wrench: 0 none (the paper's laws), 1 all of it; in [0, 1].
    pub model_feedforward: f64,
    /// Explicit nominal inertia diagonal (overrides the factor when set).
    pub nominal_inertia: Option<[f64; 3]>,
    /// A state beyond this magnitude counts as divergence.
    pub divergence_limit: f64,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        ControllerConfig {
            kind: ControllerKind::Dlasmc,
            switching: Switching::Sat,
            boundary_layer: 1.0,
            lambda: 2.0,
            epsilon: 5.0,
            delta0: 0.7,
            alpha: 0.99,
            r0: 0.35,
            gamma: 400.0,
            filter_time_constant_s: 0.5,
            beta: 0.5,
            initial_gain: 0.0,
            initial_rate: 0.0,
            initial_equivalent_control: 0.0,
            integrator_gain: 4.0,
            fixed_gain: 10.0,
            pid_kp: 1.0,
            pid_ki: 0.05,
            pid_kd: 2.0,
            fftc_error_gain: 0.2,
            fftc_error_exponent: 2.0,
            fftc_rate_gain: 1.0,
            fftc_rate_exponent: 1.5,
            fftc_switching_gain: 2.0,
            fftc_adaptation_gain: 1.0,
            fftc_initial_bound: 0.0,
            fftc_boundary_layer: 0.05,
            nominal_inertia_factor: 1.0,
            model_feedforward: 0.0,
            nominal_inertia: None,
            divergence_limit: 1e7,
        }
    }
}

/// A value in the open interval (0, 1).
fn open_unit(key: &str, value: f64) -> Result<f64, validation::ValidationError> {
    validation::check(key, value, value > 0.0 && value < 1.0, "must be in (0, 1)")
}

/// A value in the closed interval [0, 1].
fn closed_unit(key: &str, value: f64) -> Result<f64, validation::ValidationError> {
    validation::check(
        key,
        value,
        (0.0..=1.0).contains(&value),
        "must be in [0, 1]",
    )
}

/// A value in the open interval (1, 2): the exponent `g2` on the error rate.
fn between_one_and_two(key: &str, value: f64) -> Result<f64, validation::ValidationError> {
    validation::check(key, value, value > 1.0 && value < 2.0, "must be in (1, 2)")
}

impl ControllerConfig {
    /// Checks every value; the message names the key, the value and the rule.
    pub fn validate(&self) -> Result<(), String> {
        use validation::{finite, non_negative, positive, Rule};
        let rules: [(&str, f64, Rule); 26] = [
            ("alpha", self.alpha, open_unit),
            ("epsilon", self.epsilon, positive),
            ("delta0", self.delta0, positive),
            ("boundary_layer", self.boundary_layer, positive),
            ("lambda", self.lambda, positive),
            ("r0", self.r0, non_negative),
            ("gamma", self.gamma, non_negative),
            (
                "filter_time_constant_s",
                self.filter_time_constant_s,
                positive,
            ),
            ("beta", self.beta, non_negative),
            ("initial_gain", self.initial_gain, non_negative),
            ("initial_rate", self.initial_rate, non_negative),
            (
                "initial_equivalent_control",
                self.initial_equivalent_control,
                finite,
            ),
            ("integrator_gain", self.integrator_gain, positive),
            ("fixed_gain", self.fixed_gain, non_negative),
            ("pid_kp", self.pid_kp, non_negative),
            ("pid_ki", self.pid_ki, non_negative),
            ("pid_kd", self.pid_kd, non_negative),
            ("fftc_error_gain", self.fftc_error_gain, positive),
            ("fftc_rate_gain", self.fftc_rate_gain, positive),
            (
                "fftc_rate_exponent",
                self.fftc_rate_exponent,
                between_one_and_two,
            ),
            ("fftc_switching_gain", self.fftc_switching_gain, positive),
            ("fftc_adaptation_gain", self.fftc_adaptation_gain, positive),
            ("fftc_initial_bound", self.fftc_initial_bound, non_negative),
            (
                "fftc_boundary_layer",
                self.fftc_boundary_layer,
                non_negative,
            ),
            (
                "nominal_inertia_factor",
                self.nominal_inertia_factor,
                positive,
            ),
            ("model_feedforward", self.model_feedforward, closed_unit),
        ];
        for (key, value, rule) in rules {
            rule(&format!("controller.{key}"), value)?;
        }
        // g1 > g2: the error term dominates far from the origin (the "fast" of the surface).
        let rate_exponent = self.fftc_rate_exponent;
        validation::check(
            "controller.fftc_error_exponent",
            self.fftc_error_exponent,
            self.fftc_error_exponent > rate_exponent,
            &format!("must be > controller.fftc_rate_exponent ({rate_exponent})"),
        )?;
        for (axis, value) in self.nominal_inertia.iter().flatten().enumerate() {
            positive(&format!("controller.nominal_inertia[{axis}]"), *value)?;
        }
        positive("controller.divergence_limit", self.divergence_limit)?;
        Ok(())
    }

    /// `M_hat`: the explicit nominal inertia, or the factor times the plant's.
    pub fn nominal_inertia(&self, plant_inertia_diag: &Vector3<f64>) -> Vector3<f64> {
        match self.nominal_inertia {
            Some(diag) => Vector3::from(diag),
            None => plant_inertia_diag * self.nominal_inertia_factor,
        }
    }
}

/// Why a controller stopped.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ControlError {
    #[error("controller diverged at t = {time_s:.3} s on the {axis} axis: {quantity} = {value:e} (non-finite or beyond the divergence limit); reduce dt or gamma")]
    Diverged {
        time_s: f64,
        axis: &'static str,
        quantity: &'static str,
        value: f64,
    },
    #[error("non-finite input to the controller at t = {time_s:.3} s")]
    NonFiniteInput { time_s: f64 },
}

pub const AXIS_NAMES: [&str; 3] = ["x", "y", "psi"];

/// The first value of `quantities` (in order, axis by axis) that is non-finite or beyond
/// `limit`, as the divergence error naming its quantity and axis; `Ok` when every one is within.
pub(crate) fn first_diverged(
    time_s: f64,
    quantities: &[(&'static str, &Vector3<f64>)],
    limit: f64,
) -> Result<(), ControlError> {
    for (quantity, values) in quantities {
        for axis in 0..3 {
            let value = values[axis];
            if !(value.is_finite() && value.abs() <= limit) {
                return Err(ControlError::Diverged {
                    time_s,
                    axis: AXIS_NAMES[axis],
                    quantity,
                    value,
                });
            }
        }
    }
    Ok(())
}

/// What a controller exposes for telemetry (AUV_CONTROLLER_STATE) and the trace.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ControllerTelemetry {
    pub sliding_surface: Vector3<f64>,
    pub adaptive_gain: Vector3<f64>,
    pub adaptation_rate: Vector3<f64>,
    pub equivalent_control: Vector3<f64>,
    pub wrench: Vector3<f64>,
    pub tracking_error: Vector3<f64>,
}

/// Earth-frame tracking errors of eq. (14): `e = eta - eta_d` (heading wrapped) and
/// `e_dot = J(psi) nu - eta_d_dot`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackingError {
    pub error: Vector3<f64>,
    pub error_rate: Vector3<f64>,
    pub rotation: Matrix3<f64>,
    /// The state's model feed-forward (`VehicleState::model_force_body`).
    pub model_force_body: Option<Vector3<f64>>,
}

impl TrackingError {
    #[inline]
    pub fn new(state: &VehicleState, reference: &Reference) -> Self {
        TrackingError {
            error: pose_error(&state.eta_ned, reference),
            error_rate: state.rotation * state.nu_body - reference.eta_dot,
            rotation: state.rotation,
            model_force_body: state.model_force_body,
        }
    }

    /// `tau = M_hat J^T u_c`, eq. (24) solved for tau, plus the model feed-forward when there
    /// is one: `tau = M_hat J^T u_c + C_hat(nu_r) nu_r + D_hat(nu_r) nu_r` leaves in (23) only
    /// what the model does not know.
    #[inline]
    pub fn wrench(&self, nominal_inertia: &Vector3<f64>, virtual_control: &Vector3<f64>) -> Wrench {
        let wrench = (self.rotation.transpose() * virtual_control).component_mul(nominal_inertia);
        match &self.model_force_body {
            Some(force) => wrench + force,
            None => wrench,
        }
    }
}

/// Any of the controllers, dispatched statically.
#[derive(Debug, Clone)]
pub enum Controller {
    Adaptive(AdaptiveSmc),
    Pid(PidTracker),
    FiniteTime(FiniteTimeTracker),
}

impl Controller {
    /// A controller of `config.kind` for a plant of inertia `plant_inertia_diag`.
    pub fn new(config: &ControllerConfig, plant_inertia_diag: Vector3<f64>) -> Self {
        // Every kind named: a new kind does not compile until it says which law it is.
        match config.kind {
            ControllerKind::Pid => Controller::Pid(PidTracker::new(config, plant_inertia_diag)),
            ControllerKind::Fftc => {
                Controller::FiniteTime(FiniteTimeTracker::new(config, plant_inertia_diag))
            }
            ControllerKind::Dlasmc
            | ControllerKind::DlasmcPlus
            | ControllerKind::CiDlasmc
            | ControllerKind::FixedSmc => {
                Controller::Adaptive(AdaptiveSmc::new(config, plant_inertia_diag))
            }
        }
    }

    /// One control step at `time_s` (the state's time). Internal states advance from the
    /// previous step by forward Euler over the elapsed state time.
    #[inline]
    pub fn step(
        &mut self,
        time_s: f64,
        state: &VehicleState,
        reference: &Reference,
    ) -> Result<Wrench, ControlError> {
        let (eta, nu) = (&state.eta_ned, &state.nu_body);
        let (eta_d, eta_d_dot, eta_d_ddot) =
            (&reference.eta, &reference.eta_dot, &reference.eta_ddot);
        let inputs = [
            time_s,
            eta[0],
            eta[1],
            eta[2],
            nu[0],
            nu[1],
            nu[2],
            eta_d[0],
            eta_d[1],
            eta_d[2],
            eta_d_dot[0],
            eta_d_dot[1],
            eta_d_dot[2],
            eta_d_ddot[0],
            eta_d_ddot[1],
            eta_d_ddot[2],
        ];
        let model_force_finite = state
            .model_force_body
            .is_none_or(|force| all_finite(force.as_slice()));
        if !(all_finite(&inputs) && model_force_finite) {
            return Err(ControlError::NonFiniteInput { time_s });
        }
        match self {
            Controller::Adaptive(controller) => controller.step(time_s, state, reference),
            Controller::Pid(controller) => controller.step(time_s, state, reference),
            Controller::FiniteTime(controller) => controller.step(time_s, state, reference),
        }
    }

    #[inline]
    pub fn telemetry(&self) -> ControllerTelemetry {
        *self.telemetry_ref()
    }

    /// As `telemetry`, without the copy (the SITL recorder reads two of its vectors every step).
    #[inline]
    pub fn telemetry_ref(&self) -> &ControllerTelemetry {
        match self {
            Controller::Adaptive(controller) => controller.telemetry_ref(),
            Controller::Pid(controller) => controller.telemetry_ref(),
            Controller::FiniteTime(controller) => controller.telemetry_ref(),
        }
    }

    pub fn kind(&self) -> ControllerKind {
        match self {
            Controller::Adaptive(controller) => controller.kind(),
            Controller::Pid(_) => ControllerKind::Pid,
            Controller::FiniteTime(_) => ControllerKind::Fftc,
        }
    }

    /// Applies new gains from the next step on. A change of kind builds a fresh controller;
    /// otherwise the internal states (gains, integrators) are kept.
    pub fn reconfigure(&mut self, config: &ControllerConfig, plant_inertia_diag: Vector3<f64>) {
        if config.kind != self.kind() {
            *self = Controller::new(config, plant_inertia_diag);
            return;
        }
        match self {
            Controller::Adaptive(controller) => controller.reconfigure(config, plant_inertia_diag),
            Controller::Pid(controller) => controller.reconfigure(config, plant_inertia_diag),
            Controller::FiniteTime(controller) => {
                controller.reconfigure(config, plant_inertia_diag)
            }
        }
    }

    /// Forgets all internal state (a new run or a re-armed vehicle).
    pub fn reset(&mut self) {
        match self {
            Controller::Adaptive(controller) => controller.reset(),
            Controller::Pid(controller) => controller.reset(),
            Controller::FiniteTime(controller) => controller.reset(),
        }
    }
}

#[cfg(test)]
mod kind_tests {
    use super::ControllerKind;

    /// The names (scenario files, `--controller`) and the wire indices (AUV_CONTROLLER_KIND,
    /// the `controller.kind` parameter) are fixed: ground stations and files depend on them.
    #[test]
    fn names_and_wire_indices_are_fixed() {
        let expected = [
            (ControllerKind::Dlasmc, "dlasmc", 0),
            (ControllerKind::DlasmcPlus, "dlasmc+", 3),
            (ControllerKind::CiDlasmc, "ci-dlasmc", 4),
            (ControllerKind::FixedSmc, "fixed-smc", 1),
            (ControllerKind::Pid, "pid", 2),
            (ControllerKind::Fftc, "fftc", 5),
        ];
        assert_eq!(
            ControllerKind::ALL,
            expected.map(|(kind, _, _)| kind).as_slice()
        );
        for (kind, name, index) in expected {
            assert_eq!(kind.name(), name);
            assert_eq!(kind.index(), index);
            assert_eq!(ControllerKind::from_name(name), Some(kind));
            assert_eq!(ControllerKind::from_index(index), Some(kind));
            // The scenario's TOML spells it as `--controller` does.
            let toml_name: String = toml::Value::try_from(kind)
                .unwrap()
                .as_str()
                .unwrap()
                .into();
            assert_eq!(toml_name, name);
        }
        assert_eq!(ControllerKind::from_name("DLASMC"), None);
        assert_eq!(ControllerKind::from_index(6), None);
        assert_eq!(
            ControllerKind::names(),
            "dlasmc, dlasmc+, ci-dlasmc, fixed-smc, pid, fftc"
        );
    }
}

#[cfg(test)]
mod fftc_config_tests {
    use super::ControllerConfig;

    /// What `validate` says of `config`.
    fn refusal(config: ControllerConfig) -> String {
        config.validate().expect_err("refused")
    }

    /// The fftc gains' rules: each refusal names the key, the value and the rule.
    #[test]
    fn bad_fftc_gains_are_refused_with_key_value_and_rule() {
        let base = ControllerConfig::default();
        assert_eq!(base.validate(), Ok(()));
        let cases = [
            (
                ControllerConfig {
                    fftc_rate_exponent: 2.0,
                    ..base.clone()
                },
                "controller.fftc_rate_exponent = 2: must be in (1, 2)",
            ),
            (
                ControllerConfig {
                    fftc_rate_exponent: 1.0,
                    ..base.clone()
                },
                "controller.fftc_rate_exponent = 1: must be in (1, 2)",
            ),
            (
                ControllerConfig {
                    fftc_error_exponent: 1.5,
                    ..base.clone()
                },
                "controller.fftc_error_exponent = 1.5: must be > controller.fftc_rate_exponent (1.5)",
            ),
            (
                ControllerConfig {
                    fftc_error_gain: 0.0,
                    ..base.clone()
                },
                "controller.fftc_error_gain = 0: must be > 0",
            ),
            (
                ControllerConfig {
                    fftc_rate_gain: -1.0,
                    ..base.clone()
                },
                "controller.fftc_rate_gain = -1: must be > 0",
            ),
            (
                ControllerConfig {
                    fftc_switching_gain: 0.0,
                    ..base.clone()
                },
                "controller.fftc_switching_gain = 0: must be > 0",
            ),
            (
                ControllerConfig {
                    fftc_adaptation_gain: -0.5,
                    ..base.clone()
                },
                "controller.fftc_adaptation_gain = -0.5: must be > 0",
            ),
            (
                ControllerConfig {
                    fftc_initial_bound: -1.0,
                    ..base.clone()
                },
                "controller.fftc_initial_bound = -1: must be >= 0",
            ),
            (
                ControllerConfig {
                    fftc_boundary_layer: f64::NAN,
                    ..base.clone()
                },
                "controller.fftc_boundary_layer = NaN: must be >= 0",
            ),
        ];
        for (config, expected) in cases {
            assert_eq!(refusal(config), expected);
        }
        // The edges that are allowed: no boundary layer (sign), no initial bound.
        // The model feed-forward is a share of the model's force.
        for (share, refused) in [(-0.1, true), (0.0, false), (1.0, false), (1.5, true)] {
            let config = ControllerConfig {
                model_feedforward: share,
                ..base.clone()
            };
            let expected = format!("controller.model_feedforward = {share}: must be in [0, 1]");
            assert_eq!(config.validate().err(), refused.then_some(expected));
        }
        let edges = ControllerConfig {
            fftc_boundary_layer: 0.0,
            fftc_initial_bound: 0.0,
            fftc_error_exponent: 1.51,
            ..base
        };
        assert_eq!(edges.validate(), Ok(()));
    }
}
