//! What the figures show, checked on their panels (the PNG drawing itself is plotters').

use super::*;
use crate::output::plot::{bounds, tick};

/// A run that starts with a violent transient (a sway force of -7121 N and 20 m/s for 5 s, as
/// the paper's vehicle gives from 10 m off the circle) and then settles to a small response.
fn transient_then_settled() -> Vec<TraceRow> {
    (0..=600)
        .map(|i| {
            let time_s = f64::from(i);
            let start = time_s < 5.0;
            let small = 0.01 * (time_s / 10.0).sin();
            TraceRow {
                time_s,
                eta: [
                    100.0 * (time_s / 100.0).cos(),
                    100.0 * (time_s / 100.0).sin(),
                    0.0,
                ],
                eta_reference: [
                    100.0 * (time_s / 100.0).cos(),
                    100.0 * (time_s / 100.0).sin(),
                    0.0,
                ],
                error: [small; 3],
                nu: [1.0, if start { 20.0 } else { small }, 0.01],
                tau: [10.0, if start { -7121.0 } else { 50.0 + 10.0 * small }, 1.0],
                sliding_surface: [if start { 15.0 } else { small }; 3],
                gain: [1.0; 3],
                lumped_disturbance: [0.5; 3],
                saturated: false,
            }
        })
        .collect()
}

#[test]
fn the_sway_panels_of_figs_5_and_8_are_scaled_by_the_settled_response() {
    let rows = transient_then_settled();
    let effort = one_series(|axis| WRENCH[axis].0.to_string(), |r| r.tau);
    let fig8 = scaled_after_start(&rows, per_axis("control effort", &rows, &WRENCH, &effort));
    let (_, (low, high)) = bounds(&fig8[1]);
    // The settled sway force is 50 +- 0.1 N: the scale shows it, not the -7121 N start.
    assert!(low > 49.0 && high < 51.0, "{low} {high}");
    assert!(
        fig8[1].title.contains("scale from t = 30 s"),
        "{}",
        fig8[1].title
    );
    let surface = one_series(|axis| format!("s_{}", AXES[axis].0), |r| r.sliding_surface);
    let fig5 = scaled_after_start(
        &rows,
        per_axis("sliding surface", &rows, &SURFACE, &surface),
    );
    let (_, (low, high)) = bounds(&fig5[1]);
    assert!(low > -0.02 && high < 0.02, "{low} {high}");
    // Fig. 6 is not rescaled: the velocities' start is part of what it shows.
    let velocity = one_series(|axis| VELOCITY[axis].0.to_string(), |r| r.nu);
    let fig6 = per_axis("velocity", &rows, &VELOCITY, &velocity);
    assert!(bounds(&fig6[1]).1 .1 > 20.0);
}

#[test]
fn the_reference_is_drawn_over_the_vehicle_in_fig_3() {
    let rows = transient_then_settled();
    let path = path_panel(&rows);
    let names: Vec<&str> = path.series.iter().map(|(name, _)| name.as_str()).collect();
    // Series are drawn in order: the last is on top.
    assert_eq!(names, ["vehicle", "reference"]);
    assert!(path.equal_aspect);
}

#[test]
fn y_labels_name_the_quantity_and_its_unit() {
    let rows = transient_then_settled();
    let error = one_series(|axis| format!("e_{}", AXES[axis].0), |row| row.error);
    let labels: Vec<String> = per_axis("error", &rows, &AXES, &error)
        .into_iter()
        .map(|panel| panel.y_label)
        .collect();
    assert_eq!(labels, ["e_x (m)", "e_y (m)", "e_psi (rad)"]);
    let effort = one_series(|axis| WRENCH[axis].0.to_string(), |r| r.tau);
    let labels: Vec<String> = per_axis("control effort", &rows, &WRENCH, &effort)
        .into_iter()
        .map(|panel| panel.y_label)
        .collect();
    assert_eq!(
        labels,
        ["tau_1 surge (N)", "tau_2 sway (N)", "tau_3 yaw (N m)"]
    );
    let gains: Vec<String> = gain_panels(&rows).into_iter().map(|p| p.y_label).collect();
    assert_eq!(gains[0], "k_x, |d_x| eq. (23) (m/s^2)");
}

#[test]
fn ticks_on_one_axis_share_one_format() {
    // The ticks plotters picks on a 0-100000 N axis and on a 0-0.5 m axis.
    let wide: Vec<String> = [0.0, 20000.0, 40000.0, 100000.0]
        .iter()
        .map(|v| tick(*v, 100000.0))
        .collect();
    assert_eq!(wide, ["0", "20000", "40000", "100000"]);
    let narrow: Vec<String> = [0.0, 0.1, 0.25, 0.5]
        .iter()
        .map(|v| tick(*v, 0.5))
        .collect();
    assert_eq!(narrow, ["0.000", "0.100", "0.250", "0.500"]);
}
