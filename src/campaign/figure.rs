//! `campaign.png`: the controllers side by side across the campaign's cases. Nine panels (max
//! |e|, TV of tau and max |tau|, each per axis); along x the cases (every combination of the
//! variations other than the controller), one marker per controller, on a log scale, since the
//! laws differ by orders of magnitude in TV. A run that diverged is a cross at the top of the
//! panel. Drawn from the rows alone, so `merge` draws it without the campaign file. The style
//! (palette, fonts, margins, legend box) follows `sitl::figures`.

use std::path::Path;

use plotters::coord::ranged1d::SegmentValue;
use plotters::prelude::*;

use super::config::amplitude_text;
use super::summary::compact;
use super::{RunMetrics, RunRow};

/// `sitl::figures`' three colours (matplotlib's tab10) and the next ones of the same palette.
const COLOURS: [RGBColor; 7] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
];

/// The case of a row without its controller: what the x axis shows.
fn case_key(row: &RunRow) -> String {
    let c = &row.case;
    format!(
        "{}|{}|{}|{:?}|{:?}|{}|{}",
        c.nominal_inertia_factor,
        c.current_speed_m_s,
        c.current_direction_deg,
        c.disturbance_amplitude,
        c.noise_level,
        c.sample_loss_rate,
        c.seed
    )
}

/// A short label naming only what varies across the rows (the rest is the same everywhere).
fn case_labels(rows: &[RunRow], representatives: &[&RunRow]) -> Vec<String> {
    type Part = fn(&RunRow) -> String;
    let parts: [Part; 7] = [
        |r| format!("M x{}", r.case.nominal_inertia_factor),
        |r| format!("Vc {}", r.case.current_speed_m_s),
        |r| format!("@{} deg", r.case.current_direction_deg),
        |r| format!("d {}", amplitude_text(&r.case.disturbance_amplitude)),
        |r| match r.case.noise_level {
            Some(level) => format!("noise {level}"),
            None => "noise base".to_string(),
        },
        |r| format!("loss {}", r.case.sample_loss_rate),
        |r| format!("seed {}", r.case.seed),
    ];
    let varying: Vec<&Part> = parts
        .iter()
        .filter(|part| {
            let first = rows.first().map(*part);
            rows.iter().any(|row| Some(part(row)) != first)
        })
        .collect();
    representatives
        .iter()
        .map(|row| {
            if varying.is_empty() {
                "base".to_string()
            } else {
                varying
                    .iter()
                    .map(|part| part(row))
                    .collect::<Vec<_>>()
                    .join(", ")
            }
        })
        .collect()
}

/// A metric drawn per axis: its name, the axes' units, and where it sits in the metrics.
type PanelKind = (&'static str, [&'static str; 3], fn(&RunMetrics) -> [f64; 3]);

struct Panel {
    title: String,
    unit: &'static str,
    pick: fn(&RunMetrics) -> [f64; 3],
    axis: usize,
}

/// Draws the figure into `path`.
pub fn write_figure(path: &Path, campaign: &str, rows: &[RunRow]) -> Result<(), String> {
    if rows.is_empty() {
        return Err("no runs to draw".to_string());
    }
    // Cases and controllers in the order they first appear (row order), so the figure is as
    // deterministic as the table.
    let mut keys: Vec<String> = Vec::new();
    let mut representatives: Vec<&RunRow> = Vec::new();
    let mut controllers: Vec<&str> = Vec::new();
    for row in rows {
        let key = case_key(row);
        if !keys.contains(&key) {
            keys.push(key);
            representatives.push(row);
        }
        if !controllers.contains(&row.case.controller.name()) {
            controllers.push(row.case.controller.name());
        }
    }
    let labels = case_labels(rows, &representatives);
    let cases = keys.len();
    let case_of = |row: &RunRow| {
        keys.iter()
            .position(|key| *key == case_key(row))
            .unwrap_or(0)
    };

    let axis_names = ["x", "y", "psi"];
    let mut panels = Vec::new();
    let kinds: [PanelKind; 3] = [
        ("max |e|", ["m", "m", "rad"], |m| m.max_error),
        ("TV of tau", ["N/s", "N/s", "N m/s"], |m| m.tv_tau_per_s),
        ("max |tau|", ["N", "N", "N m"], |m| m.max_abs_tau),
    ];
    for (name, units, pick) in kinds {
        for axis in 0..3 {
            panels.push(Panel {
                title: format!("{name} {}", axis_names[axis]),
                unit: units[axis],
                pick,
                axis,
            });
        }
    }

    // The x axis shows case numbers; the key below the panels names each case and each
    // controller's marker (labels of this length do not fit under an axis).
    let every = cases.div_ceil(32).max(1);
    let longest = labels.iter().map(String::len).max().unwrap_or(4);
    let width = 1800u32;
    let key_column_px = (longest as u32 + 6) * 8;
    let key_columns = (width / key_column_px).max(1) as usize;
    let key_line_px = 18u32;
    let key_height = 90 + cases.div_ceil(key_columns) as u32 * key_line_px;
    let row_height = 420u32;
    let root =
        BitMapBackend::new(path, (width, 40 + 3 * row_height + key_height)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let root = root
        .titled(
            &format!(
                "campaign {campaign}: {} runs, {} controllers over {cases} cases (log scale; x at the top = diverged)",
                rows.len(),
                controllers.len()
            ),
            ("sans-serif", 24),
        )
        .map_err(|e| e.to_string())?;
    let (first_row, rest) = root.split_vertically(row_height);
    let (second_row, rest) = rest.split_vertically(row_height);
    let (third_row, key_area) = rest.split_vertically(row_height);
    let mut areas = Vec::new();
    for row_area in [first_row, second_row, third_row] {
        areas.extend(row_area.split_evenly((1, 3)));
    }
    for (area, panel) in areas.iter().zip(&panels) {
        let mut finite: Vec<f64> = Vec::new();
        for row in rows {
            if let Some(m) = &row.metrics {
                let value = (panel.pick)(m)[panel.axis];
                if value.is_finite() && value > 0.0 {
                    finite.push(value);
                }
            }
        }
        let (low, high) = if finite.is_empty() {
            (1e-3, 1.0)
        } else {
            let low = finite.iter().copied().fold(f64::MAX, f64::min);
            let high = finite.iter().copied().fold(f64::MIN, f64::max);
            (low / 2.0, (high * 2.0).max(low * 4.0))
        };
        let mut chart = ChartBuilder::on(area)
            .caption(&panel.title, ("sans-serif", 18))
            .margin(8)
            .x_label_area_size(35)
            .y_label_area_size(75)
            .build_cartesian_2d(
                // A segmented integer range includes its end: `0..cases - 1` is `cases` segments
                // (and `0..0` would have no width, so a single case gets a spare segment).
                (0..cases.max(2) - 1).into_segmented(),
                (low..high).log_scale(),
            )
            .map_err(|e| e.to_string())?;
        let label_text = |value: &SegmentValue<usize>| match value {
            SegmentValue::CenterOf(index) if *index < cases && index % every == 0 => {
                index.to_string()
            }
            _ => String::new(),
        };
        chart
            .configure_mesh()
            .disable_x_mesh()
            .light_line_style(WHITE)
            .x_labels(cases + 1)
            .x_label_formatter(&label_text)
            .x_desc("case (see the key below)")
            .y_labels(8)
            .y_label_formatter(&|value| compact(*value))
            .y_desc(panel.unit)
            .draw()
            .map_err(|e| e.to_string())?;
        for (which, controller) in controllers.iter().enumerate() {
            let colour = COLOURS[which % COLOURS.len()];
            let mut points: Vec<(usize, f64)> = Vec::new();
            let mut diverged: Vec<usize> = Vec::new();
            for row in rows
                .iter()
                .filter(|row| row.case.controller.name() == *controller)
            {
                match &row.metrics {
                    Some(m) => {
                        let value = (panel.pick)(m)[panel.axis];
                        if value.is_finite() {
                            points.push((case_of(row), value.max(low)));
                        }
                    }
                    None => diverged.push(case_of(row)),
                }
            }
            let at = |index: usize| SegmentValue::CenterOf(index);
            // A faint line to follow one controller across the cases; the markers carry the
            // values.
            chart
                .draw_series(LineSeries::new(
                    points.iter().map(|&(index, value)| (at(index), value)),
                    colour.mix(0.35).stroke_width(1),
                ))
                .map_err(|e| e.to_string())?;
            chart
                .draw_series(points.iter().map(|&(index, value)| {
                    EmptyElement::at((at(index), value)) + marker(which, colour)
                }))
                .map_err(|e| e.to_string())?;
            let top = high / 1.25;
            chart
                .draw_series(
                    diverged
                        .iter()
                        .map(|&index| Cross::new((at(index), top), 7, colour.stroke_width(3))),
                )
                .map_err(|e| e.to_string())?;
        }
    }

    // The key: the controllers' markers on one line, then the cases in columns.
    let font = ("sans-serif", 15).into_font();
    let mut x = 20i32;
    for (which, controller) in controllers.iter().enumerate() {
        let colour = COLOURS[which % COLOURS.len()];
        key_area
            .draw(
                &(EmptyElement::at((x + 8, 25))
                    + marker(which, colour)
                    + Text::new(controller.to_string(), (16, -8), font.clone())),
            )
            .map_err(|e| e.to_string())?;
        x += 40 + 9 * controller.len() as i32;
    }
    key_area
        .draw(&Text::new(
            "x at the top of a panel = diverged",
            (x + 20, 17),
            font.clone(),
        ))
        .map_err(|e| e.to_string())?;
    let per_column = cases.div_ceil(key_columns);
    for (index, label) in labels.iter().enumerate() {
        let column = (index / per_column) as i32;
        let line = (index % per_column) as i32;
        key_area
            .draw(&Text::new(
                format!("{index:>3}  {label}"),
                (
                    20 + column * key_column_px as i32,
                    55 + line * key_line_px as i32,
                ),
                font.clone(),
            ))
            .map_err(|e| e.to_string())?;
    }
    root.present().map_err(|e| e.to_string())
}

/// A marker that tells the controllers apart when they land on the same value: filled and
/// hollow circles and triangles, by turns.
fn marker<DB: DrawingBackend>(
    which: usize,
    colour: RGBColor,
) -> DynElement<'static, DB, (i32, i32)> {
    let size = 4 + (which % 3) as i32;
    match which % 4 {
        0 => Circle::new((0, 0), size, colour.filled()).into_dyn(),
        1 => TriangleMarker::new((0, 0), size + 2, colour.filled()).into_dyn(),
        2 => Circle::new((0, 0), size + 1, colour.stroke_width(2)).into_dyn(),
        _ => TriangleMarker::new((0, 0), size + 3, colour.stroke_width(2)).into_dyn(),
    }
}
