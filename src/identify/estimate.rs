//! The estimation maths (sans-IO): the thrust model, the least-squares fit of the 3-DOF
//! plant of eqs. (1)-(5) and the open-loop prediction that judges it.
//!
//! The plant, per axis, `M nu_dot = tau - C(nu) nu - D(nu) nu`:
//!   m11 u_dot = tau_u + m22 v r - (d_u + d_uu |u|) u
//!   m22 v_dot = tau_v - m11 u r - (d_v + d_vv |v|) v
//!   m33 r_dot = tau_r - (m22 - m11) u v - (d_r + d_rr |r|) r
//! is linear in `theta = (m11, m22, m33, d_u, d_uu, d_v, d_vv, d_r, d_rr)`. Integrated over a
//! window `[a, b]` it needs no differentiated measurement:
//!   m11 (u_b - u_a) - m22 int(v r) + d_u int(u) + d_uu int(|u| u) = int(tau_u), ...
//! one row per axis and window. The force `tau` comes from the commands through the thrust
//! model (latency, dead band, curve, lag) and the base vehicle's thrusters; the model's four
//! figures are chosen on a grid by the least residual. Force scale and inertia trade one for
//! one in such data (doubling every force, mass and damping gives the same motion), so the
//! thrusters' full-scale force is taken from the base vehicle and everything else is measured
//! against it.

use nalgebra::{DMatrix, DVector, Vector3};

use auvpilot_core::allocation::{Allocation, MAX_THRUSTERS};
use auvpilot_core::thrusters::{apply_dead_band, ThrusterDynamicsSpec};
use auvpilot_sim::thrusters::ThrusterDynamics;

use super::series::{Series, GRID_DT_S};

/// How a thruster's thrust follows its command `c` in [-1, 1] beyond the dead band.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CurveKind {
    /// Thrust proportional to `c`.
    Linear,
    /// Thrust proportional to `c |c|` (a propeller's thrust against its speed command).
    Quadratic,
}

impl CurveKind {
    pub fn name(self) -> &'static str {
        match self {
            CurveKind::Linear => "linear",
            CurveKind::Quadratic => "quadratic",
        }
    }

    fn apply(self, command: f64) -> f64 {
        match self {
            CurveKind::Linear => command,
            CurveKind::Quadratic => command * command.abs(),
        }
    }
}

/// From command to thrust: when it arrives, what it does, how fast.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThrustModel {
    pub curve: CurveKind,
    /// Commands below this magnitude give no thrust.
    pub dead_band: f64,
    /// First-order lag of the thrust behind the command.
    pub time_constant_s: f64,
    /// From the command's stamp to its effect.
    pub latency_s: f64,
}

/// The grid the thrust model is chosen on.
pub const DEAD_BANDS: [f64; 7] = [0.0, 0.02, 0.04, 0.06, 0.08, 0.1, 0.15];
pub const TIME_CONSTANTS_S: [f64; 6] = [0.0, 0.05, 0.1, 0.15, 0.2, 0.3];
pub const LATENCIES_S: [f64; 7] = [0.0, 0.04, 0.08, 0.12, 0.16, 0.2, 0.3];
pub const CURVES: [CurveKind; 2] = [CurveKind::Linear, CurveKind::Quadratic];

/// Every model of the grid.
pub fn model_grid() -> Vec<ThrustModel> {
    let mut models = Vec::new();
    for curve in CURVES {
        for dead_band in DEAD_BANDS {
            for time_constant_s in TIME_CONSTANTS_S {
                for latency_s in LATENCIES_S {
                    models.push(ThrustModel {
                        curve,
                        dead_band,
                        time_constant_s,
                        latency_s,
                    });
                }
            }
        }
    }
    models
}

/// The body wrench `tau` at each grid time of `series` under `model`.
pub fn wrench_series(
    series: &Series,
    allocation: &Allocation,
    model: &ThrustModel,
) -> Vec<Vector3<f64>> {
    let spec = ThrusterDynamicsSpec {
        time_constant_s: model.time_constant_s,
        ..ThrusterDynamicsSpec::default()
    };
    let mut dynamics = ThrusterDynamics::new(spec, GRID_DT_S);
    let channels = allocation.channels;
    let mut shaped = [0.0f32; MAX_THRUSTERS];
    let mut thrust = [0.0f32; MAX_THRUSTERS];
    let mut hint = 0usize;
    series
        .time_s
        .iter()
        .map(|&t| {
            shaped.fill(0.0);
            if let Some(commands) = series.commands_at(t - model.latency_s, &mut hint) {
                for (out, &command) in shaped.iter_mut().zip(commands).take(channels) {
                    let command = apply_dead_band(command.clamp(-1.0, 1.0), model.dead_band);
                    *out = model.curve.apply(command) as f32;
                }
            }
            dynamics.step(&shaped[..channels], &mut thrust);
            allocation.wrench_from_commands(&thrust[..channels])
        })
        .collect()
}

/// Index of each parameter in `theta`.
pub const M11: usize = 0;
pub const M22: usize = 1;
pub const M33: usize = 2;
/// Linear and quadratic damping of axis `a`: `LINEAR[a]`, `QUADRATIC[a]`.
pub const LINEAR: [usize; 3] = [3, 5, 7];
pub const QUADRATIC: [usize; 3] = [4, 6, 8];
pub const PARAMETERS: usize = 9;

/// The regression's rows: for each row its axis, regressors and right-hand side.
#[derive(Debug, Clone, Default)]
pub struct Rows {
    pub axis: Vec<usize>,
    pub regressors: Vec<[f64; PARAMETERS]>,
    pub rhs: Vec<f64>,
}

/// The window of one row.
pub const WINDOW_S: f64 = 1.0;

/// Trapezoid integral over grid indices `a..=b`.
fn integral(a: usize, b: usize, f: impl Fn(usize) -> f64) -> f64 {
    (a..b).map(|k| 0.5 * (f(k) + f(k + 1)) * GRID_DT_S).sum()
}

/// Appends the rows of the windows `[a, a + WINDOW]` inside `span` (grid indices) of `series`,
/// for the axes in `axes`.
pub fn add_rows(
    rows: &mut Rows,
    series: &Series,
    tau: &[Vector3<f64>],
    span: (usize, usize),
    axes: [bool; 3],
) {
    let steps = (WINDOW_S / GRID_DT_S).round() as usize;
    let nu = &series.nu;
    let mut a = span.0;
    while a + steps <= span.1 {
        let b = a + steps;
        let int = |f: &dyn Fn(&[f64; 3]) -> f64| integral(a, b, |k| f(&nu[k]));
        let int_uv = int(&|n| n[0] * n[1]);
        let mut surge = [0.0; PARAMETERS];
        surge[M11] = nu[b][0] - nu[a][0];
        surge[M22] = -int(&|n| n[1] * n[2]);
        surge[LINEAR[0]] = int(&|n| n[0]);
        surge[QUADRATIC[0]] = int(&|n| n[0].abs() * n[0]);
        let mut sway = [0.0; PARAMETERS];
        sway[M22] = nu[b][1] - nu[a][1];
        sway[M11] = int(&|n| n[0] * n[2]);
        sway[LINEAR[1]] = int(&|n| n[1]);
        sway[QUADRATIC[1]] = int(&|n| n[1].abs() * n[1]);
        let mut yaw = [0.0; PARAMETERS];
        yaw[M33] = nu[b][2] - nu[a][2];
        yaw[M22] = int_uv;
        yaw[M11] = -int_uv;
        yaw[LINEAR[2]] = int(&|n| n[2]);
        yaw[QUADRATIC[2]] = int(&|n| n[2].abs() * n[2]);
        for (axis, regressors) in [surge, sway, yaw].into_iter().enumerate() {
            if axes[axis] {
                rows.axis.push(axis);
                rows.regressors.push(regressors);
                rows.rhs.push(integral(a, b, |k| tau[k][axis]));
            }
        }
        a = b;
    }
}

/// A least-squares solution: `theta`, its 95 % half-widths, the weighted residual.
#[derive(Debug, Clone, PartialEq)]
pub struct Fit {
    pub theta: [f64; PARAMETERS],
    pub half_width_95: [f64; PARAMETERS],
    /// Weighted residual sum of squares.
    pub rss: f64,
    pub rows: usize,
    /// Parameters estimated (not held at their bound or given).
    pub free: usize,
}

/// Least squares over `rows` with `theta[i]` fixed at `fixed[i]` where given, the damping
/// held >= 0 (a damping that comes out negative is fixed at 0 and the rest refitted: an
/// active set on nalgebra's SVD solve). Rows are weighted by their axis's RMS right-hand side,
/// so that newtons and newton-metres count alike. `None` when the rows cannot fix `theta`.
pub fn solve(rows: &Rows, fixed: &[Option<f64>; PARAMETERS]) -> Option<Fit> {
    let mut fixed = *fixed;
    for _ in 0..PARAMETERS {
        let fit = solve_once(rows, &fixed)?;
        let negative = LINEAR
            .iter()
            .chain(QUADRATIC.iter())
            .copied()
            .filter(|&i| fixed[i].is_none() && fit.theta[i] < 0.0)
            .min_by(|&a, &b| fit.theta[a].total_cmp(&fit.theta[b]));
        match negative {
            Some(index) => fixed[index] = Some(0.0),
            None => return Some(fit),
        }
    }
    None
}

/// Each axis's RMS right-hand side (1 for an axis without rows).
fn axis_weights(rows: &Rows) -> [f64; 3] {
    let mut sum = [0.0; 3];
    let mut count = [0usize; 3];
    for (axis, rhs) in rows.axis.iter().zip(&rows.rhs) {
        sum[*axis] += rhs * rhs;
        count[*axis] += 1;
    }
    std::array::from_fn(|a| {
        let rms = (sum[a] / count[a].max(1) as f64).sqrt();
        if rms > 0.0 {
            1.0 / rms
        } else {
            1.0
        }
    })
}

fn solve_once(rows: &Rows, fixed: &[Option<f64>; PARAMETERS]) -> Option<Fit> {
    let free: Vec<usize> = (0..PARAMETERS).filter(|&i| fixed[i].is_none()).collect();
    let n = rows.rhs.len();
    if n <= free.len() {
        return None;
    }
    let weights = axis_weights(rows);
    let mut a = DMatrix::<f64>::zeros(n, free.len());
    let mut b = DVector::<f64>::zeros(n);
    for row in 0..n {
        let w = weights[rows.axis[row]];
        let regressors = &rows.regressors[row];
        let known: f64 = (0..PARAMETERS)
            .filter_map(|i| fixed[i].map(|value| value * regressors[i]))
            .sum();
        b[row] = w * (rows.rhs[row] - known);
        for (column, &i) in free.iter().enumerate() {
            a[(row, column)] = w * regressors[i];
        }
    }
    let solution = a.clone().svd(true, true).solve(&b, 1e-12).ok()?;
    let residual = &a * &solution - &b;
    let rss = residual.norm_squared();
    let sigma2 = rss / (n - free.len()) as f64;
    let covariance = (a.transpose() * &a).try_inverse()?;
    let mut theta = [0.0; PARAMETERS];
    let mut half_width_95 = [0.0; PARAMETERS];
    for i in 0..PARAMETERS {
        if let Some(value) = fixed[i] {
            theta[i] = value;
        }
    }
    for (column, &i) in free.iter().enumerate() {
        theta[i] = solution[column];
        half_width_95[i] = 1.96 * (sigma2 * covariance[(column, column)]).max(0.0).sqrt();
    }
    if theta[M11] <= 0.0 || theta[M22] <= 0.0 || theta[M33] <= 0.0 {
        return None;
    }
    Some(Fit {
        theta,
        half_width_95,
        rss,
        rows: n,
        free: free.len(),
    })
}

/// `nu_dot` of the identified plant at `nu` under `tau`.
fn acceleration(theta: &[f64; PARAMETERS], nu: &[f64; 3], tau: &Vector3<f64>) -> [f64; 3] {
    let (m11, m22, m33) = (theta[M11], theta[M22], theta[M33]);
    let (u, v, r) = (nu[0], nu[1], nu[2]);
    let damping =
        |axis: usize, x: f64| (theta[LINEAR[axis]] + theta[QUADRATIC[axis]] * x.abs()) * x;
    [
        (tau[0] + m22 * v * r - damping(0, u)) / m11,
        (tau[1] - m11 * u * r - damping(1, v)) / m22,
        (tau[2] - (m22 - m11) * u * v - damping(2, r)) / m33,
    ]
}

/// The shortest `m / (dD/dx)` of the three axes up to 2 m/s (rad/s): the model's stiffest mode.
fn fastest_time_constant_s(theta: &[f64; PARAMETERS]) -> f64 {
    [M11, M22, M33]
        .into_iter()
        .enumerate()
        .map(|(axis, m)| theta[m] / (theta[LINEAR[axis]] + 4.0 * theta[QUADRATIC[axis]]).max(1e-9))
        .fold(f64::INFINITY, f64::min)
}

/// The identified plant flown open loop from `nu[span.0]` under `tau` over `span` (RK4, the
/// wrench held over each grid step).
pub fn simulate(
    theta: &[f64; PARAMETERS],
    start: [f64; 3],
    tau: &[Vector3<f64>],
    span: (usize, usize),
) -> Vec<[f64; 3]> {
    let mut nu = start;
    let mut out = Vec::with_capacity(span.1 - span.0 + 1);
    out.push(nu);
    // Substeps: RK4 is stable to about 2.8 time constants, and a light, heavily damped axis
    // (ArduSub's SITL yaw) can be faster than the grid step.
    let substeps = (GRID_DT_S / (0.5 * fastest_time_constant_s(theta)))
        .ceil()
        .clamp(1.0, 400.0);
    let h = GRID_DT_S / substeps;
    let add = |x: &[f64; 3], k: &[f64; 3], s: f64| std::array::from_fn(|i| x[i] + s * k[i]);
    for force in &tau[span.0..span.1] {
        for _ in 0..substeps as usize {
            let k1 = acceleration(theta, &nu, force);
            let k2 = acceleration(theta, &add(&nu, &k1, h / 2.0), force);
            let k3 = acceleration(theta, &add(&nu, &k2, h / 2.0), force);
            let k4 = acceleration(theta, &add(&nu, &k3, h), force);
            nu = std::array::from_fn(|i| {
                nu[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
            });
        }
        out.push(nu);
    }
    out
}

/// Squared-error sums and measured extremes per axis, to make an NRMSE of several spans.
#[derive(Debug, Clone, Copy)]
pub struct ErrorSums {
    pub squared: [f64; 3],
    pub count: usize,
    pub min: [f64; 3],
    pub max: [f64; 3],
}

impl Default for ErrorSums {
    fn default() -> Self {
        ErrorSums {
            squared: [0.0; 3],
            count: 0,
            min: [f64::INFINITY; 3],
            max: [f64::NEG_INFINITY; 3],
        }
    }
}

impl ErrorSums {
    pub fn add(&mut self, measured: &[f64; 3], predicted: &[f64; 3]) {
        for axis in 0..3 {
            let error = predicted[axis] - measured[axis];
            self.squared[axis] += error * error;
            self.min[axis] = self.min[axis].min(measured[axis]);
            self.max[axis] = self.max[axis].max(measured[axis]);
        }
        self.count += 1;
    }

    /// RMS error over the measured range, per axis (NaN without samples).
    pub fn nrmse(&self) -> [f64; 3] {
        std::array::from_fn(|axis| {
            let rms = (self.squared[axis] / self.count as f64).sqrt();
            rms / (self.max[axis] - self.min[axis])
        })
    }
}

/// The half-open interval of the grid values whose residual is within the 95 % likelihood
/// bound of the best (`rss <= best (1 + 3.84 / dof)`): a confidence set for one grid figure.
pub fn grid_interval(candidates: &[(f64, f64)], best_rss: f64, dof: usize) -> (f64, f64) {
    let bound = best_rss * (1.0 + 3.84 / dof.max(1) as f64);
    let inside = candidates
        .iter()
        .filter(|(_, rss)| *rss <= bound)
        .map(|(value, _)| *value);
    inside.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
        (lo.min(v), hi.max(v))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn simulate_reaches_the_steady_speed_of_the_damping() {
        // m11 = 10, d_u = 5, d_uu = 20: 10 N gives 5 u + 20 u^2 = 10, u = 0.5931.
        let mut theta = [1.0; PARAMETERS];
        theta[M11] = 10.0;
        theta[LINEAR[0]] = 5.0;
        theta[QUADRATIC[0]] = 20.0;
        let tau = vec![Vector3::new(10.0, 0.0, 0.0); 2001];
        let out = simulate(&theta, [0.0; 3], &tau, (0, 2000));
        let steady = (-5.0 + (25.0f64 + 800.0).sqrt()) / 40.0;
        assert!(
            (out[2000][0] - steady).abs() < 1e-6,
            "{} vs {steady}",
            out[2000][0]
        );
    }

    #[test]
    fn a_negative_damping_is_held_at_zero() {
        // Rows of u_dot = (tau - 2 u) / 4 with the quadratic term absent: the fit must not
        // trade a negative quadratic damping against a larger linear one.
        let mut rows = Rows::default();
        for k in 0..40 {
            let u = 0.05 * k as f64;
            let mut regressors = [0.0; PARAMETERS];
            regressors[M11] = 0.1 * (k % 3) as f64;
            regressors[LINEAR[0]] = u;
            regressors[QUADRATIC[0]] = u * u;
            rows.axis.push(0);
            rows.rhs
                .push(4.0 * regressors[M11] + 2.0 * u - 0.01 * u * u);
            rows.regressors.push(regressors);
        }
        let mut fixed = [Some(1.0); PARAMETERS];
        for i in [M11, LINEAR[0], QUADRATIC[0]] {
            fixed[i] = None;
        }
        let fit = solve(&rows, &fixed).unwrap();
        assert_eq!(fit.theta[QUADRATIC[0]], 0.0);
        assert!(fit.theta[LINEAR[0]] > 1.9, "{:?}", fit.theta);
    }
}
