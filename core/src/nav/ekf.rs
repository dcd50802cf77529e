//! The extended Kalman filter: state, model, prediction, fusion and the out-of-sequence replay.
//!
//! State (9): `x = [N, E, psi, u, v, r, b_u, b_v, b_r]`, NED pose, body velocity, and a body-frame
//! disturbance acceleration `b` (random walk: currents, model error, slow external forces).
//! Process model, the vehicle's own equations of motion (Fossen's 3-DOF form):
//!
//! ```text
//! eta_dot = J(psi) nu
//! nu_dot  = M^-1 (tau_thr - C(nu) nu - D(nu) nu) + b
//! b_dot   = w_b
//! ```
//!
//! `tau_thr` is the thrust the filter's thruster model (lag, dead band, rate limit) makes of the
//! commands actually sent, so the prediction to a control instant accounts for thrust still
//! building up. Discretised by Heun's method in sub-steps of at most `MAX_STEP_S`; the covariance
//! by `F = I + A h`, `P = F P F^T + Q h` with `A` the analytic Jacobian.

use std::collections::VecDeque;

use nalgebra::{SMatrix, SVector, Vector3};

use super::config::NavConfig;
use crate::allocation::{Allocation, MAX_THRUSTERS};
use crate::maths::wrap_angle_rad;
use crate::thrusters::apply_dead_band;
use crate::vehicle::VehicleSpec;

pub type State = SVector<f64, 9>;
pub type Covariance = SMatrix<f64, 9, 9>;

/// One scalar measurement row: `(z, h(x), H, R, heading?)`.
type Row = (f64, f64, SVector<f64, 9>, f64, bool);

/// Longest integration sub-step of the state.
const MAX_STEP_S: f64 = 0.01;
/// Longest step of the covariance propagation.
const COVARIANCE_STEP_S: f64 = 0.05;

/// The vehicle's rigid-body, added-mass and damping figures, as the filter uses them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NavModel {
    pub inertia_diag: Vector3<f64>,
    pub linear_damping: Vector3<f64>,
    pub quadratic_damping: Vector3<f64>,
}

impl NavModel {
    pub fn from_spec(spec: &VehicleSpec) -> Self {
        let h = &spec.hydrodynamics;
        NavModel {
            inertia_diag: Vector3::new(
                spec.mass_kg - h.x_udot,
                spec.mass_kg - h.y_vdot,
                spec.yaw_inertia_kg_m2 - h.n_rdot,
            ),
            linear_damping: Vector3::new(-h.x_u, -h.y_v, -h.n_r),
            quadratic_damping: Vector3::new(-h.x_uu, -h.y_vv, -h.n_rr),
        }
    }

    /// `nu_dot` (without `b`) for body velocity `nu` and thrust `tau`.
    #[inline]
    fn acceleration(&self, nu: &Vector3<f64>, tau: &Vector3<f64>) -> Vector3<f64> {
        let m = &self.inertia_diag;
        let (u, v, r) = (nu[0], nu[1], nu[2]);
        // C(nu) nu of Fossen's skew-symmetric C, and D(nu) nu linear plus quadratic.
        let coriolis = Vector3::new(-m[1] * v * r, m[0] * u * r, (m[1] - m[0]) * u * v);
        let damping = Vector3::new(
            (self.linear_damping[0] + self.quadratic_damping[0] * u.abs()) * u,
            (self.linear_damping[1] + self.quadratic_damping[1] * v.abs()) * v,
            (self.linear_damping[2] + self.quadratic_damping[2] * r.abs()) * r,
        );
        (tau - coriolis - damping).component_div(m)
    }
}

/// The commanded channels' thrust, as the filter's thruster model has them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThrustState {
    pub channels: [f64; MAX_THRUSTERS],
}

/// The thrusters as the filter models them.
#[derive(Debug, Clone)]
pub struct ThrustModel {
    pub allocation: Allocation,
    pub time_constant_s: f64,
    pub dead_band: f64,
    pub rate_limit_per_s: f64,
}

impl ThrustModel {
    /// Advances `state` over `h` towards `commands`.
    #[inline]
    fn advance(&self, state: &mut ThrustState, commands: &[f32; MAX_THRUSTERS], h: f64) {
        let gain = if self.time_constant_s > 0.0 {
            1.0 - (-h / self.time_constant_s).exp()
        } else {
            1.0
        };
        let max_change = if self.rate_limit_per_s > 0.0 {
            self.rate_limit_per_s * h
        } else {
            f64::INFINITY
        };
        for (thrust, command) in state.channels.iter_mut().zip(commands.iter()) {
            let command = f64::from(*command);
            let command = if command.is_finite() {
                command.clamp(-1.0, 1.0)
            } else {
                0.0
            };
            let target = apply_dead_band(command, self.dead_band);
            *thrust += (gain * (target - *thrust)).clamp(-max_change, max_change);
        }
    }

    /// The body wrench of the channels' thrust.
    #[inline]
    fn wrench(&self, state: &ThrustState) -> Vector3<f64> {
        let mut normalised = [0.0f32; MAX_THRUSTERS];
        for (out, thrust) in normalised.iter_mut().zip(state.channels.iter()) {
            *out = *thrust as f32;
        }
        self.allocation
            .wrench_from_commands(&normalised[..self.allocation.channels])
    }
}

/// The filter's belief at one time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Posterior {
    pub time_s: f64,
    pub x: State,
    pub p: Covariance,
    pub thrust: ThrustState,
}

/// A measurement in the filter's terms.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Measurement {
    /// ATTITUDE: heading, yaw rate.
    Attitude { yaw_rad: f64, yaw_rate_rad_s: f64 },
    /// LOCAL_POSITION_NED: NED position and velocity.
    Position {
        north_m: f64,
        east_m: f64,
        north_velocity_m_s: f64,
        east_velocity_m_s: f64,
    },
}

impl Measurement {
    pub fn is_finite(&self) -> bool {
        match *self {
            Measurement::Attitude {
                yaw_rad,
                yaw_rate_rad_s,
            } => yaw_rad.is_finite() && yaw_rate_rad_s.is_finite(),
            Measurement::Position {
                north_m,
                east_m,
                north_velocity_m_s,
                east_velocity_m_s,
            } => [north_m, east_m, north_velocity_m_s, east_velocity_m_s]
                .iter()
                .all(|v| v.is_finite()),
        }
    }

    /// Index of the stream (for per-stream counts).
    pub fn stream(&self) -> usize {
        match self {
            Measurement::Attitude { .. } => 0,
            Measurement::Position { .. } => 1,
        }
    }
}

/// A measurement at its sampling time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stamped {
    pub time_s: f64,
    pub measurement: Measurement,
}

impl Stamped {
    /// Stamped with the plant's boot time as the state messages carry it (whole ms).
    pub fn at_boot_ms(time_boot_ms: u32, measurement: Measurement) -> Self {
        Stamped {
            time_s: f64::from(time_boot_ms) / 1000.0,
            measurement,
        }
    }
}

/// What became of a measurement.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fusion {
    /// Fused in order.
    Fused,
    /// Older than the newest fused: fused at its place, the newer ones re-fused after it.
    OutOfSequence,
    /// Older than the history the filter keeps: refused.
    TooLate,
    /// The same stream at the same time again: refused.
    Duplicate,
    /// Beyond the gate: refused.
    Outlier,
    /// An outlier once too often in a row: the filter re-initialised its states from it.
    Reset,
    /// Held until the filter can start (it needs a heading and a position).
    Waiting,
    /// The filter started from this measurement and the waiting one.
    Started,
}

/// Counts of what the filter did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FilterCounters {
    pub fused: u64,
    pub out_of_sequence: u64,
    pub too_late: u64,
    pub duplicate: u64,
    pub outliers: u64,
    pub resets: u64,
}

/// One entry of the history: a fused measurement and the belief just after it.
#[derive(Debug, Clone, Copy)]
struct Entry {
    stamped: Stamped,
    after: Posterior,
}

/// The EKF with its history (see the module documentation).
#[derive(Debug, Clone)]
pub struct Ekf {
    config: NavConfig,
    model: NavModel,
    thrust_model: ThrustModel,
    /// The belief before the oldest history entry (or the only one, when the history is empty).
    base: Option<Posterior>,
    history: VecDeque<Entry>,
    /// Commands in effect from their time on, oldest first.
    commands: VecDeque<(f64, [f32; MAX_THRUSTERS])>,
    /// The first measurement while waiting for the other kind.
    waiting: Option<Stamped>,
    outliers_in_row: [u32; 2],
    counters: FilterCounters,
    /// Measurement variances `[position, velocity, heading, yaw rate]`.
    variances: [f64; 4],
    /// Changes whenever the newest belief may have changed (for predictions kept by callers).
    revision: u64,
}

/// History entries kept at most (bounds the replay; well above a second of 10 Hz + 3 Hz).
const MAX_HISTORY: usize = 64;
const MAX_COMMANDS: usize = 512;

impl Ekf {
    pub fn new(config: NavConfig, model: NavModel, thrust_model: ThrustModel) -> Self {
        Ekf {
            variances: [
                config.position_m.powi(2),
                config.velocity_m_s.powi(2),
                config.heading_rad.powi(2),
                config.yaw_rate_rad_s.powi(2),
            ],
            config,
            model,
            thrust_model,
            base: None,
            history: VecDeque::with_capacity(MAX_HISTORY + 1),
            commands: VecDeque::with_capacity(MAX_COMMANDS + 1),
            waiting: None,
            outliers_in_row: [0; 2],
            counters: FilterCounters::default(),
            revision: 0,
        }
    }

    /// Changes whenever the newest belief may have changed.
    pub fn revision(&self) -> u64 {
        self.revision
    }

    pub fn config(&self) -> &NavConfig {
        &self.config
    }

    pub fn counters(&self) -> &FilterCounters {
        &self.counters
    }

    pub fn is_started(&self) -> bool {
        self.base.is_some()
    }

    /// Forgets everything but the configuration (a plant that rebooted).
    pub fn restart(&mut self) {
        self.revision += 1;
        self.base = None;
        self.history.clear();
        self.commands.clear();
        self.waiting = None;
        self.outliers_in_row = [0; 2];
    }

    /// The newest belief.
    pub fn latest(&self) -> Option<&Posterior> {
        self.history
            .back()
            .map(|entry| &entry.after)
            .or(self.base.as_ref())
    }

    /// The commands sent at `time_s`, in effect until the next ones.
    pub fn on_command(&mut self, time_s: f64, commands: &[f32]) {
        let mut channels = [0.0f32; MAX_THRUSTERS];
        for (out, command) in channels.iter_mut().zip(commands.iter()) {
            *out = *command;
        }
        // A command older than the newest replaces nothing before it: drop the later ones.
        while self.commands.back().is_some_and(|(t, _)| *t >= time_s) {
            self.commands.pop_back();
            self.revision += 1;
        }
        self.commands.push_back((time_s, channels));
        if self.commands.len() > MAX_COMMANDS {
            self.commands.pop_front();
        }
    }

    /// One measurement.
    pub fn on_measurement(&mut self, stamped: Stamped) -> Fusion {
        self.revision += 1;
        let Some(latest_time) = self.latest().map(|p| p.time_s) else {
            return self.start(stamped);
        };
        if stamped.time_s >= latest_time {
            if self.is_duplicate(&stamped) {
                self.counters.duplicate += 1;
                return Fusion::Duplicate;
            }
            let prior = *self.latest().unwrap_or_else(|| unreachable!("started"));
            return self.fuse_and_push(prior, stamped, Fusion::Fused);
        }
        let base_time = self.base.map_or(f64::INFINITY, |base| base.time_s);
        if stamped.time_s < base_time {
            self.counters.too_late += 1;
            return Fusion::TooLate;
        }
        if self.is_duplicate(&stamped) {
            self.counters.duplicate += 1;
            return Fusion::Duplicate;
        }
        // Roll back to just before it, fuse it, re-fuse the newer ones.
        let at = self
            .history
            .iter()
            .position(|entry| entry.stamped.time_s > stamped.time_s)
            .unwrap_or(self.history.len());
        let later: Vec<Stamped> = self.history.drain(at..).map(|e| e.stamped).collect();
        let prior = self
            .history
            .back()
            .map(|entry| entry.after)
            .or(self.base)
            .unwrap_or_else(|| unreachable!("started"));
        let fate = self.fuse_and_push(prior, stamped, Fusion::OutOfSequence);
        for newer in later {
            let prior = *self.latest().unwrap_or_else(|| unreachable!("started"));
            let _ = self.fuse_and_push(prior, newer, Fusion::Fused);
        }
        if fate == Fusion::OutOfSequence {
            self.counters.out_of_sequence += 1;
        }
        fate
    }

    fn is_duplicate(&self, stamped: &Stamped) -> bool {
        self.history.iter().any(|entry| {
            entry.stamped.time_s == stamped.time_s
                && entry.stamped.measurement.stream() == stamped.measurement.stream()
        })
    }

    /// Starts once a heading and a position are known (the older one taken as of the newer's
    /// time: at start-up the vehicle is slow).
    fn start(&mut self, stamped: Stamped) -> Fusion {
        let Some(waiting) = self.waiting else {
            self.waiting = Some(stamped);
            return Fusion::Waiting;
        };
        if waiting.measurement.stream() == stamped.measurement.stream() {
            self.waiting = Some(stamped);
            return Fusion::Waiting;
        }
        self.waiting = None;
        let time_s = waiting.time_s.max(stamped.time_s);
        let mut x = State::zeros();
        let mut p = Covariance::zeros();
        for measurement in [waiting.measurement, stamped.measurement] {
            self.initialise_from(&mut x, &mut p, &measurement);
        }
        // Velocity from the NED velocity once the heading is known.
        let (sin, cos) = x[2].sin_cos();
        let (vn, ve) = (x[3], x[4]);
        x[3] = cos * vn + sin * ve;
        x[4] = -sin * vn + cos * ve;
        for axis in 0..3 {
            p[(6 + axis, 6 + axis)] = 0.05f64.powi(2);
        }
        let start = Posterior {
            time_s,
            x,
            p,
            thrust: ThrustState {
                channels: [0.0; MAX_THRUSTERS],
            },
        };
        self.base = Some(start);
        // The two measurements as history (so that they count as seen, for duplicates).
        self.history.clear();
        let mut first = waiting;
        first.time_s = first.time_s.min(time_s);
        for stamped in [first, stamped] {
            self.history.push_back(Entry {
                stamped,
                after: start,
            });
        }
        self.history
            .make_contiguous()
            .sort_by(|a, b| a.stamped.time_s.total_cmp(&b.stamped.time_s));
        Fusion::Started
    }

    /// Sets the states `measurement` carries (velocity as NED, for `start` to rotate).
    fn initialise_from(&self, x: &mut State, p: &mut Covariance, measurement: &Measurement) {
        let [position, velocity, heading, yaw_rate] = self.variances;
        match *measurement {
            Measurement::Attitude {
                yaw_rad,
                yaw_rate_rad_s,
            } => {
                x[2] = wrap_angle_rad(yaw_rad);
                x[5] = yaw_rate_rad_s;
                p[(2, 2)] = heading;
                p[(5, 5)] = yaw_rate;
            }
            Measurement::Position {
                north_m,
                east_m,
                north_velocity_m_s,
                east_velocity_m_s,
            } => {
                x[0] = north_m;
                x[1] = east_m;
                x[3] = north_velocity_m_s;
                x[4] = east_velocity_m_s;
                p[(0, 0)] = position;
                p[(1, 1)] = position;
                p[(3, 3)] = velocity;
                p[(4, 4)] = velocity;
            }
        }
    }

    fn fuse_and_push(&mut self, prior: Posterior, stamped: Stamped, ok: Fusion) -> Fusion {
        let mut belief = prior;
        self.predict(&mut belief, stamped.time_s, true);
        let stream = stamped.measurement.stream();
        let fate = match self.update(&mut belief, &stamped.measurement) {
            true => {
                self.outliers_in_row[stream] = 0;
                self.counters.fused += 1;
                ok
            }
            false => {
                self.counters.outliers += 1;
                self.outliers_in_row[stream] += 1;
                if self.outliers_in_row[stream] < self.config.outliers_to_reset.max(1) {
                    return Fusion::Outlier;
                }
                self.outliers_in_row[stream] = 0;
                self.counters.resets += 1;
                self.reset_to(&mut belief, &stamped.measurement);
                Fusion::Reset
            }
        };
        self.history.push_back(Entry {
            stamped,
            after: belief,
        });
        self.prune();
        fate
    }

    /// Keeps `history_s` of history (and at most `MAX_HISTORY` entries).
    fn prune(&mut self) {
        let newest = self
            .history
            .back()
            .map_or(f64::NEG_INFINITY, |e| e.after.time_s);
        while self.history.len() > MAX_HISTORY
            || self
                .history
                .front()
                .is_some_and(|e| e.after.time_s < newest - self.config.history_s)
        {
            if let Some(entry) = self.history.pop_front() {
                self.base = Some(entry.after);
            }
        }
        // Commands older than the base are needed only for the one in effect at it.
        let base_time = self.base.map_or(f64::NEG_INFINITY, |b| b.time_s);
        while self.commands.len() > 1 && self.commands[1].0 <= base_time {
            self.commands.pop_front();
        }
    }

    /// The commands in effect at `time_s`, and when they next change.
    fn command_at(&self, time_s: f64) -> ([f32; MAX_THRUSTERS], f64) {
        let mut current = [0.0f32; MAX_THRUSTERS];
        let mut next_change = f64::INFINITY;
        for (t, commands) in &self.commands {
            if *t <= time_s {
                current = *commands;
            } else {
                next_change = *t;
                break;
            }
        }
        (current, next_change)
    }

    /// Advances `belief` to `to_s` (the covariance too when `with_covariance`, in steps of up to
    /// `COVARIANCE_STEP_S`: it needs far less resolution than the state).
    pub fn predict(&self, belief: &mut Posterior, to_s: f64, with_covariance: bool) {
        let mut covariance_due_s = 0.0;
        while belief.time_s < to_s {
            let (commands, next_change) = self.command_at(belief.time_s);
            let end = to_s.min(next_change).min(belief.time_s + MAX_STEP_S);
            let h = end - belief.time_s;
            if h <= 0.0 {
                belief.time_s = end.max(belief.time_s);
                break;
            }
            if with_covariance {
                covariance_due_s += h;
                if covariance_due_s >= COVARIANCE_STEP_S || end >= to_s {
                    self.propagate_covariance(belief, covariance_due_s);
                    covariance_due_s = 0.0;
                }
            }
            let tau = self.thrust_model.wrench(&belief.thrust);
            // Heun: the thrust held at its value at the sub-step's start and end.
            let k1 = self.derivative(&belief.x, &tau);
            let guess = belief.x + k1 * h;
            self.thrust_model.advance(&mut belief.thrust, &commands, h);
            let tau_end = self.thrust_model.wrench(&belief.thrust);
            let k2 = self.derivative(&guess, &tau_end);
            belief.x += (k1 + k2) * (0.5 * h);
            belief.x[2] = wrap_angle_rad(belief.x[2]);
            belief.time_s = end;
        }
    }

    /// `P = F P F^T + Q h` with `F = I + A h`, `A` at the belief's state.
    fn propagate_covariance(&self, belief: &mut Posterior, h: f64) {
        let a = self.jacobian(&belief.x);
        let f = Covariance::identity() + a * h;
        let mut q = Covariance::zeros();
        for axis in 0..3 {
            q[(3 + axis, 3 + axis)] = self.config.acceleration_noise[axis].powi(2) * h;
            q[(6 + axis, 6 + axis)] = self.config.disturbance_noise[axis].powi(2) * h;
        }
        belief.p = f * belief.p * f.transpose() + q;
    }

    #[inline]
    fn derivative(&self, x: &State, tau: &Vector3<f64>) -> State {
        let (sin, cos) = x[2].sin_cos();
        let nu = Vector3::new(x[3], x[4], x[5]);
        let acceleration = self.model.acceleration(&nu, tau);
        let mut d = State::zeros();
        // eq. (2): eta_dot = J(psi) nu.
        d[0] = cos * nu[0] - sin * nu[1];
        d[1] = sin * nu[0] + cos * nu[1];
        d[2] = nu[2];
        d[3] = acceleration[0] + x[6];
        d[4] = acceleration[1] + x[7];
        d[5] = acceleration[2] + x[8];
        d
    }

    /// `A = df/dx` at `x`.
    fn jacobian(&self, x: &State) -> Covariance {
        let (sin, cos) = x[2].sin_cos();
        let (u, v, r) = (x[3], x[4], x[5]);
        let m = &self.model.inertia_diag;
        let (dl, dq) = (&self.model.linear_damping, &self.model.quadratic_damping);
        let mut a = Covariance::zeros();
        a[(0, 2)] = -sin * u - cos * v;
        a[(0, 3)] = cos;
        a[(0, 4)] = -sin;
        a[(1, 2)] = cos * u - sin * v;
        a[(1, 3)] = sin;
        a[(1, 4)] = cos;
        a[(2, 5)] = 1.0;
        a[(3, 3)] = -(dl[0] + 2.0 * dq[0] * u.abs()) / m[0];
        a[(3, 4)] = m[1] * r / m[0];
        a[(3, 5)] = m[1] * v / m[0];
        a[(4, 3)] = -m[0] * r / m[1];
        a[(4, 4)] = -(dl[1] + 2.0 * dq[1] * v.abs()) / m[1];
        a[(4, 5)] = -m[0] * u / m[1];
        a[(5, 3)] = -(m[1] - m[0]) * v / m[2];
        a[(5, 4)] = -(m[1] - m[0]) * u / m[2];
        a[(5, 5)] = -(dl[2] + 2.0 * dq[2] * r.abs()) / m[2];
        a[(3, 6)] = 1.0;
        a[(4, 7)] = 1.0;
        a[(5, 8)] = 1.0;
        a
    }

    /// The measurement rows `(h(x), H, R, wrapped)` of one measurement, up to four.
    fn rows(&self, x: &State, measurement: &Measurement) -> ([Row; 4], usize) {
        let [position, velocity, heading, yaw_rate] = self.variances;
        let mut rows = [(0.0, 0.0, SVector::<f64, 9>::zeros(), 0.0, false); 4];
        let unit = |index: usize| {
            let mut h = SVector::<f64, 9>::zeros();
            h[index] = 1.0;
            h
        };
        match *measurement {
            Measurement::Attitude {
                yaw_rad,
                yaw_rate_rad_s,
            } => {
                rows[0] = (yaw_rad, x[2], unit(2), heading, true);
                rows[1] = (yaw_rate_rad_s, x[5], unit(5), yaw_rate, false);
                (rows, 2)
            }
            Measurement::Position {
                north_m,
                east_m,
                north_velocity_m_s,
                east_velocity_m_s,
            } => {
                let (sin, cos) = x[2].sin_cos();
                let (u, v) = (x[3], x[4]);
                let mut h_vn = SVector::<f64, 9>::zeros();
                h_vn[2] = -sin * u - cos * v;
                h_vn[3] = cos;
                h_vn[4] = -sin;
                let mut h_ve = SVector::<f64, 9>::zeros();
                h_ve[2] = cos * u - sin * v;
                h_ve[3] = sin;
                h_ve[4] = cos;
                rows[0] = (north_m, x[0], unit(0), position, false);
                rows[1] = (east_m, x[1], unit(1), position, false);
                rows[2] = (north_velocity_m_s, cos * u - sin * v, h_vn, velocity, false);
                rows[3] = (east_velocity_m_s, sin * u + cos * v, h_ve, velocity, false);
                (rows, 4)
            }
        }
    }

    /// Gates, then fuses `measurement` by sequential scalar updates (Joseph form). Returns
    /// `false` (and leaves `belief` as it was) for an outlier.
    fn update(&self, belief: &mut Posterior, measurement: &Measurement) -> bool {
        let (rows, count) = self.rows(&belief.x, measurement);
        let gate = self.config.gate_sigma;
        if gate > 0.0 {
            for (z, predicted, h, r, wrapped) in &rows[..count] {
                let innovation = innovation(*z, *predicted, *wrapped);
                let s = (h.transpose() * belief.p * h)[(0, 0)] + r;
                if innovation * innovation > gate * gate * s {
                    return false;
                }
            }
        }
        for index in 0..count {
            // Re-linearise after each scalar update (the rows depend on the heading).
            let (rows, _) = self.rows(&belief.x, measurement);
            let (z, predicted, h, r, wrapped) = rows[index];
            let innovation = innovation(z, predicted, wrapped);
            let ph = belief.p * h;
            let s = (h.transpose() * ph)[(0, 0)] + r;
            let k = ph / s;
            belief.x += k * innovation;
            belief.x[2] = wrap_angle_rad(belief.x[2]);
            let i_kh = Covariance::identity() - k * h.transpose();
            belief.p = i_kh * belief.p * i_kh.transpose() + k * k.transpose() * r;
        }
        true
    }

    /// Takes the states `measurement` carries from it (after a run of outliers).
    fn reset_to(&self, belief: &mut Posterior, measurement: &Measurement) {
        let mut x = belief.x;
        let mut p = belief.p;
        let (sin, cos) = x[2].sin_cos();
        // Clear the carried states' correlations before setting them.
        let carried: &[usize] = match measurement {
            Measurement::Attitude { .. } => &[2, 5],
            Measurement::Position { .. } => &[0, 1, 3, 4],
        };
        for &i in carried {
            for j in 0..9 {
                p[(i, j)] = 0.0;
                p[(j, i)] = 0.0;
            }
        }
        self.initialise_from(&mut x, &mut p, measurement);
        if let Measurement::Position { .. } = measurement {
            let (vn, ve) = (x[3], x[4]);
            x[3] = cos * vn + sin * ve;
            x[4] = -sin * vn + cos * ve;
        }
        belief.x = x;
        belief.p = p;
    }
}

/// `z - h(x)`, wrapped for a heading.
#[inline]
fn innovation(z: f64, predicted: f64, wrapped: bool) -> f64 {
    if wrapped {
        wrap_angle_rad(z - predicted)
    } else {
        z - predicted
    }
}
