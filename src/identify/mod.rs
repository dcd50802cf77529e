//! `auvpilot identify`: a vehicle file from flight logs (see docs/identify.md).
//!
//! [`log`] reads a tlog into the vehicle's streams on its clock, [`series`] puts them on one
//! grid, [`estimate`] is the maths (thrust model, least squares, open-loop prediction),
//! [`output`] writes the vehicle file, the report and the figures, [`plan`] the excitation
//! schedule, [`synthetic`] logs of the bundled simulator with known truth.

pub mod estimate;
pub mod log;
pub mod output;
pub mod plan;
pub mod series;
pub mod synthetic;

use auvpilot_core::allocation::Allocation;
use auvpilot_core::vehicle::VehicleSpec;
use nalgebra::Vector3;
use rayon::prelude::*;

use estimate::{Fit, ThrustModel, LINEAR, M11, M22, M33, PARAMETERS, QUADRATIC};
use series::{Series, GRID_DT_S};

/// Why identification refused a log. Each names the file, the stream or the axis.
#[derive(Debug, thiserror::Error)]
pub enum IdentifyError {
    #[error("cannot read {file}: {error}")]
    Read { file: String, error: String },
    #[error("{file}: the log lacks {what}")]
    Missing { file: String, what: String },
    #[error(
        "{file}: {stream} falls silent for {length_s:.2} s from vehicle time {at_s:.2} s (at most \
         {max} s allowed): cut the log there or fly again",
        max = log::MAX_GAP_S
    )]
    Gap {
        file: String,
        stream: String,
        at_s: f64,
        length_s: f64,
    },
    #[error("{file}: the time base of {stream} jumps: {detail}")]
    TimeJump {
        file: String,
        stream: String,
        detail: String,
    },
    #[error(
        "too little excitation on {axis}: {detail}; fly steps on that axis (`auvpilot identify \
         --plan` prints a schedule)"
    )]
    Excitation { axis: String, detail: String },
    #[error("{0}")]
    Invalid(String),
}

/// The axes by name, in `nu` order.
pub const AXIS_NAMES: [&str; 3] = ["surge", "sway", "yaw"];

/// How the logs are split and read.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Options {
    /// Blocks of this length...
    pub block_s: f64,
    /// ...of which every this-many-th is held out for the prediction check.
    pub holdout_every: usize,
    /// ArduSub's pilot gain, over the log's own PilotGain.
    pub joystick_gain: Option<f64>,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            block_s: 20.0,
            holdout_every: 3,
            joystick_gain: None,
        }
    }
}

/// The least RMS force (fraction of the axis's full scale) and speed an axis must see in the
/// estimation part; the largest relative 95 % half-width of its inertia.
const MIN_FORCE_FRACTION: f64 = 0.03;
const MIN_SPEED: [f64; 3] = [0.02, 0.02, 0.02];
const MAX_INERTIA_SPREAD: f64 = 0.5;
/// An axis whose time constant `m / (dD/dx)` stays below this is faster than the logs'
/// 25 Hz and 10 Hz streams resolve.
const RESOLVED_TIME_CONSTANT_S: f64 = 0.2;

/// One predicted span, for the figures.
#[derive(Debug, Clone)]
pub struct Trace {
    pub flight: usize,
    pub held_out: bool,
    pub time_s: Vec<f64>,
    pub measured: Vec<[f64; 3]>,
    pub predicted: Vec<[f64; 3]>,
}

/// What identification found.
#[derive(Debug, Clone)]
pub struct Identification {
    pub fit: Fit,
    pub model: ThrustModel,
    /// 95 % intervals of the thrust model's grid figures.
    pub dead_band_interval: (f64, f64),
    pub time_constant_interval_s: (f64, f64),
    pub latency_interval_s: (f64, f64),
    /// The best residual of each curve (linear, quadratic).
    pub curve_rss: [f64; 2],
    /// Axes the logs identified (yaw is not, when ArduSub stabilised it).
    pub axes: [bool; 3],
    pub nrmse_fit: [f64; 3],
    pub nrmse_holdout: [f64; 3],
    /// The 95th percentile of |u|, |v|, |r| in the estimation part.
    pub speed_covered: [f64; 3],
    /// Full-scale force (N, N, N m) of each axis from the base vehicle: the anchor.
    pub axis_limits: [f64; 3],
    pub flights: Vec<String>,
    pub estimation_s: f64,
    pub holdout_s: f64,
    pub traces: Vec<Trace>,
}

/// Grid index spans of a series' estimation blocks and held-out blocks.
/// Grid index spans `(first, last)`.
type Spans = Vec<(usize, usize)>;

fn blocks(series: &Series, options: &Options) -> (Spans, Spans) {
    let per_block = (options.block_s / GRID_DT_S).round() as usize;
    let last = series.time_s.len() - 1;
    let mut estimation = Vec::new();
    let mut holdout = Vec::new();
    let mut start = 0usize;
    let mut index = 0usize;
    while start < last {
        let end = (start + per_block).min(last);
        if options.holdout_every > 1 && index % options.holdout_every == options.holdout_every - 1 {
            holdout.push((start, end));
        } else {
            estimation.push((start, end));
        }
        start = end;
        index += 1;
    }
    (estimation, holdout)
}

/// The parameters the logs cannot give, from the base vehicle (the yaw axis when no log
/// flew it open loop).
fn fixed_parameters(base: &VehicleSpec, axes: [bool; 3]) -> [Option<f64>; PARAMETERS] {
    let mut fixed = [None; PARAMETERS];
    if !axes[2] {
        let h = &base.hydrodynamics;
        fixed[M33] = Some(base.inertia_diag()[2]);
        fixed[LINEAR[2]] = Some(-h.n_r);
        fixed[QUADRATIC[2]] = Some(-h.n_rr);
    }
    fixed
}

/// The estimation part of every series on one thrust model: rows, then the fit.
fn fit_model(
    series: &[Series],
    spans: &[Vec<(usize, usize)>],
    allocation: &Allocation,
    model: &ThrustModel,
    fixed: &[Option<f64>; PARAMETERS],
) -> Option<Fit> {
    let mut rows = estimate::Rows::default();
    for (one, spans) in series.iter().zip(spans) {
        let tau = estimate::wrench_series(one, allocation, model);
        let axes = [true, true, one.yaw_open_loop];
        for span in spans {
            estimate::add_rows(&mut rows, one, &tau, *span, axes);
        }
    }
    estimate::solve(&rows, fixed)
}

/// Refuses an axis the estimation part barely moves.
fn check_excitation(
    series: &[Series],
    spans: &[Vec<(usize, usize)>],
    allocation: &Allocation,
    axes: [bool; 3],
) -> Result<(), IdentifyError> {
    let plain = ThrustModel {
        curve: estimate::CurveKind::Linear,
        dead_band: 0.0,
        time_constant_s: 0.0,
        latency_s: 0.0,
    };
    let limits = allocation.axis_limits();
    let mut force = [0.0; 3];
    let mut speed = [0.0; 3];
    let mut count = 0usize;
    for (one, spans) in series.iter().zip(spans) {
        let tau = estimate::wrench_series(one, allocation, &plain);
        for &(a, b) in spans {
            for (tau_k, nu_k) in tau[a..b].iter().zip(&one.nu[a..b]) {
                for axis in 0..3 {
                    force[axis] += tau_k[axis] * tau_k[axis];
                    speed[axis] += nu_k[axis] * nu_k[axis];
                }
                count += 1;
            }
        }
    }
    let units = ["N", "N", "N m"];
    let speed_units = ["m/s", "m/s", "rad/s"];
    for axis in (0..3).filter(|&a| axes[a]) {
        let force_rms = (force[axis] / count.max(1) as f64).sqrt();
        let speed_rms = (speed[axis] / count.max(1) as f64).sqrt();
        if force_rms < MIN_FORCE_FRACTION * limits[axis] || speed_rms < MIN_SPEED[axis] {
            return Err(IdentifyError::Excitation {
                axis: AXIS_NAMES[axis].to_string(),
                detail: format!(
                    "its RMS force is {force_rms:.2} {} ({:.1} % of the {:.1} {} full scale; at \
                     least {:.0} % needed) and its RMS speed {speed_rms:.3} {} (at least {} \
                     needed)",
                    units[axis],
                    100.0 * force_rms / limits[axis],
                    limits[axis],
                    units[axis],
                    100.0 * MIN_FORCE_FRACTION,
                    speed_units[axis],
                    MIN_SPEED[axis],
                ),
            });
        }
    }
    Ok(())
}

/// The least residual at each value of one grid figure (the others free).
fn profile(results: &[(ThrustModel, Fit)], figure: fn(&ThrustModel) -> f64) -> Vec<(f64, f64)> {
    let mut out: Vec<(f64, f64)> = Vec::new();
    for (model, fit) in results {
        let value = figure(model);
        match out.iter_mut().find(|(v, _)| *v == value) {
            Some(entry) => entry.1 = entry.1.min(fit.rss),
            None => out.push((value, fit.rss)),
        }
    }
    out
}

/// Identifies the horizontal-plane model of `base` from `flights`.
pub fn identify(
    flights: &[log::Flight],
    base: &VehicleSpec,
    options: &Options,
) -> Result<Identification, IdentifyError> {
    let allocation = Allocation::from_spec(&base.actuator)
        .map_err(|error| IdentifyError::Invalid(format!("base vehicle: {error}")))?;
    let series: Vec<Series> = flights
        .iter()
        .map(series::to_series)
        .collect::<Result<_, _>>()?;
    let axes = [true, true, series.iter().any(|s| s.yaw_open_loop)];
    let (estimation, holdout): (Vec<_>, Vec<_>) = series.iter().map(|s| blocks(s, options)).unzip();
    check_excitation(&series, &estimation, &allocation, axes)?;
    let fixed = fixed_parameters(base, axes);
    let results: Vec<(ThrustModel, Fit)> = estimate::model_grid()
        .into_par_iter()
        .filter_map(|model| {
            fit_model(&series, &estimation, &allocation, &model, &fixed).map(|fit| (model, fit))
        })
        .collect();
    let Some((model, fit)) = results
        .iter()
        .min_by(|a, b| a.1.rss.total_cmp(&b.1.rss))
        .cloned()
    else {
        return Err(IdentifyError::Excitation {
            axis: "every axis".to_string(),
            detail: "no thrust model gives a positive inertia on every axis".to_string(),
        });
    };
    check_spread(&fit, axes, &speed_covered(&series, &estimation))?;
    let dof = fit.rows - fit.free;
    let interval = |figure: fn(&ThrustModel) -> f64| {
        estimate::grid_interval(&profile(&results, figure), fit.rss, dof)
    };
    let curve_rss = estimate::CURVES.map(|curve| {
        results
            .iter()
            .filter(|(m, _)| m.curve == curve)
            .map(|(_, f)| f.rss)
            .fold(f64::INFINITY, f64::min)
    });
    let mut identification = Identification {
        dead_band_interval: interval(|m| m.dead_band),
        time_constant_interval_s: interval(|m| m.time_constant_s),
        latency_interval_s: interval(|m| m.latency_s),
        fit,
        model,
        curve_rss,
        axes,
        nrmse_fit: [f64::NAN; 3],
        nrmse_holdout: [f64::NAN; 3],
        speed_covered: speed_covered(&series, &estimation),
        axis_limits: allocation.axis_limits().into(),
        flights: flights.iter().map(|f| f.name.clone()).collect(),
        estimation_s: span_seconds(&estimation),
        holdout_s: span_seconds(&holdout),
        traces: Vec::new(),
    };
    predict(
        &mut identification,
        &series,
        &estimation,
        &holdout,
        &allocation,
    );
    Ok(identification)
}

/// Refuses an axis whose inertia the rows leave loose, unless even its upper bound makes the
/// axis faster than [`RESOLVED_TIME_CONSTANT_S`] at the speeds flown: then the inertia is below
/// what the log can resolve, and matters as little to a controller at those rates.
fn check_spread(fit: &Fit, axes: [bool; 3], speed: &[f64; 3]) -> Result<(), IdentifyError> {
    for (axis, index) in [M11, M22, M33].into_iter().enumerate() {
        let (value, half) = (fit.theta[index], fit.half_width_95[index]);
        // The damping's slope at the speed covered: d + 2 d2 |x|.
        let slope = fit.theta[LINEAR[axis]] + 2.0 * fit.theta[QUADRATIC[axis]] * speed[axis];
        let slowest_s = (value + half) / slope.max(1e-9);
        if axes[axis] && half > MAX_INERTIA_SPREAD * value && slowest_s > RESOLVED_TIME_CONSTANT_S {
            return Err(IdentifyError::Excitation {
                axis: AXIS_NAMES[axis].to_string(),
                detail: format!(
                    "its inertia comes out {value:.3} +/- {half:.3} (95 %), wider than +/- {:.0} %",
                    100.0 * MAX_INERTIA_SPREAD
                ),
            });
        }
    }
    Ok(())
}

fn span_seconds(spans: &[Vec<(usize, usize)>]) -> f64 {
    spans
        .iter()
        .flatten()
        .map(|(a, b)| (b - a) as f64 * GRID_DT_S)
        .sum()
}

/// The 95th percentile of each axis's speed over the estimation part.
fn speed_covered(series: &[Series], spans: &[Vec<(usize, usize)>]) -> [f64; 3] {
    std::array::from_fn(|axis| {
        let mut speeds: Vec<f64> = series
            .iter()
            .zip(spans)
            .flat_map(|(one, spans)| {
                spans
                    .iter()
                    .flat_map(move |&(a, b)| (a..b).map(move |k| one.nu[k][axis].abs()))
            })
            .collect();
        speeds.sort_by(f64::total_cmp);
        speeds.get(speeds.len() * 95 / 100).copied().unwrap_or(0.0)
    })
}

/// Flies the identified model open loop over every block from its measured start, and scores it.
fn predict(
    identification: &mut Identification,
    series: &[Series],
    estimation: &[Vec<(usize, usize)>],
    holdout: &[Vec<(usize, usize)>],
    allocation: &Allocation,
) {
    let theta = identification.fit.theta;
    let mut fit_errors = estimate::ErrorSums::default();
    let mut holdout_errors = estimate::ErrorSums::default();
    for (flight, one) in series.iter().enumerate() {
        let tau: Vec<Vector3<f64>> =
            estimate::wrench_series(one, allocation, &identification.model);
        let spans = estimation[flight]
            .iter()
            .map(|s| (s, false))
            .chain(holdout[flight].iter().map(|s| (s, true)));
        for (&(a, b), held_out) in spans {
            let predicted = estimate::simulate(&theta, one.nu[a], &tau, (a, b));
            let errors = if held_out {
                &mut holdout_errors
            } else {
                &mut fit_errors
            };
            for (measured, predicted) in one.nu[a..=b].iter().zip(&predicted) {
                errors.add(measured, predicted);
            }
            identification.traces.push(Trace {
                flight,
                held_out,
                time_s: one.time_s[a..=b].to_vec(),
                measured: one.nu[a..=b].to_vec(),
                predicted,
            });
        }
    }
    identification.nrmse_fit = fit_errors.nrmse();
    identification.nrmse_holdout = holdout_errors.nrmse();
}
