//! PNG figures like the paper's figures 3-8, drawn from the decimated trace: which panels each
//! figure has (the drawing is `output::plot`'s).

use std::path::{Path, PathBuf};

use super::report::TraceRow;
use crate::output::plot::{draw_line_panels, LinePanel};

/// A panel's title suffix and unit, per axis.
type Units = [(&'static str, &'static str); 3];

const AXES: Units = [("x", "m"), ("y", "m"), ("psi", "rad")];
const WRENCH: Units = [
    ("tau_1 surge", "N"),
    ("tau_2 sway", "N"),
    ("tau_3 yaw", "N m"),
];
/// s = e_dot + lambda e: a velocity.
const SURFACE: Units = [("x", "m/s"), ("y", "m/s"), ("psi", "rad/s")];
const VELOCITY: Units = [
    ("u surge", "m/s"),
    ("v sway", "m/s"),
    ("r yaw rate", "rad/s"),
];
/// The gains dominate |d| of eq. (23): accelerations.
const GAIN: Units = [("x", "m/s^2"), ("y", "m/s^2"), ("psi", "rad/s^2")];

/// What one axis of a per-axis figure plots: its series' names and values in a row.
type Pick<'a> = &'a dyn Fn(&TraceRow, usize) -> Vec<(String, f64)>;

/// One panel per axis, each series over time.
fn per_axis(title: &str, rows: &[TraceRow], units: &Units, pick: Pick) -> Vec<LinePanel> {
    (0..3)
        .map(|axis| {
            let names = pick(&rows[0], axis).into_iter().map(|(name, _)| name);
            let series: Vec<crate::output::plot::Series> = names
                .enumerate()
                .map(|(which, name)| {
                    let points = rows
                        .iter()
                        .map(|row| (row.time_s, pick(row, axis)[which].1))
                        .collect();
                    (name, points)
                })
                .collect();
            // The y label names the quantity and its unit: "e_x (m)", "tau_2 sway (N)".
            let quantities: Vec<&str> = series.iter().map(|(name, _)| name.as_str()).collect();
            let y_label = format!("{} ({})", quantities.join(", "), units[axis].1);
            LinePanel::over_time(format!("{title} {}", units[axis].0), &y_label, series)
        })
        .collect()
}

/// When the y scale of a whole-run panel starts: after the start-up transient (Table 1's
/// 30 s, or the second half of a shorter run), which is clipped at the panel's edge.
fn settled_s(rows: &[TraceRow]) -> f64 {
    let end = rows.last().map_or(1.0, |r| r.time_s);
    30.0f64.min(end / 2.0)
}

/// `panels` scaled to what follows the start-up (the sway panels of figs. 5 and 8 were
/// scaled by the start's -7121 N and 20 m/s, which flattened the disturbance response), the
/// title saying so.
fn scaled_after_start(rows: &[TraceRow], panels: Vec<LinePanel>) -> Vec<LinePanel> {
    let settled = settled_s(rows);
    panels
        .into_iter()
        .map(|mut panel| {
            panel.y_from = Some(settled);
            panel.title = format!("{} (scale from t = {settled} s)", panel.title);
            panel
        })
        .collect()
}

/// One series per axis: `name_of(axis)` and `value(row)[axis]`.
fn one_series<'a>(
    name_of: impl Fn(usize) -> String + 'a,
    value: impl Fn(&TraceRow) -> [f64; 3] + 'a,
) -> impl Fn(&TraceRow, usize) -> Vec<(String, f64)> + 'a {
    move |row, axis| vec![(name_of(axis), value(row)[axis])]
}

/// Fig. 3: the path in the plane, north up.
fn path_panel(rows: &[TraceRow]) -> LinePanel {
    let north_east = |eta: &[f64; 3]| (eta[1], eta[0]);
    LinePanel {
        title: "Path (fig. 3)".to_string(),
        x_label: "y east (m)",
        y_label: "x north (m)".to_string(),
        // The reference last, on top: drawn first, the vehicle's line (on it within
        // centimetres) hid it.
        series: vec![
            (
                "vehicle".to_string(),
                rows.iter().map(|r| north_east(&r.eta)).collect(),
            ),
            (
                "reference".to_string(),
                rows.iter().map(|r| north_east(&r.eta_reference)).collect(),
            ),
        ],
        x_range: None,
        y_from: None,
        equal_aspect: true,
    }
}

/// Fig. 4: per axis the whole run beside the disturbance window (190-410 s).
fn error_panels(rows: &[TraceRow]) -> Vec<LinePanel> {
    let end = rows.last().map_or(1.0, |r| r.time_s);
    let error = one_series(|axis| format!("e_{}", AXES[axis].0), |row| row.error);
    let full = scaled_after_start(rows, per_axis("error", rows, &AXES, &error)).into_iter();
    let window = (190.0f64.min(end), 410.0f64.min(end));
    let zoom = per_axis("error (disturbance window)", rows, &AXES, &error)
        .into_iter()
        .map(|mut p| {
            p.x_range = Some(window);
            p
        });
    full.zip(zoom).flat_map(|(f, z)| [f, z]).collect()
}

/// Fig. 7: each adaptive gain against the |d| it must dominate.
fn gain_panels(rows: &[TraceRow]) -> Vec<LinePanel> {
    let gains = |row: &TraceRow, axis: usize| {
        vec![
            (format!("k_{}", AXES[axis].0), row.gain[axis]),
            (
                format!("|d_{}| eq. (23)", AXES[axis].0),
                row.lumped_disturbance[axis],
            ),
        ]
    };
    per_axis("adaptive gain vs |d|", rows, &GAIN, &gains)
}

/// One PNG: its file name, size, grid of panels (rows, columns), and how to build the panels.
struct Figure<'a> {
    name: &'static str,
    size_px: (u32, u32),
    grid: (usize, usize),
    panels: Box<dyn Fn() -> Vec<LinePanel> + 'a>,
}

impl<'a> Figure<'a> {
    /// One panel, 800 px square.
    fn square(name: &'static str, panels: impl Fn() -> Vec<LinePanel> + 'a) -> Self {
        Figure {
            name,
            size_px: (800, 800),
            grid: (1, 1),
            panels: Box::new(panels),
        }
    }

    /// Three panels (one per axis) stacked, 1000 px square.
    fn column(name: &'static str, panels: impl Fn() -> Vec<LinePanel> + 'a) -> Self {
        Figure {
            name,
            size_px: (1000, 1000),
            grid: (3, 1),
            panels: Box::new(panels),
        }
    }
}

/// Writes the six figures into `dir` and returns their paths.
pub fn write_figures(dir: &Path, rows: &[TraceRow]) -> Result<Vec<PathBuf>, String> {
    if rows.is_empty() {
        return Err("no trace rows to draw".to_string());
    }
    let surface = one_series(|axis| format!("s_{}", AXES[axis].0), |r| r.sliding_surface);
    let velocity = one_series(|axis| VELOCITY[axis].0.to_string(), |r| r.nu);
    let effort = one_series(|axis| WRENCH[axis].0.to_string(), |r| r.tau);
    // Each figure's panels are built only when it is drawn: a long trace's points are held
    // for one figure at a time.
    let figures = [
        Figure::square("fig3_path.png", || vec![path_panel(rows)]),
        Figure {
            name: "fig4_errors.png",
            size_px: (1400, 1000),
            grid: (3, 2),
            panels: Box::new(|| error_panels(rows)),
        },
        Figure::column("fig5_sliding_surfaces.png", || {
            scaled_after_start(rows, per_axis("sliding surface", rows, &SURFACE, &surface))
        }),
        Figure::column("fig6_velocities.png", || {
            per_axis("velocity", rows, &VELOCITY, &velocity)
        }),
        Figure::column("fig7_gains.png", || gain_panels(rows)),
        Figure::column("fig8_control.png", || {
            scaled_after_start(rows, per_axis("control effort", rows, &WRENCH, &effort))
        }),
    ];
    let mut written = Vec::new();
    for figure in figures {
        let path = dir.join(figure.name);
        draw_line_panels(&path, figure.size_px, figure.grid, &(figure.panels)())?;
        written.push(path);
    }
    Ok(written)
}

#[cfg(test)]
mod tests;
