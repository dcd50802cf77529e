//! PNG figures (plotters): one palette, one panel style, and the figure of line panels over
//! time that the SITL run draws. `sitl::figures` says which panels a run's figures have,
//! `campaign::figure` draws its log-scale panels with the same palette and panel style.

use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;

/// matplotlib's tab10, in its order: series `i` of any figure is `colour(i)`.
pub const PALETTE: [RGBColor; 7] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
];

/// The colour of series `index` (the palette repeats after seven).
pub fn colour(index: usize) -> RGBColor {
    PALETTE[index % PALETTE.len()]
}

/// plotters' errors as the text the callers report.
pub fn failed(error: impl std::fmt::Display) -> String {
    error.to_string()
}

/// A panel's frame: its title above, `y_label_px` for the y tick labels, 35 px for the x ones.
pub fn panel_frame<'a, 'b, DB: DrawingBackend>(
    area: &'a DrawingArea<DB, Shift>,
    title: &str,
    y_label_px: u32,
) -> ChartBuilder<'a, 'b, DB> {
    let mut builder = ChartBuilder::on(area);
    builder
        .caption(title, ("sans-serif", 18))
        .margin(8)
        .x_label_area_size(35)
        .y_label_area_size(y_label_px);
    builder
}

/// One `(name, points)` line of a panel.
pub type Series = (String, Vec<(f64, f64)>);

/// A panel of lines: a title, axis labels, and its series.
pub struct LinePanel {
    pub title: String,
    pub x_label: &'static str,
    pub y_label: String,
    pub series: Vec<Series>,
    /// Only this span of x is shown (all of it when `None`).
    pub x_range: Option<(f64, f64)>,
    /// The y scale covers only the points from this x on (earlier ones are clipped at the
    /// panel's edge): a large start offset would otherwise flatten the rest of the run.
    pub y_from: Option<f64>,
    /// The same scale on both axes (a path in the plane).
    pub equal_aspect: bool,
}

impl LinePanel {
    /// A panel over time, of all x, scaled to all points.
    pub fn over_time(title: String, y_label: &str, series: Vec<Series>) -> Self {
        LinePanel {
            title,
            x_label: "t (s)",
            y_label: y_label.to_string(),
            series,
            x_range: None,
            y_from: None,
            equal_aspect: false,
        }
    }
}

pub(crate) type Range = (f64, f64);

/// The finite points' extent in the shown x span: (x, y), y only from `y_from` on.
fn extent(panel: &LinePanel) -> Option<(Range, Range)> {
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    let shown = |x: f64| panel.x_range.is_none_or(|(lo, hi)| x >= lo && x <= hi);
    for &(x, y) in panel.series.iter().flat_map(|(_, points)| points) {
        if !shown(x) || !x.is_finite() || !y.is_finite() {
            continue;
        }
        x0 = x0.min(x);
        x1 = x1.max(x);
        if panel.y_from.is_none_or(|from| x >= from) {
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
    }
    if let Some(range) = panel.x_range {
        (x0, x1) = range;
    }
    (x0 <= x1 && y0 <= y1).then_some(((x0, x1), (y0, y1)))
}

/// The panel's axes: its extent, padded 5 % in y, or a square about its centre.
pub(crate) fn bounds(panel: &LinePanel) -> (Range, Range) {
    let Some(((x0, x1), (y0, y1))) = extent(panel) else {
        return ((0.0, 1.0), (0.0, 1.0));
    };
    if panel.equal_aspect {
        let half = ((x1 - x0).max(y1 - y0) / 2.0).max(1e-9) * 1.05;
        let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
        return ((cx - half, cx + half), (cy - half, cy + half));
    }
    let pad = ((y1 - y0) * 0.05).max(1e-9);
    ((x0, x1.max(x0 + 1e-9)), (y0 - pad, y1 + pad))
}

/// Draws `panels` on a `grid` (rows, columns) into a PNG of `size` pixels at `path`.
pub fn draw_line_panels(
    path: &Path,
    size: (u32, u32),
    grid: (usize, usize),
    panels: &[LinePanel],
) -> Result<(), String> {
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(failed)?;
    for (area, panel) in root.split_evenly(grid).iter().zip(panels) {
        draw_line_panel(area, panel)?;
    }
    root.present().map_err(failed)
}

fn draw_line_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    panel: &LinePanel,
) -> Result<(), String> {
    let ((x0, x1), (y0, y1)) = bounds(panel);
    let mut chart = panel_frame(area, &panel.title, 65)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(failed)?;
    chart
        .configure_mesh()
        .x_desc(panel.x_label)
        .y_desc(panel.y_label.as_str())
        .x_label_formatter(&|v| tick(*v, x1 - x0))
        .y_label_formatter(&|v| tick(*v, y1 - y0))
        .draw()
        .map_err(failed)?;
    for (index, (name, points)) in panel.series.iter().enumerate() {
        let style = colour(index).stroke_width(2);
        // Points beyond the y scale are drawn at its edge.
        let visible = points
            .iter()
            .filter(|(x, _)| *x >= x0 && *x <= x1)
            .map(|&(x, y)| (x, y.clamp(y0, y1)));
        chart
            .draw_series(LineSeries::new(visible, style))
            .map_err(failed)?
            .label(name.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], style));
    }
    if panel.series.len() > 1 {
        chart
            .configure_series_labels()
            .position(emptiest_corner(panel, (x0, x1), (y0, y1)))
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(failed)?;
    }
    Ok(())
}

/// A tick label with as many decimals as the axis span needs, and never "-0".
pub fn tick(value: f64, span: f64) -> String {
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

/// A tick label of a log-scale axis, one format for every tick of it: the mantissa's
/// significant digits (at most three) and the power of ten, `1e5`, `2.5e3`, `1e-2` (mixing
/// `1.000e5`, `10000` and `100.0` on one axis read as different quantities).
pub fn log_tick(value: f64) -> String {
    if value == 0.0 || !value.is_finite() {
        return value.to_string();
    }
    let text = format!("{value:.2e}");
    let (mantissa, exponent) = text.split_once('e').unwrap_or((&text, "0"));
    let mantissa = mantissa.trim_end_matches('0').trim_end_matches('.');
    format!("{mantissa}e{exponent}")
}

/// The corner of the panel (35 % of its width, 25 % of its height) that the fewest points
/// fall in: where the legend hides the least of the data.
fn emptiest_corner(panel: &LinePanel, (x0, x1): Range, (y0, y1): Range) -> SeriesLabelPosition {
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

    #[test]
    fn log_ticks_share_one_format() {
        let ticks: Vec<String> = [1.0e5, 1.0e4, 100.0, 2.5e3, 0.01, 0.0123456]
            .into_iter()
            .map(log_tick)
            .collect();
        assert_eq!(ticks, ["1e5", "1e4", "1e2", "2.5e3", "1e-2", "1.23e-2"]);
    }

    fn panel(points: Vec<(f64, f64)>, y_from: Option<f64>) -> LinePanel {
        let mut panel = LinePanel::over_time(String::new(), "", vec![("e".to_string(), points)]);
        panel.y_from = y_from;
        panel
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

    #[test]
    fn a_panel_without_finite_points_gets_a_unit_square() {
        let p = panel(vec![(f64::NAN, 1.0)], None);
        assert_eq!(bounds(&p), ((0.0, 1.0), (0.0, 1.0)));
    }
}
