//! `campaign.png`: the controllers side by side across the campaign's cases. Nine panels (max
//! |e|, TV of tau and max |tau|, each per axis); along x the cases (every combination of the
//! variations other than the controller), one marker per controller, on a log scale, since the
//! laws differ by orders of magnitude in TV. A run that diverged is a cross at the top of the
//! panel. Drawn from the rows alone, so `merge` draws it without the campaign file. The palette and
//! the panel frame are `output::plot`'s, as the SITL figures'.

use std::path::Path;

use plotters::coord::combinators::LogCoord;
use plotters::coord::ranged1d::{SegmentValue, SegmentedCoord};
use plotters::coord::types::RangedCoordusize;
use plotters::coord::Shift;
use plotters::prelude::*;

use super::config::amplitude_text;
use super::{RunMetrics, RunRow};
use crate::output::plot::{colour, failed, log_tick, panel_frame};

/// The case of a row without its controller: what the x axis shows.
fn case_key(row: &RunRow) -> String {
    let c = &row.case;
    format!(
        "{}|{}|{}|{:?}|{:?}|{}|{}|{:?}|{:?}",
        c.nominal_inertia_factor,
        c.current_speed_m_s,
        c.current_direction_deg,
        c.disturbance_amplitude,
        c.noise_level,
        c.sample_loss_rate,
        c.seed,
        c.plant,
        c.streams
    )
}

/// A short label naming only what varies across the rows (the rest is the same everywhere).
fn case_labels(rows: &[RunRow], representatives: &[&RunRow]) -> Vec<String> {
    type Part = fn(&RunRow) -> String;
    let parts: [Part; 9] = [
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
        |r| r.case.plant.as_ref().map_or(String::new(), |p| p.label()),
        |r| r.case.streams.map_or(String::new(), |s| s.label()),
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

/// One panel: one axis of one metric.
struct Panel {
    title: String,
    unit: &'static str,
    pick: fn(&RunMetrics) -> [f64; 3],
    axis: usize,
}

impl Panel {
    /// The panel's value of a run that finished.
    fn value(&self, metrics: &RunMetrics) -> f64 {
        (self.pick)(metrics)[self.axis]
    }
}

/// The nine panels, a row per metric: max |e|, TV of tau, max |tau|; a column per axis.
fn panels() -> Vec<Panel> {
    let axis_names = ["x", "y", "psi"];
    let kinds: [PanelKind; 3] = [
        ("max |e|", ["m", "m", "rad"], |m| m.max_error),
        ("TV of tau", ["N/s", "N/s", "N m/s"], |m| m.tv_tau_per_s),
        ("max |tau|", ["N", "N", "N m"], |m| m.max_abs_tau),
    ];
    kinds
        .into_iter()
        .flat_map(|(name, units, pick)| {
            (0..3).map(move |axis| Panel {
                title: format!("{name} {}", axis_names[axis]),
                unit: units[axis],
                pick,
                axis,
            })
        })
        .collect()
}

/// The cases and controllers of the rows, in the order they first appear (row order), so the
/// figure is as deterministic as the table.
struct Cases<'a> {
    rows: &'a [RunRow],
    keys: Vec<String>,
    labels: Vec<String>,
    controllers: Vec<&'a str>,
}

impl<'a> Cases<'a> {
    fn new(rows: &'a [RunRow]) -> Self {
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
        Cases {
            rows,
            keys,
            labels,
            controllers,
        }
    }

    fn count(&self) -> usize {
        self.keys.len()
    }

    /// The x position of a row: its case's number.
    fn case_of(&self, row: &RunRow) -> usize {
        let key = case_key(row);
        self.keys.iter().position(|k| *k == key).unwrap_or(0)
    }

    /// One controller's points on a panel (values below the scale at its bottom), and the
    /// cases where it diverged.
    fn points(&self, panel: &Panel, controller: &str, low: f64) -> (Vec<CasePoint>, Vec<CaseAt>) {
        let mut points = Vec::new();
        let mut diverged = Vec::new();
        let of = self
            .rows
            .iter()
            .filter(|row| row.case.controller.name() == controller);
        for row in of {
            let at = SegmentValue::CenterOf(self.case_of(row));
            match &row.metrics {
                Some(m) if panel.value(m).is_finite() => points.push((at, panel.value(m).max(low))),
                Some(_) => {}
                None => diverged.push(at),
            }
        }
        (points, diverged)
    }

    /// A panel's log scale: half the smallest positive value to twice the largest (a span of
    /// at least 8), or 1e-3..1 when no run finished.
    fn log_range(&self, panel: &Panel) -> (f64, f64) {
        let finite: Vec<f64> = self
            .rows
            .iter()
            .filter_map(|row| row.metrics.as_ref())
            .map(|m| panel.value(m))
            .filter(|value| value.is_finite() && *value > 0.0)
            .collect();
        if finite.is_empty() {
            return (1e-3, 1.0);
        }
        let low = finite.iter().copied().fold(f64::MAX, f64::min);
        let high = finite.iter().copied().fold(f64::MIN, f64::max);
        (low / 2.0, (high * 2.0).max(low * 4.0))
    }
}

/// A case on a panel's x axis.
type CaseAt = SegmentValue<usize>;
/// A value at a case.
type CasePoint = (CaseAt, f64);

/// The key's geometry below the panels: columns of case labels wide enough for the longest.
struct KeyLayout {
    column_px: u32,
    columns: usize,
    line_px: u32,
    height_px: u32,
}

impl KeyLayout {
    fn new(cases: &Cases, width_px: u32) -> Self {
        let longest = cases.labels.iter().map(String::len).max().unwrap_or(4);
        let column_px = (longest as u32 + 6) * 8;
        let columns = (width_px / column_px).max(1) as usize;
        let line_px = 18u32;
        KeyLayout {
            column_px,
            columns,
            line_px,
            height_px: 90 + cases.count().div_ceil(columns) as u32 * line_px,
        }
    }
}

const WIDTH_PX: u32 = 1800;
const PANEL_ROW_PX: u32 = 420;

/// Draws the figure into `path`.
pub fn write_figure(path: &Path, campaign: &str, rows: &[RunRow]) -> Result<(), String> {
    if rows.is_empty() {
        return Err("no runs to draw".to_string());
    }
    let cases = Cases::new(rows);
    // The x axis shows case numbers; the key below the panels names each case and each
    // controller's marker (labels of this length do not fit under an axis).
    let key = KeyLayout::new(&cases, WIDTH_PX);
    let height = 40 + 3 * PANEL_ROW_PX + key.height_px;
    let root = BitMapBackend::new(path, (WIDTH_PX, height)).into_drawing_area();
    root.fill(&WHITE).map_err(failed)?;
    let title = format!(
        "campaign {campaign}: {} runs, {} controllers over {} cases (log scale; x at the top = diverged)",
        rows.len(),
        cases.controllers.len(),
        cases.count()
    );
    let root = root.titled(&title, ("sans-serif", 24)).map_err(failed)?;
    let (first_row, rest) = root.split_vertically(PANEL_ROW_PX);
    let (second_row, rest) = rest.split_vertically(PANEL_ROW_PX);
    let (third_row, key_area) = rest.split_vertically(PANEL_ROW_PX);
    let areas = [first_row, second_row, third_row]
        .iter()
        .flat_map(|row_area| row_area.split_evenly((1, 3)))
        .collect::<Vec<_>>();
    for (area, panel) in areas.iter().zip(panels()) {
        draw_panel(area, &panel, &cases)?;
    }
    draw_key(&key_area, &cases, &key)?;
    root.present().map_err(failed)
}

/// One panel: a case-numbered x axis, a log y axis, per controller its markers joined by a
/// faint line, and a cross at the top for each run that diverged.
fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    panel: &Panel,
    cases: &Cases,
) -> Result<(), String> {
    let count = cases.count();
    let (low, high) = cases.log_range(panel);
    let mut chart = panel_frame(area, &panel.title, 75)
        .build_cartesian_2d(
            // A segmented integer range includes its end: `0..count - 1` is `count` segments
            // (and `0..0` would have no width, so a single case gets a spare segment).
            (0..count.max(2) - 1).into_segmented(),
            (low..high).log_scale(),
        )
        .map_err(failed)?;
    draw_mesh(&mut chart, panel, count)?;
    for (which, controller) in cases.controllers.iter().enumerate() {
        let (points, diverged) = cases.points(panel, controller, low);
        draw_controller(&mut chart, which, &points, &diverged, high / 1.25)?;
    }
    Ok(())
}

/// A panel's axes: the cases along x, the values on a log scale along y.
type PanelCoord = Cartesian2d<SegmentedCoord<RangedCoordusize>, LogCoord<f64>>;

/// The panel's grid and axis labels.
fn draw_mesh<DB: DrawingBackend>(
    chart: &mut ChartContext<'_, DB, PanelCoord>,
    panel: &Panel,
    count: usize,
) -> Result<(), String> {
    let every = count.div_ceil(32).max(1);
    let label_text = |value: &SegmentValue<usize>| match value {
        SegmentValue::CenterOf(index) if *index < count && index % every == 0 => index.to_string(),
        _ => String::new(),
    };
    chart
        .configure_mesh()
        .disable_x_mesh()
        .light_line_style(WHITE)
        .x_labels(count + 1)
        .x_label_formatter(&label_text)
        .x_desc("case (see the key below)")
        .y_labels(8)
        .y_label_formatter(&|value| log_tick(*value))
        .y_desc(panel.unit)
        .draw()
        .map_err(failed)
}

/// Controller `which`'s markers at `points`, and its diverged cases as crosses at `top`.
fn draw_controller<DB: DrawingBackend>(
    chart: &mut ChartContext<'_, DB, PanelCoord>,
    which: usize,
    points: &[CasePoint],
    diverged: &[CaseAt],
    top: f64,
) -> Result<(), String> {
    let colour = colour(which);
    // A faint line to follow one controller across the cases; the markers carry the
    // values.
    chart
        .draw_series(LineSeries::new(
            points.iter().cloned(),
            colour.mix(0.35).stroke_width(1),
        ))
        .map_err(failed)?;
    chart
        .draw_series(
            points
                .iter()
                .map(|point| EmptyElement::at(point.clone()) + marker(which, colour)),
        )
        .map_err(failed)?;
    chart
        .draw_series(
            diverged
                .iter()
                .map(|at| Cross::new((at.clone(), top), 7, colour.stroke_width(3))),
        )
        .map_err(failed)?;
    Ok(())
}

/// The key: the controllers' markers on one line, then the cases in columns.
fn draw_key<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    cases: &Cases,
    key: &KeyLayout,
) -> Result<(), String> {
    let font = ("sans-serif", 15).into_font();
    let mut x = 20i32;
    for (which, controller) in cases.controllers.iter().enumerate() {
        area.draw(
            &(EmptyElement::at((x + 8, 25))
                + marker(which, colour(which))
                + Text::new(controller.to_string(), (16, -8), font.clone())),
        )
        .map_err(failed)?;
        x += 40 + 9 * controller.len() as i32;
    }
    area.draw(&Text::new(
        "x at the top of a panel = diverged",
        (x + 20, 17),
        font.clone(),
    ))
    .map_err(failed)?;
    let per_column = cases.count().div_ceil(key.columns);
    for (index, label) in cases.labels.iter().enumerate() {
        let column = (index / per_column) as i32;
        let line = (index % per_column) as i32;
        let at = (
            20 + column * key.column_px as i32,
            55 + line * key.line_px as i32,
        );
        area.draw(&Text::new(format!("{index:>3}  {label}"), at, font.clone()))
            .map_err(failed)?;
    }
    Ok(())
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
