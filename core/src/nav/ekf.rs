//! The extended Kalman filter: state, model, prediction, fusion and the out-of-sequence replay.
//!
//! State (11): `x = [N, E, psi, u, v, r, b_u, b_v, b_r, c_N, c_E]`, NED pose, body velocity over
//! ground, a body-frame disturbance acceleration `b` (random walk: model error, slow external
//! forces) and the water current `c` in NED (random walk). Process model, the vehicle's own
//! equations of motion (Fossen's 3-DOF form, the hydrodynamic terms on the velocity through the
//! water `nu_r`, as for an irrotational current in Fossen (2011), sec. 10.3):
//!
//! ```text
//! eta_dot = J(psi) nu
//! nu_r    = nu - J(psi)^T c
//! nu_dot  = M^-1 (tau_thr - C(nu_r) nu_r - D(nu_r) nu_r) + b
//! b_dot   = w_b
//! c_dot   = w_c
//! ```
//!
//! Gating (see [`Ekf::on_measurement`]): a measurement whose innovation on any component lies
//! beyond `gate_sigma` standard deviations is refused. A refusal inflates the covariance by
//! `inflation_factor` (fading memory: the process noise of the interval since the last fusion
//! was too small), so a sustained model error widens the gate until it is fused and absorbed by
//! `b` and `c`; `outliers_to_reset` refusals in a row on one stream re-anchor the states that
//! stream carries on it. A single wild value is refused once and changes nothing else.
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

/// Number of states.
pub const STATES: usize = 11;
/// Index of the first disturbance-acceleration state `b_u` (then `b_v`, `b_r`).
pub const DISTURBANCE: usize = 6;
/// Index of the north current state `c_N` (then `c_E`).
pub const CURRENT: usize = 9;

pub type State = SVector<f64, STATES>;
pub type Covariance = SMatrix<f64, STATES, STATES>;
type RowVector = SVector<f64, STATES>;

/// One scalar measurement row: `(z, h(x), H, R, heading?)`.
type Row = (f64, f64, RowVector, f64, bool);

/// Standard deviation of the disturbance acceleration at start (m/s^2, m/s^2, rad/s^2).
const DISTURBANCE_INITIAL: f64 = 0.05;
/// The process noise is inflated at most this much (its standard deviation 100 times).
const MAX_NOISE_SCALE: f64 = 1e4;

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

    /// `C(nu) nu` of Fossen's skew-symmetric `C` built from the two translational inertias:
    /// its yaw row `(m22 - m11) u v` is the Munk moment.
    #[inline]
    pub fn coriolis(&self, nu: &Vector3<f64>) -> Vector3<f64> {
        let m = &self.inertia_diag;
        let (u, v, r) = (nu[0], nu[1], nu[2]);
        Vector3::new(-m[1] * v * r, m[0] * u * r, (m[1] - m[0]) * u * v)
    }

    /// `D(nu) nu`, linear plus quadratic damping.
    #[inline]
    pub fn damping(&self, nu: &Vector3<f64>) -> Vector3<f64> {
        let (u, v, r) = (nu[0], nu[1], nu[2]);
        Vector3::new(
            (self.linear_damping[0] + self.quadratic_damping[0] * u.abs()) * u,
            (self.linear_damping[1] + self.quadratic_damping[1] * v.abs()) * v,
            (self.linear_damping[2] + self.quadratic_damping[2] * r.abs()) * r,
        )
    }

    /// `C(nu_r) nu_r + D(nu_r) nu_r`: the force the water takes from a vehicle moving through it
    /// at `nu_r` (body frame), the thrust that holds that motion steady.
    #[inline]
    pub fn hydrodynamic_force(&self, nu_r: &Vector3<f64>) -> Vector3<f64> {
        self.coriolis(nu_r) + self.damping(nu_r)
    }

    /// `nu_dot` (without `b`) for the velocity through the water `nu` and thrust `tau`.
    #[inline]
    fn acceleration(&self, nu: &Vector3<f64>, tau: &Vector3<f64>) -> Vector3<f64> {
        (tau - self.coriolis(nu) - self.damping(nu)).component_div(&self.inertia_diag)
    }

    /// `d acceleration / d nu_r` at `nu_r` (rows surge, sway, yaw; columns `u_r, v_r, r`).
    fn acceleration_jacobian(&self, nu: &Vector3<f64>) -> nalgebra::Matrix3<f64> {
        let m = &self.inertia_diag;
        let (dl, dq) = (&self.linear_damping, &self.quadratic_damping);
        let (u, v, r) = (nu[0], nu[1], nu[2]);
        nalgebra::Matrix3::new(
            -(dl[0] + 2.0 * dq[0] * u.abs()) / m[0],
            m[1] * r / m[0],
            m[1] * v / m[0],
            -m[0] * r / m[1],
            -(dl[1] + 2.0 * dq[1] * v.abs()) / m[1],
            -m[0] * u / m[1],
            -(m[1] - m[0]) * v / m[2],
            -(m[1] - m[0]) * u / m[2],
            -(dl[2] + 2.0 * dq[2] * r.abs()) / m[2],
        )
    }
}

/// `nu_r = nu - J(psi)^T c`: the body velocity through the water of state `x`.
#[inline]
fn relative_velocity(x: &State, sin: f64, cos: f64) -> Vector3<f64> {
    let (c_north, c_east) = (x[CURRENT], x[CURRENT + 1]);
    Vector3::new(
        x[3] - (cos * c_north + sin * c_east),
        x[4] - (-sin * c_north + cos * c_east),
        x[5],
    )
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
    /// What the velocity and disturbance process noise is multiplied by: raised by refusals,
    /// relaxing back to 1 (see [`Ekf::refuse`]).
    pub noise_scale: f64,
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

/// Counts of what the filter did (a measurement fused again after an out-of-sequence one counts
/// again).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct FilterCounters {
    pub fused: u64,
    pub out_of_sequence: u64,
    pub too_late: u64,
    pub duplicate: u64,
    pub outliers: u64,
    /// Refusals that inflated the covariance (every outlier short of a re-anchor).
    pub inflations: u64,
    /// Runs of `outliers_to_reset` refusals on one stream that re-anchored its states on the
    /// measurement.
    pub resets: u64,
    /// Normalised innovation squared of the fused measurements, per stream.
    pub nis: [NisSum; 2],
}

/// Sum and count of the normalised innovation squared `nu^T S^-1 nu` of one stream's fused
/// measurements: its mean is the stream's dimension (2 for a heading and yaw rate, 4 for a
/// position and velocity) when the filter's covariance is honest.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct NisSum {
    pub sum: f64,
    pub count: u64,
}

impl NisSum {
    /// Adds one (a covariance too ill-conditioned to invert gives no figure).
    fn add(&mut self, nis: f64) {
        if nis.is_finite() {
            self.sum += nis;
            self.count += 1;
        }
    }

    /// The mean, `None` before any fusion.
    pub fn mean(&self) -> Option<f64> {
        (self.count > 0).then(|| self.sum / self.count as f64)
    }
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
            p[(DISTURBANCE + axis, DISTURBANCE + axis)] = DISTURBANCE_INITIAL.powi(2);
        }
        for axis in 0..2 {
            p[(CURRENT + axis, CURRENT + axis)] = self.config.current_initial_m_s.powi(2);
        }
        let start = Posterior {
            time_s,
            x,
            p,
            thrust: ThrustState {
                channels: [0.0; MAX_THRUSTERS],
            },
            noise_scale: 1.0,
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
            Some(nis) => {
                self.outliers_in_row[stream] = 0;
                self.counters.fused += 1;
                self.counters.nis[stream].add(nis);
                ok
            }
            None => self.refuse(&mut belief, &stamped.measurement),
        };
        // A refused measurement stays in the history too: as seen (for duplicates), and with
        // the inflated belief the next one is tested against.
        self.history.push_back(Entry {
            stamped,
            after: belief,
        });
        self.prune();
        fate
    }

    /// An outlier: the covariance inflated (the gate widens for the next one) and so is the
    /// process noise of the velocity and the disturbance from now on (the model is worse than
    /// the filter assumed; the scale relaxes back with `inflation_decay_s`), or, after
    /// `outliers_to_reset` in a row on its stream, the states it carries re-anchored on it.
    fn refuse(&mut self, belief: &mut Posterior, measurement: &Measurement) -> Fusion {
        let stream = measurement.stream();
        self.counters.outliers += 1;
        self.outliers_in_row[stream] += 1;
        if self.outliers_in_row[stream] < self.config.outliers_to_reset.max(1) {
            self.counters.inflations += 1;
            let factor = self.config.inflation_factor;
            belief.p *= factor;
            belief.noise_scale = (belief.noise_scale * factor).min(MAX_NOISE_SCALE);
            return Fusion::Outlier;
        }
        self.outliers_in_row[stream] = 0;
        self.counters.resets += 1;
        self.reset_to(belief, measurement);
        Fusion::Reset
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
        let scale = belief.noise_scale;
        for axis in 0..3 {
            q[(3 + axis, 3 + axis)] = self.config.acceleration_noise[axis].powi(2) * h * scale;
            q[(DISTURBANCE + axis, DISTURBANCE + axis)] =
                self.config.disturbance_noise[axis].powi(2) * h * scale;
        }
        let decay_s = self.config.inflation_decay_s;
        if scale > 1.0 {
            belief.noise_scale = if decay_s > 0.0 {
                1.0 + (scale - 1.0) * (-h / decay_s).exp()
            } else {
                1.0
            };
        }
        for axis in 0..2 {
            q[(CURRENT + axis, CURRENT + axis)] = self.config.current_noise.powi(2) * h;
        }
        belief.p = f * belief.p * f.transpose() + q;
    }

    #[inline]
    pub(super) fn derivative(&self, x: &State, tau: &Vector3<f64>) -> State {
        let (sin, cos) = x[2].sin_cos();
        let acceleration = self
            .model
            .acceleration(&relative_velocity(x, sin, cos), tau);
        let mut d = State::zeros();
        // eq. (2): eta_dot = J(psi) nu, nu the velocity over ground.
        d[0] = cos * x[3] - sin * x[4];
        d[1] = sin * x[3] + cos * x[4];
        d[2] = x[5];
        for axis in 0..3 {
            d[3 + axis] = acceleration[axis] + x[DISTURBANCE + axis];
        }
        d
    }

    /// `A = df/dx` at `x`. The hydrodynamic terms act on `nu_r = nu - J^T c`, so their
    /// derivatives `G = d acc / d nu_r` reach `u, v, r` directly and the heading and the current
    /// through `d nu_r / d psi` and `d nu_r / d c`.
    pub(super) fn jacobian(&self, x: &State) -> Covariance {
        let (sin, cos) = x[2].sin_cos();
        let (u, v) = (x[3], x[4]);
        let (c_north, c_east) = (x[CURRENT], x[CURRENT + 1]);
        let g = self
            .model
            .acceleration_jacobian(&relative_velocity(x, sin, cos));
        // d(u_r, v_r)/d psi, d(u_r, v_r)/d c_N, d(u_r, v_r)/d c_E.
        let d_psi = [sin * c_north - cos * c_east, cos * c_north + sin * c_east];
        let d_north = [-cos, sin];
        let d_east = [-sin, -cos];
        let mut a = Covariance::zeros();
        a[(0, 2)] = -sin * u - cos * v;
        a[(0, 3)] = cos;
        a[(0, 4)] = -sin;
        a[(1, 2)] = cos * u - sin * v;
        a[(1, 3)] = sin;
        a[(1, 4)] = cos;
        a[(2, 5)] = 1.0;
        for row in 0..3 {
            for column in 0..3 {
                a[(3 + row, 3 + column)] = g[(row, column)];
            }
            let through = |d: [f64; 2]| g[(row, 0)] * d[0] + g[(row, 1)] * d[1];
            a[(3 + row, 2)] = through(d_psi);
            a[(3 + row, CURRENT)] = through(d_north);
            a[(3 + row, CURRENT + 1)] = through(d_east);
            a[(3 + row, DISTURBANCE + row)] = 1.0;
        }
        a
    }

    /// The measurement rows `(h(x), H, R, wrapped)` of one measurement, up to four.
    fn rows(&self, x: &State, measurement: &Measurement) -> ([Row; 4], usize) {
        let [position, velocity, heading, yaw_rate] = self.variances;
        let mut rows = [(0.0, 0.0, RowVector::zeros(), 0.0, false); 4];
        let unit = |index: usize| {
            let mut h = RowVector::zeros();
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
                let mut h_vn = RowVector::zeros();
                h_vn[2] = -sin * u - cos * v;
                h_vn[3] = cos;
                h_vn[4] = -sin;
                let mut h_ve = RowVector::zeros();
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

    /// Gates, then fuses `measurement` by sequential scalar updates (Joseph form). Returns the
    /// normalised innovation squared of the whole measurement against the prior, or `None`
    /// (and leaves `belief` as it was) for an outlier.
    fn update(&self, belief: &mut Posterior, measurement: &Measurement) -> Option<f64> {
        let (rows, count) = self.rows(&belief.x, measurement);
        let gate = self.config.gate_sigma;
        if gate > 0.0 {
            for (z, predicted, h, r, wrapped) in &rows[..count] {
                let innovation = innovation(*z, *predicted, *wrapped);
                let s = (h.transpose() * belief.p * h)[(0, 0)] + r;
                if innovation * innovation > gate * gate * s {
                    return None;
                }
            }
        }
        let nis = normalised_innovation_squared(&belief.p, &rows[..count]);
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
        Some(nis)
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
            for j in 0..STATES {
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
        // What made the prediction miss is to be learnt again: the disturbance and the current
        // as uncertain as at start, at least.
        let initial = [DISTURBANCE_INITIAL; 3]
            .into_iter()
            .zip(DISTURBANCE..DISTURBANCE + 3)
            .chain(
                [self.config.current_initial_m_s; 2]
                    .into_iter()
                    .zip(CURRENT..CURRENT + 2),
            );
        for (sigma, i) in initial {
            p[(i, i)] = p[(i, i)].max(sigma * sigma);
        }
        belief.x = x;
        belief.p = p;
    }
}

/// `nu^T S^-1 nu` of the rows together, `S = H P H^T + R` (the rows' noises independent).
fn normalised_innovation_squared(p: &Covariance, rows: &[Row]) -> f64 {
    let mut s = nalgebra::Matrix4::<f64>::identity();
    let mut nu = nalgebra::Vector4::<f64>::zeros();
    for (i, (z, predicted, h_i, r, wrapped)) in rows.iter().enumerate() {
        nu[i] = innovation(*z, *predicted, *wrapped);
        for (j, (_, _, h_j, _, _)) in rows.iter().enumerate() {
            s[(i, j)] = (h_i.transpose() * p * h_j)[(0, 0)];
        }
        s[(i, i)] += r;
    }
    // The unused rows are the identity with no innovation: they add nothing.
    match s.cholesky() {
        Some(cholesky) => nu.dot(&cholesky.solve(&nu)),
        None => f64::NAN,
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
