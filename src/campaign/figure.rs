//! `campaign.png`: the controllers side by side across the campaign's cases. Nine panels (max
//! |e|, TV of tau and max |tau|, each per axis); along x the cases (every combination of the
//! variations other than the controller), one marker per controller, on a log scale, since the
//! laws differ by orders of magnitude in TV. A run that diverged is a cross at the top of the
//! panel. Drawn from the rows alone, so `merge` draws it without the campaign file. The style
//! (palette, fonts, margins, legend box) follows `sitl::figures`.

use std::path::Path;

use plotters::coord::ranged1d::SegmentValue;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::config::amplitude_text;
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
            let first = rows.first().map(|row| part(row));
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
        if !controllers.contains(&row.case.controller.as_str()) {
            controllers.push(&row.case.controller);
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
    let kinds: [(&str, [&'static str; 3], fn(&RunMetrics) -> [f64; 3]); 3] = [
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

    // Long labels stand rotated under the axis; past a few dozen cases only every n-th is
    // named, or they would overlap.
    let longest = labels.iter().map(String::len).max().unwrap_or(4);
    let label_area = (longest as u32 * 7 + 20).clamp(40, 260);
    let every = cases.div_ceil(40).max(1);
    let width = (1800u32).max(cases as u32 * 3 * 14 + 300);
    let root = BitMapBackend::new(path, (width, 1350 + 3 * label_area)).into_drawing_area();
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
    let areas = root.split_evenly((3, 3));
    for (panel_index, (area, panel)) in areas.iter().zip(&panels).enumerate() {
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
            .x_label_area_size(label_area)
            .y_label_area_size(75)
            .build_cartesian_2d((0..cases).into_segmented(), (low..high).log_scale())
            .map_err(|e| e.to_string())?;
        let label_text = |value: &SegmentValue<usize>| match value {
            SegmentValue::CenterOf(index) if index % every == 0 => {
                labels.get(*index).cloned().unwrap_or_default()
            }
            _ => String::new(),
        };
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(cases + 1)
            .x_label_formatter(&label_text)
            .x_label_style(
                TextStyle::from(
                    ("sans-serif", 13)
                        .into_font()
                        .transform(FontTransform::Rotate90),
                )
                .pos(Pos::new(HPos::Left, VPos::Center)),
            )
            .y_desc(panel.unit)
            .draw()
            .map_err(|e| e.to_string())?;
        for (which, controller) in controllers.iter().enumerate() {
            let colour = COLOURS[which % COLOURS.len()];
            let mut points: Vec<(usize, f64)> = Vec::new();
            let mut diverged: Vec<usize> = Vec::new();
            for row in rows.iter().filter(|row| row.case.controller == *controller) {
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
            let size = 4 + (which % 3) as i32;
            let series = chart
                .draw_series(points.iter().map(|&(index, value)| {
                    EmptyElement::at((at(index), value)) + marker(which, size, colour)
                }))
                .map_err(|e| e.to_string())?;
            if panel_index == 0 {
                series.label(*controller).legend(move |(x, y)| {
                    EmptyElement::at((x + 9, y)) + marker(which, size, colour)
                });
            }
            let top = high / 1.25;
            chart
                .draw_series(
                    diverged
                        .iter()
                        .map(|&index| Cross::new((at(index), top), 7, colour.stroke_width(3))),
                )
                .map_err(|e| e.to_string())?;
        }
        if panel_index == 0 {
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperRight)
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()
                .map_err(|e| e.to_string())?;
        }
    }
    root.present().map_err(|e| e.to_string())
}

/// A marker that tells the controllers apart when they land on the same value: filled and
/// hollow circles and triangles, by turns.
fn marker<DB: DrawingBackend>(
    which: usize,
    size: i32,
    colour: RGBColor,
) -> DynElement<'static, DB, (i32, i32)> {
    match which % 4 {
        0 => Circle::new((0, 0), size, colour.filled()).into_dyn(),
        1 => TriangleMarker::new((0, 0), size + 2, colour.filled()).into_dyn(),
        2 => Circle::new((0, 0), size + 1, colour.stroke_width(2)).into_dyn(),
        _ => TriangleMarker::new((0, 0), size + 3, colour.stroke_width(2)).into_dyn(),
    }
}
