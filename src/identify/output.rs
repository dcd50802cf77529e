//! What identification writes: the vehicle file (with its comment block), the text report,
//! the figures.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use auvpilot_core::thrust_curve::ThrustCurve;
use auvpilot_core::thrusters::ThrusterDynamicsSpec;
use auvpilot_core::vehicle::{Hydrodynamics, VehicleSpec};

use super::estimate::{CurveKind, LINEAR, M11, M22, M33, QUADRATIC};
use super::{Identification, AXIS_NAMES};
use crate::output::plot::{draw_line_panels, LinePanel};

/// The base vehicle with the identified figures. The inertias are kept exactly: the added mass
/// is what the identified `m_ii` holds beyond the base's rigid mass, and where an `m_ii` comes
/// out below it the rigid mass (or yaw inertia) is lowered to it, with no added mass on that
/// axis (the vehicle file wants added mass <= 0 in SNAME sign).
pub fn identified_vehicle(base: &VehicleSpec, identification: &Identification) -> VehicleSpec {
    let theta = &identification.fit.theta;
    let (m11, m22, m33) = (theta[M11], theta[M22], theta[M33]);
    let mass_kg = base.mass_kg.min(m11).min(m22);
    let yaw_inertia_kg_m2 = base.yaw_inertia_kg_m2.min(m33);
    let hydrodynamics = Hydrodynamics {
        x_udot: mass_kg - m11,
        y_vdot: mass_kg - m22,
        n_rdot: yaw_inertia_kg_m2 - m33,
        x_u: -theta[LINEAR[0]],
        y_v: -theta[LINEAR[1]],
        n_r: -theta[LINEAR[2]],
        x_uu: -theta[QUADRATIC[0]],
        y_vv: -theta[QUADRATIC[1]],
        n_rr: -theta[QUADRATIC[2]],
    };
    let rate_limit_per_s = base.thruster_dynamics.map_or(0.0, |d| d.rate_limit_per_s);
    VehicleSpec {
        name: format!("{}_identified", base.name),
        mass_kg,
        yaw_inertia_kg_m2,
        hydrodynamics,
        actuator: base.actuator.clone(),
        thruster_dynamics: Some(ThrusterDynamicsSpec {
            time_constant_s: identification.model.time_constant_s,
            dead_band: identification.model.dead_band,
            rate_limit_per_s,
        }),
        thrust_curve: thrust_curve(identification),
    }
}

/// The identified curve as the vehicle file's `[thrust_curve]` (absent: linear), which the
/// ArduSub link inverts; the same dead band zeroes a command in both (`apply_dead_band`).
fn thrust_curve(identification: &Identification) -> Option<ThrustCurve> {
    match identification.model.curve {
        CurveKind::Linear => None,
        CurveKind::Quadratic => Some(ThrustCurve::SignedSquare {
            dead_band: identification.model.dead_band,
        }),
    }
}

/// `value +/- half` with a sensible number of digits (a damping the fit held at zero says so).
fn with_interval(value: f64, half: f64) -> String {
    if value == 0.0 && half == 0.0 {
        return "0 (held at its bound)".to_string();
    }
    format!("{value:.4} +/- {half:.4}")
}

/// The report: what was read, the figures with their 95 % intervals, the fit per axis.
pub fn report_text(identification: &Identification, base: &VehicleSpec) -> String {
    let fit = &identification.fit;
    let mut text = String::new();
    let _ = writeln!(text, "logs: {}", identification.flights.join(", "));
    let _ = writeln!(
        text,
        "estimation part {:.0} s, held-out part {:.0} s; {} rows, {} parameters",
        identification.estimation_s, identification.holdout_s, fit.rows, fit.free
    );
    let units = [
        ("kg", "N s/m", "N s^2/m^2"),
        ("kg", "N s/m", "N s^2/m^2"),
        ("kg m^2", "N m s/rad", "N m s^2/rad^2"),
    ];
    let names = [
        ("m11", "d_u", "d_uu"),
        ("m22", "d_v", "d_vv"),
        ("m33", "d_r", "d_rr"),
    ];
    for axis in 0..3 {
        let (m, dl, dq) = ([M11, M22, M33][axis], LINEAR[axis], QUADRATIC[axis]);
        let source = if identification.axes[axis] {
            ""
        } else {
            " (from the base vehicle: not flown open loop)"
        };
        let _ = writeln!(
            text,
            "{:<5} {} = {} {}, {} = {} {}, {} = {} {}{source}",
            AXIS_NAMES[axis],
            names[axis].0,
            with_interval(fit.theta[m], fit.half_width_95[m]),
            units[axis].0,
            names[axis].1,
            with_interval(fit.theta[dl], fit.half_width_95[dl]),
            units[axis].1,
            names[axis].2,
            with_interval(fit.theta[dq], fit.half_width_95[dq]),
            units[axis].2,
        );
    }
    let _ = writeln!(text, "{}", thrust_text(identification, base));
    let _ = writeln!(text, "axis   speed covered  NRMSE fit  NRMSE held-out");
    #[allow(clippy::needless_range_loop)] // the axis indexes five arrays
    for axis in 0..3 {
        if !identification.axes[axis] {
            let _ = writeln!(
                text,
                "{:<6} {:>13.3}  {:>10}  {:>15}",
                AXIS_NAMES[axis], identification.speed_covered[axis], "-", "-"
            );
            continue;
        }
        let _ = writeln!(
            text,
            "{:<6} {:>13.3}  {:>8.1} %  {:>13.1} %",
            AXIS_NAMES[axis],
            identification.speed_covered[axis],
            100.0 * identification.nrmse_fit[axis],
            100.0 * identification.nrmse_holdout[axis]
        );
    }
    text
}

/// The thrust model and its anchor.
fn thrust_text(identification: &Identification, base: &VehicleSpec) -> String {
    let model = &identification.model;
    let (db0, db1) = identification.dead_band_interval;
    let (tc0, tc1) = identification.time_constant_interval_s;
    let (lat0, lat1) = identification.latency_interval_s;
    let [linear, quadratic] = identification.curve_rss;
    let limits = identification.axis_limits;
    format!(
        "thrust: curve {} (residual linear {linear:.4e}, quadratic {quadratic:.4e}), dead band {:.2} \
         [{db0:.2}, {db1:.2}], lag {:.2} s [{tc0:.2}, {tc1:.2}], latency {:.2} s [{lat0:.2}, \
         {lat1:.2}] (95 % intervals on the grid)\nthrust scale (the anchor, from {}'s thrusters, \
         not identified: force and inertia trade one for one): surge {:.1} N, sway {:.1} N, yaw \
         {:.1} N m at full command",
        model.curve.name(),
        model.dead_band,
        model.time_constant_s,
        model.latency_s,
        base.name,
        limits[0],
        limits[1],
        limits[2],
    )
}

/// The vehicle file: a comment block (logs, when, fit) and the identified vehicle, its thrust
/// curve in `[thrust_curve]` (the dead band and lag also in `[thruster_dynamics]`).
pub fn vehicle_file_text(
    vehicle: &VehicleSpec,
    identification: &Identification,
    base: &VehicleSpec,
    now_utc: &str,
) -> Result<String, String> {
    let body = toml::to_string(vehicle).map_err(|error| format!("vehicle file: {error}"))?;
    let mut text = String::new();
    let _ = writeln!(
        text,
        "# Identified by `auvpilot identify` at {now_utc} from {} (base vehicle {}).",
        identification.flights.join(", "),
        base.name
    );
    for line in report_text(identification, base).lines() {
        let _ = writeln!(text, "# {line}");
    }
    if identification.model.curve == CurveKind::Quadratic {
        let _ = writeln!(
            text,
            "# [thrust_curve]: thrust goes as c |c| (the ArduSub link inverts it; the bundled\n\
             # simulator's HIL thrusters stay linear, with the dead band of [thruster_dynamics])."
        );
    }
    text.push('\n');
    text.push_str(&body);
    Ok(text)
}

/// One PNG per flight: measured velocity against the model flown open loop over each block
/// from the block's measured start (the held-out blocks named in the title).
pub fn write_figures(dir: &Path, identification: &Identification) -> Result<Vec<PathBuf>, String> {
    std::fs::create_dir_all(dir).map_err(|error| format!("{}: {error}", dir.display()))?;
    let units = ["u (m/s)", "v (m/s)", "r (rad/s)"];
    let mut written = Vec::new();
    for (flight, name) in identification.flights.iter().enumerate() {
        let mut traces: Vec<_> = identification
            .traces
            .iter()
            .filter(|t| t.flight == flight)
            .collect();
        traces.sort_by(|a, b| a.time_s[0].total_cmp(&b.time_s[0]));
        let held_out: Vec<String> = traces
            .iter()
            .filter(|t| t.held_out)
            .map(|t| format!("{:.0}-{:.0}", t.time_s[0], t.time_s[t.time_s.len() - 1]))
            .collect();
        let panels: Vec<LinePanel> = (0..3)
            .map(|axis| {
                let line = |predicted: bool| -> Vec<(f64, f64)> {
                    traces
                        .iter()
                        .flat_map(|t| {
                            let values = if predicted { &t.predicted } else { &t.measured };
                            t.time_s.iter().zip(values).map(move |(&x, v)| (x, v[axis]))
                        })
                        .collect()
                };
                let series = vec![
                    ("measured".to_string(), line(false)),
                    ("model, open loop per block".to_string(), line(true)),
                ];
                let title = format!(
                    "{} {}: held out t = {} s",
                    AXIS_NAMES[axis],
                    short(name),
                    held_out.join(", ")
                );
                LinePanel::over_time(title, units[axis], series)
            })
            .collect();
        let path = dir.join(format!("identify_{}.png", flight + 1));
        draw_line_panels(&path, (1400, 1000), (3, 1), &panels)?;
        written.push(path);
    }
    Ok(written)
}

fn short(path: &str) -> String {
    Path::new(path)
        .file_name()
        .map_or(path.to_string(), |n| n.to_string_lossy().into_owned())
}
