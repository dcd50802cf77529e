//! PNG figures like the paper's figures 3-8, drawn from the decimated trace.

use std::path::{Path, PathBuf};

use plotters::prelude::*;

use super::report::TraceRow;

type Series = (String, Vec<(f64, f64)>);

/// One panel of a figure: a title, axis labels, and its series.
struct Panel {
    title: String,
    x_label: &'static str,
    y_label: String,
    series: Vec<Series>,
    x_range: Option<(f64, f64)>,
    /// The y scale covers only the points from this time on (earlier ones are clipped at the
    /// panel's edge): a large start offset would otherwise flatten the rest of the run.
    y_from: Option<f64>,
    equal_aspect: bool,
}

const COLOURS: [RGBColor; 3] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
];

fn bounds(panel: &Panel) -> ((f64, f64), (f64, f64)) {
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for (_, points) in &panel.series {
        for &(x, y) in points {
            if let Some((lo, hi)) = panel.x_range {
                if x < lo || x > hi {
                    continue;
                }
            }
            if x.is_finite() && y.is_finite() {
                x0 = x0.min(x);
                x1 = x1.max(x);
                if panel.y_from.is_none_or(|from| x >= from) {
                    y0 = y0.min(y);
                    y1 = y1.max(y);
                }
            }
        }
    }
    if let Some(range) = panel.x_range {
        (x0, x1) = range;
    }
    if x0 > x1 || y0 > y1 {
        return ((0.0, 1.0), (0.0, 1.0));
    }
    if panel.equal_aspect {
        let half = ((x1 - x0).max(y1 - y0) / 2.0).max(1e-9) * 1.05;
        let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
        return ((cx - half, cx + half), (cy - half, cy + half));
    }
    let pad = ((y1 - y0) * 0.05).max(1e-9);
    ((x0, x1.max(x0 + 1e-9)), (y0 - pad, y1 + pad))
}

fn draw(
    path: &Path,
    size: (u32, u32),
    grid: (usize, usize),
    panels: &[Panel],
) -> Result<(), String> {
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let areas = root.split_evenly(grid);
    for (area, panel) in areas.iter().zip(panels) {
        let ((x0, x1), (y0, y1)) = bounds(panel);
        let mut chart = ChartBuilder::on(area)
            .caption(&panel.title, ("sans-serif", 18))
            .margin(8)
            .x_label_area_size(35)
            .y_label_area_size(65)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .x_desc(panel.x_label)
            .y_desc(panel.y_label.as_str())
            .x_label_formatter(&|v| tick(*v, x1 - x0))
            .y_label_formatter(&|v| tick(*v, y1 - y0))
            .draw()
            .map_err(|e| e.to_string())?;
        for (index, (name, points)) in panel.series.iter().enumerate() {
            let colour = COLOURS[index % COLOURS.len()];
            let visible = points
                .iter()
                .filter(|(x, _)| *x >= x0 && *x <= x1)
                .map(|&(x, y)| (x, y.clamp(y0, y1)));
            chart
                .draw_series(LineSeries::new(visible, colour.stroke_width(2)))
                .map_err(|e| e.to_string())?
                .label(name.as_str())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], colour.stroke_width(2))
                });
        }
        if panel.series.len() > 1 {
            chart
                .configure_series_labels()
                .position(emptiest_corner(panel, (x0, x1), (y0, y1)))
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()
                .map_err(|e| e.to_string())?;
        }
    }
    root.present().map_err(|e| e.to_string())
}

/// A tick label with as many decimals as the axis span needs, and never "-0".
fn tick(value: f64, span: f64) -> String {
    let decimals = if span > 0.0 && span.is_finite() {
        (2.0 - span.log10().floor()).clamp(0.0, 6.0) as usize
    } else {
        2
    };
    let text = format!("{value:.decimals$}");
    match text.strip_prefix('-') {
        Some(rest) if rest.chars().all(|c| c == '0' || c == '.') => rest.to_string(),
        _ => text,
    }
}

/// The corner of the panel (a fifth of its width and height) that the fewest points fall in:
/// where the legend hides the least of the data.
fn emptiest_corner(
    panel: &Panel,
    (x0, x1): (f64, f64),
    (y0, y1): (f64, f64),
) -> SeriesLabelPosition {
    let (w, h) = ((x1 - x0) * 0.35, (y1 - y0) * 0.25);
    let corners = [
        (SeriesLabelPosition::UpperRight, x1 - w, x1, y1 - h, y1),
        (SeriesLabelPosition::UpperLeft, x0, x0 + w, y1 - h, y1),
        (SeriesLabelPosition::LowerRight, x1 - w, x1, y0, y0 + h),
        (SeriesLabelPosition::LowerLeft, x0, x0 + w, y0, y0 + h),
    ];
    let count = |(lx, hx, ly, hy): (f64, f64, f64, f64)| {
        panel
            .series
            .iter()
            .flat_map(|(_, points)| points)
            .filter(|&&(x, y)| x >= lx && x <= hx && y >= ly && y <= hy)
            .count()
    };
    corners
        .into_iter()
        .min_by_key(|(_, lx, hx, ly, hy)| count((*lx, *hx, *ly, *hy)))
        .map_or(SeriesLabelPosition::UpperRight, |corner| corner.0)
}

fn column(rows: &[TraceRow], pick: impl Fn(&TraceRow) -> f64) -> Vec<(f64, f64)> {
    rows.iter().map(|row| (row.time_s, pick(row))).collect()
}

const AXES: [(&str, &str); 3] = [("x", "m"), ("y", "m"), ("psi", "rad")];
const WRENCH: [(&str, &str); 3] = [
    ("tau_1 surge", "N"),
    ("tau_2 sway", "N"),
    ("tau_3 yaw", "N m"),
];

fn per_axis(
    title: &str,
    rows: &[TraceRow],
    units: &[(&str, &str); 3],
    pick: impl Fn(&TraceRow, usize) -> Vec<(String, f64)>,
    x_range: Option<(f64, f64)>,
    y_from: Option<f64>,
) -> Vec<Panel> {
    (0..3)
        .map(|axis| {
            let names: Vec<String> = pick(&rows[0], axis).into_iter().map(|(n, _)| n).collect();
            let series = names
                .iter()
                .enumerate()
                .map(|(which, name)| (name.clone(), column(rows, |row| pick(row, axis)[which].1)))
                .collect();
            Panel {
                title: format!("{title} {}", units[axis].0),
                x_label: "t (s)",
                y_label: units[axis].1.to_string(),
                series,
                x_range,
                y_from,
                equal_aspect: false,
            }
        })
        .collect()
}

/// Writes the six figures into `dir` and returns their paths.
pub fn write_figures(dir: &Path, rows: &[TraceRow]) -> Result<Vec<PathBuf>, String> {
    if rows.is_empty() {
        return Err("no trace rows to draw".to_string());
    }
    let mut written = Vec::new();
    let mut emit = |name: &str, size, grid, panels: Vec<Panel>| -> Result<(), String> {
        let path = dir.join(name);
        draw(&path, size, grid, &panels)?;
        written.push(path);
        Ok(())
    };
    let path_panel = Panel {
        title: "Path (fig. 3)".to_string(),
        x_label: "y east (m)",
        y_label: "x north (m)".to_string(),
        series: vec![
            (
                "reference".to_string(),
                rows.iter()
                    .map(|r| (r.eta_reference[1], r.eta_reference[0]))
                    .collect(),
            ),
            (
                "vehicle".to_string(),
                rows.iter().map(|r| (r.eta[1], r.eta[0])).collect(),
            ),
        ],
        x_range: None,
        y_from: None,
        equal_aspect: true,
    };
    emit("fig3_path.png", (800, 800), (1, 1), vec![path_panel])?;

    let end = rows.last().map(|r| r.time_s).unwrap_or(1.0);
    let error =
        |row: &TraceRow, axis: usize| vec![(format!("e_{}", AXES[axis].0), row.error[axis])];
    // The full-run panels scale to the error after the start-up (Table 1's 30 s, or the
    // second half of a shorter run); the start-up offset is clipped at the edge.
    let settled = 30.0f64.min(end / 2.0);
    let full = per_axis(
        &format!("error (scale from t = {settled} s)"),
        rows,
        &AXES,
        error,
        None,
        Some(settled),
    );
    let zoom = per_axis(
        "error (disturbance window)",
        rows,
        &AXES,
        error,
        Some((190.0f64.min(end), 410.0f64.min(end))),
        None,
    );
    let mut panels = Vec::new();
    for (f, z) in full.into_iter().zip(zoom) {
        panels.push(f);
        panels.push(z);
    }
    emit("fig4_errors.png", (1400, 1000), (3, 2), panels)?;

    let surface = |row: &TraceRow, axis: usize| {
        vec![(format!("s_{}", AXES[axis].0), row.sliding_surface[axis])]
    };
    // s = e_dot + lambda e: a velocity.
    let surface_units = [("x", "m/s"), ("y", "m/s"), ("psi", "rad/s")];
    emit(
        "fig5_sliding_surfaces.png",
        (1000, 1000),
        (3, 1),
        per_axis("sliding surface", rows, &surface_units, surface, None, None),
    )?;

    let velocity_units = [
        ("u surge", "m/s"),
        ("v sway", "m/s"),
        ("r yaw rate", "rad/s"),
    ];
    let velocity =
        |row: &TraceRow, axis: usize| vec![(velocity_units[axis].0.to_string(), row.nu[axis])];
    emit(
        "fig6_velocities.png",
        (1000, 1000),
        (3, 1),
        per_axis("velocity", rows, &velocity_units, velocity, None, None),
    )?;

    let gains = |row: &TraceRow, axis: usize| {
        vec![
            (format!("k_{}", AXES[axis].0), row.gain[axis]),
            (
                format!("|d_{}| eq. (23)", AXES[axis].0),
                row.lumped_disturbance[axis],
            ),
        ]
    };
    let gain_units = [("x", "m/s^2"), ("y", "m/s^2"), ("psi", "rad/s^2")];
    emit(
        "fig7_gains.png",
        (1000, 1000),
        (3, 1),
        per_axis("adaptive gain vs |d|", rows, &gain_units, gains, None, None),
    )?;

    let effort = |row: &TraceRow, axis: usize| vec![(WRENCH[axis].0.to_string(), row.tau[axis])];
    emit(
        "fig8_control.png",
        (1000, 1000),
        (3, 1),
        per_axis("control effort", rows, &WRENCH, effort, None, None),
    )?;
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_never_read_minus_zero() {
        assert_eq!(tick(-0.0, 1.0), "0.00");
        assert_eq!(tick(-0.0004, 1.0), "0.00");
        assert_eq!(tick(-0.25, 1.0), "-0.25");
        assert_eq!(tick(-3.0e-7, 200.0), "0");
        assert_eq!(tick(150.0, 200.0), "150");
    }

    fn panel(points: Vec<(f64, f64)>, y_from: Option<f64>) -> Panel {
        Panel {
            title: String::new(),
            x_label: "t (s)",
            y_label: String::new(),
            series: vec![("e".to_string(), points)],
            x_range: None,
            y_from,
            equal_aspect: false,
        }
    }

    #[test]
    fn the_start_offset_does_not_set_the_scale_and_the_legend_avoids_the_data() {
        let p = panel(vec![(0.0, 100.0), (40.0, 1.0), (50.0, -1.0)], Some(30.0));
        let ((x0, x1), (y0, y1)) = bounds(&p);
        assert_eq!((x0, x1), (0.0, 50.0));
        assert!(y0 > -1.2 && y1 < 1.2, "{y0} {y1}");
        // Data along the top: the legend goes to a lower corner.
        let top: Vec<(f64, f64)> = (0..=100).map(|i| (f64::from(i), 10.0)).collect();
        let mut p = panel(top, None);
        p.series[0].1.push((50.0, 0.0));
        let corner = emptiest_corner(&p, (0.0, 100.0), (0.0, 10.0));
        assert!(matches!(
            corner,
            SeriesLabelPosition::LowerLeft | SeriesLabelPosition::LowerRight
        ));
    }
}
