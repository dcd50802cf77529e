//! The 3-DOF plant, eqs. (1)-(13): `M nu_dot + C(nu_r) nu_r + D(nu_r) nu_r = tau + tau_E`,
//! `eta_dot = J(psi) nu`.

use nalgebra::{Matrix3, Vector3};

use auvpilot_core::vehicle::VehicleSpec;

/// `J(psi)^T v_c`: the current `[Vc_north, Vc_east]` seen in the body frame.
#[inline(always)]
pub fn current_in_body(heading_sin_cos: (f64, f64), current_ned: &[f64; 2]) -> Vector3<f64> {
    let (sin, cos) = heading_sin_cos;
    Vector3::new(
        cos * current_ned[0] + sin * current_ned[1],
        -sin * current_ned[0] + cos * current_ned[1],
        0.0,
    )
}

/// Position/heading in NED and velocity in the body frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantState {
    pub eta_ned: Vector3<f64>,
    pub nu_body: Vector3<f64>,
}

/// Rigid-body plus added-mass inertia and hydrodynamic damping of one vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plant {
    /// Diagonal of `M`: `m11 = m - X_udot`, `m22 = m - Y_vdot`, `m33 = I_z - N_rdot`.
    pub inertia_diag: Vector3<f64>,
    /// Linear damping `[-X_u, -Y_v, -N_r]`.
    pub linear_damping: Vector3<f64>,
    /// Quadratic damping `[-X_uu, -Y_vv, -N_rr]`.
    pub quadratic_damping: Vector3<f64>,
    /// `1 / diag(M)`, so the step multiplies instead of divides.
    inverse_inertia_diag: Vector3<f64>,
}

impl Plant {
    pub fn from_spec(spec: &VehicleSpec) -> Self {
        let h = &spec.hydrodynamics;
        let inertia_diag = spec.inertia_diag();
        Plant {
            inertia_diag,
            linear_damping: Vector3::new(-h.x_u, -h.y_v, -h.n_r),
            quadratic_damping: Vector3::new(-h.x_uu, -h.y_vv, -h.n_rr),
            inverse_inertia_diag: inertia_diag.map(|m| 1.0 / m),
        }
    }

    /// `M` of eq. (3).
    pub fn inertia(&self) -> Matrix3<f64> {
        Matrix3::from_diagonal(&self.inertia_diag)
    }

    /// `C(nu) nu` with Fossen's skew-symmetric `C` (eq. (4)).
    #[inline]
    pub fn coriolis_force(&self, nu: &Vector3<f64>) -> Vector3<f64> {
        let (m11, m22) = (self.inertia_diag[0], self.inertia_diag[1]);
        let (u, v, r) = (nu[0], nu[1], nu[2]);
        Vector3::new(-m22 * v * r, m11 * u * r, m22 * v * u - m11 * u * v)
    }

    /// `D(nu) nu` of eq. (5): linear plus quadratic damping.
    #[inline]
    pub fn damping_force(&self, nu: &Vector3<f64>) -> Vector3<f64> {
        let mut force = Vector3::zeros();
        for axis in 0..3 {
            let coefficient =
                self.linear_damping[axis] + self.quadratic_damping[axis] * nu[axis].abs();
            force[axis] = coefficient * nu[axis];
        }
        force
    }

    /// State derivative. `current_ned` is the ocean current `[Vc_north, Vc_east]` that enters the
    /// Coriolis and damping terms through the relative velocity `nu_r = nu - J^T v_c`.
    pub fn derivative(
        &self,
        state: &PlantState,
        wrench_body: &Vector3<f64>,
        environment_force_body: &Vector3<f64>,
        current_ned: &[f64; 2],
    ) -> PlantState {
        let (sin, cos) = state.eta_ned[2].sin_cos();
        self.derivative_with_heading(
            state,
            (sin, cos),
            wrench_body,
            environment_force_body,
            current_ned,
        )
    }

    /// As `derivative`, with `(sin psi, cos psi)` of the state's heading already known.
    #[inline(always)]
    pub fn derivative_with_heading(
        &self,
        state: &PlantState,
        heading_sin_cos: (f64, f64),
        wrench_body: &Vector3<f64>,
        environment_force_body: &Vector3<f64>,
        current_ned: &[f64; 2],
    ) -> PlantState {
        let nu_relative = state.nu_body - current_in_body(heading_sin_cos, current_ned);
        let applied_force_body = wrench_body + environment_force_body;
        self.derivative_relative(state, heading_sin_cos, &nu_relative, &applied_force_body)
    }

    /// The derivative given the relative velocity `nu_r` and the applied force
    /// `tau + tau_E`: what `derivative_with_heading` computes once the current is accounted for
    /// (the simulator's step calls it directly, and skips the current in still water).
    #[inline(always)]
    pub fn derivative_relative(
        &self,
        state: &PlantState,
        heading_sin_cos: (f64, f64),
        nu_relative: &Vector3<f64>,
        applied_force_body: &Vector3<f64>,
    ) -> PlantState {
        let (sin, cos) = heading_sin_cos;
        let nu = &state.nu_body;
        // A constant (irrotational) current: the rigid-body and added-mass terms both act on the
        // relative velocity, the standard simplification of Fossen (2011), sec. 10.3.
        let hydro = self.coriolis_force(nu_relative) + self.damping_force(nu_relative);
        // eq. (1): M nu_dot = tau + tau_E - C(nu_r) nu_r - D(nu_r) nu_r.
        let net = applied_force_body - hydro;
        PlantState {
            // eq. (2): eta_dot = J(psi) nu.
            eta_ned: Vector3::new(cos * nu[0] - sin * nu[1], sin * nu[0] + cos * nu[1], nu[2]),
            nu_body: net.component_mul(&self.inverse_inertia_diag),
        }
    }
}

impl PlantState {
    pub fn zero() -> Self {
        PlantState {
            eta_ned: Vector3::zeros(),
            nu_body: Vector3::zeros(),
        }
    }

    #[inline(always)]
    pub(crate) fn add_scaled(&self, derivative: &PlantState, scale: f64) -> PlantState {
        PlantState {
            eta_ned: self.eta_ned + derivative.eta_ned * scale,
            nu_body: self.nu_body + derivative.nu_body * scale,
        }
    }

    pub fn is_finite(&self) -> bool {
        let (eta, nu) = (&self.eta_ned, &self.nu_body);
        [eta[0], eta[1], eta[2], nu[0], nu[1], nu[2]]
            .iter()
            .all(|v| v.is_finite())
    }
}

/// Where an RK4 stage sits in the step: at `t`, at `t + dt/2` (stages 2 and 3), or at `t + dt`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RkStage {
    Start,
    Middle,
    End,
}

/// One classical RK4 step of `dx/dt = f(stage, x)` over `[t, t + dt]` with the input held.
#[inline]
pub fn rk4_step(
    state: &PlantState,
    dt_s: f64,
    mut derivative: impl FnMut(RkStage, &PlantState) -> PlantState,
) -> PlantState {
    let half = 0.5 * dt_s;
    let k1 = derivative(RkStage::Start, state);
    let k2 = derivative(RkStage::Middle, &state.add_scaled(&k1, half));
    let k3 = derivative(RkStage::Middle, &state.add_scaled(&k2, half));
    let k4 = derivative(RkStage::End, &state.add_scaled(&k3, dt_s));
    rk4_combine(state, [&k1, &k2, &k3, &k4], dt_s)
}

/// The RK4 update `x + dt/6 (k1 + 2 k2 + 2 k3 + k4)` from the four stage derivatives.
#[inline(always)]
pub(crate) fn rk4_combine(state: &PlantState, k: [&PlantState; 4], dt_s: f64) -> PlantState {
    let [k1, k2, k3, k4] = k;
    PlantState {
        eta_ned: state.eta_ned
            + (k1.eta_ned + 2.0 * k2.eta_ned + 2.0 * k3.eta_ned + k4.eta_ned) * (dt_s / 6.0),
        nu_body: state.nu_body
            + (k1.nu_body + 2.0 * k2.nu_body + 2.0 * k3.nu_body + k4.nu_body) * (dt_s / 6.0),
    }
}
