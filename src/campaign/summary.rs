//! The campaign's outputs: the printed table, the CSV, and the JSON parts that shards write and
//! `merge` joins. Table and CSV hold only deterministic values, so the same campaign gives the
//! same files, however it was split and on however many threads.

use std::collections::{BTreeMap, BTreeSet};
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::config::amplitude_text;
use super::{CampaignError, CampaignPlan, RunMetrics, RunRow, Shard};
use crate::output::csv::{shortest3, write_rows, Shortest};
use crate::output::table::{Align, Column, TextTable};

/// Tells a part file from any other JSON, and its schema version.
pub const PART_FORMAT: &str = "auvpilot-campaign-part/1";

/// A shard's rows (or a whole campaign's, as shard 1/1), as written to `part-I-of-N.json` and
/// `runs.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CampaignPart {
    pub format: String,
    pub campaign: String,
    pub fingerprint: String,
    /// Runs in the whole campaign, not in this part.
    pub total_runs: usize,
    pub shard: Shard,
    /// The files the rows came from (absent in parts of older releases).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<PartSource>,
    pub rows: Vec<RunRow>,
    /// The campaign was stopped by a signal: `rows` are the runs that finished (absent when
    /// every run of the part ran).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub interrupted: Option<Interrupted>,
}

/// A campaign stopped by a signal before every run ran.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Interrupted {
    /// `SIGINT` or `SIGTERM`.
    pub by: String,
    pub finished_runs: usize,
    pub selected_runs: usize,
}

impl std::fmt::Display for Interrupted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "INTERRUPTED by {}: {} of {} runs finished; the others did not run",
            self.by, self.finished_runs, self.selected_runs
        )
    }
}

/// The scenario a part was run from, so that `merge` can say that a part is stale (run before
/// the scenario file changed) rather than only that fingerprints differ.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct PartSource {
    pub campaign_file: String,
    pub scenario_file: String,
    pub scenario_fingerprint: String,
    pub scenario_modified_unix_s: Option<u64>,
}

impl CampaignPart {
    pub fn new(plan: &CampaignPlan, shard: Shard, rows: Vec<RunRow>) -> Self {
        CampaignPart {
            format: PART_FORMAT.to_string(),
            campaign: plan.name.clone(),
            fingerprint: plan.fingerprint.clone(),
            total_runs: plan.runs.len(),
            shard,
            source: Some(PartSource {
                campaign_file: plan.source.display().to_string(),
                scenario_file: plan.scenario_path.display().to_string(),
                scenario_fingerprint: plan.scenario_fingerprint.clone(),
                scenario_modified_unix_s: plan.scenario_modified_unix_s,
            }),
            rows,
            interrupted: None,
        }
    }
}

/// Reads a part written by `auvpilot campaign --shard` (or a `runs.json`).
pub fn read_part(path: &Path) -> Result<CampaignPart, CampaignError> {
    let shown = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|error| CampaignError::Io {
        path: shown.clone(),
        error,
    })?;
    let part: CampaignPart = serde_json::from_str(&text).map_err(|error| CampaignError::Part {
        path: shown.clone(),
        message: format!("not a campaign part: {error}"),
    })?;
    if part.format != PART_FORMAT {
        return Err(CampaignError::Part {
            path: shown,
            message: format!("format = \"{}\": expected \"{PART_FORMAT}\"", part.format),
        });
    }
    Ok(part)
}

/// Joins the parts of one campaign into the whole: every shard exactly once, every run exactly
/// once, rows in run order.
pub fn merge_parts(parts: Vec<(PathBuf, CampaignPart)>) -> Result<CampaignPart, CampaignError> {
    let Some((first_path, first)) = parts.first() else {
        return Err(CampaignError::Merge("no parts given".to_string()));
    };
    let mut shards_seen: BTreeMap<usize, &PathBuf> = BTreeMap::new();
    for (path, part) in &parts {
        let fail = |message: String| CampaignError::Part {
            path: path.display().to_string(),
            message,
        };
        fits(part, first_path, first).map_err(fail)?;
        if let Some(other) = shards_seen.insert(part.shard.index, path) {
            return Err(fail(format!(
                "shard {} given twice (also {})",
                part.shard,
                other.display()
            )));
        }
        if let Some(row) = part.rows.iter().find(|row| !part.shard.contains(row.index)) {
            return Err(fail(format!(
                "run {} does not belong to shard {}",
                row.index, part.shard
            )));
        }
    }
    let count = first.shard.count;
    let missing_indices: Vec<usize> = (1..=count)
        .filter(|index| !shards_seen.contains_key(index))
        .collect();
    if !missing_indices.is_empty() {
        return Err(CampaignError::Merge(super::parts::missing_message(
            &first.campaign,
            count,
            &missing_indices,
        )));
    }
    let whole = CampaignPart {
        format: PART_FORMAT.to_string(),
        campaign: first.campaign.clone(),
        fingerprint: first.fingerprint.clone(),
        total_runs: first.total_runs,
        shard: Shard::ALL,
        source: first.source.clone(),
        rows: Vec::new(),
        interrupted: None,
    };
    let rows = all_rows(parts, whole.total_runs)?;
    Ok(CampaignPart { rows, ..whole })
}

/// `part` belongs to the campaign of `first` (read from `first_path`) and splits it the same
/// way.
fn fits(part: &CampaignPart, first_path: &Path, first: &CampaignPart) -> Result<(), String> {
    if part.fingerprint != first.fingerprint || part.campaign != first.campaign {
        return Err(super::parts::describe_mismatch(part, first_path, first));
    }
    if part.total_runs != first.total_runs || part.shard.count != first.shard.count {
        return Err(format!(
            "shard {} of a {}-run campaign does not fit shard {} of {} runs in {}",
            part.shard,
            part.total_runs,
            first.shard,
            first.total_runs,
            first_path.display()
        ));
    }
    Ok(())
}

/// The rows of all parts in run order: each of the `total_runs` runs exactly once.
fn all_rows(
    parts: Vec<(PathBuf, CampaignPart)>,
    total_runs: usize,
) -> Result<Vec<RunRow>, CampaignError> {
    let mut rows: Vec<RunRow> = parts.into_iter().flat_map(|(_, part)| part.rows).collect();
    rows.sort_by_key(|row| row.index);
    let indices: BTreeSet<usize> = rows.iter().map(|row| row.index).collect();
    if indices.len() != rows.len()
        || rows.len() != total_runs
        || indices.last() != total_runs.checked_sub(1).as_ref()
    {
        return Err(CampaignError::Merge(format!(
            "the parts hold {} rows ({} distinct) of a {total_runs}-run campaign",
            rows.len(),
            indices.len()
        )));
    }
    Ok(rows)
}

/// Four significant digits, fixed-point where that reads well, else scientific.
pub(super) fn compact(value: f64) -> String {
    if value == 0.0 {
        return "0".to_string();
    }
    if !value.is_finite() {
        return value.to_string();
    }
    let magnitude = value.abs().log10().floor() as i32;
    if (-3..=4).contains(&magnitude) {
        let decimals = (3 - magnitude).max(0) as usize;
        format!("{value:.decimals$}")
    } else {
        format!("{value:.3e}")
    }
}

/// The per-run table's columns: the case, then the metrics, then the status.
const RUN_COLUMNS: [Column; 23] = [
    ("run", Align::Right),
    ("controller", Align::Left),
    ("M_hat x", Align::Right),
    ("Vc m/s", Align::Right),
    ("Vc deg", Align::Right),
    ("dist", Align::Right),
    ("noise", Align::Right),
    ("loss", Align::Right),
    ("seed", Align::Right),
    ("max e_x", Align::Right),
    ("max e_y", Align::Right),
    ("max e_psi", Align::Right),
    ("mean e_x", Align::Right),
    ("mean e_y", Align::Right),
    ("mean e_psi", Align::Right),
    ("TV tau_x", Align::Right),
    ("TV tau_y", Align::Right),
    ("TV tau_n", Align::Right),
    ("max|tau_x|", Align::Right),
    ("max|tau_y|", Align::Right),
    ("max|tau_n|", Align::Right),
    ("sat %", Align::Right),
    ("status", Align::Left),
];

/// The worst-case table's columns.
const WORST_COLUMNS: [Column; 12] = [
    ("controller", Align::Left),
    ("runs", Align::Right),
    ("diverged", Align::Right),
    ("max e_x", Align::Right),
    ("max e_y", Align::Right),
    ("max e_psi", Align::Right),
    ("TV tau_x", Align::Right),
    ("TV tau_y", Align::Right),
    ("TV tau_n", Align::Right),
    ("max|tau_x|", Align::Right),
    ("max|tau_y|", Align::Right),
    ("max|tau_n|", Align::Right),
];

/// The per-axis metrics the tables show, in column order.
const METRIC_GROUPS: [fn(&RunMetrics) -> [f64; 3]; 4] = [
    |m| m.max_error,
    |m| m.mean_error,
    |m| m.tv_tau_per_s,
    |m| m.max_abs_tau,
];

/// The realistic loop's columns, after `sat %` (only when a run has the figures).
const LOOP_COLUMNS: [Column; 4] = [
    ("radial rms", Align::Right),
    ("heading max", Align::Right),
    ("refused %", Align::Right),
    ("thr TV/s", Align::Right),
];

/// The summary table: one row per run, then the worst case per controller, then the worst run
/// of each headline figure with its case, then why the runs that stopped early stopped.
pub fn render_table(campaign: &str, rows: &[RunRow]) -> String {
    let mut out = headline(campaign, rows);
    out.push_str(&runs_table(rows));
    out.push_str("\nworst case per controller over the runs that finished\n");
    out.push_str(&worst_case_table(rows));
    out.push_str(&worst_runs(rows));
    out.push_str(&stopped_early(rows));
    out
}

/// A headline figure of a run: its name, its unit, and where it sits in the metrics (`None`:
/// the run does not have it).
type Figure = (&'static str, &'static str, fn(&RunMetrics) -> Option<f64>);

/// The figures [`worst_runs`] names the worst run of.
const HEADLINE_FIGURES: [Figure; 7] = [
    ("max |e_x|", "m", |m| Some(m.max_error[0])),
    ("max |e_y|", "m", |m| Some(m.max_error[1])),
    ("max |e_psi|", "rad", |m| Some(m.max_error[2])),
    ("radial error rms", "m", |m| {
        m.realistic_loop.map(|l| l.radial_error_rms_m)
    }),
    ("heading error max", "rad", |m| {
        m.realistic_loop.map(|l| l.heading_error_max_rad)
    }),
    ("refused", "%", |m| {
        m.realistic_loop.map(|l| 100.0 * l.refused_fraction)
    }),
    ("thruster command TV", "/s", |m| {
        m.realistic_loop.map(|l| l.thruster_tv_per_s)
    }),
];

/// The run with the largest value of `pick` among those that finished (the first of equals).
pub fn worst_run(rows: &[RunRow], pick: fn(&RunMetrics) -> Option<f64>) -> Option<(&RunRow, f64)> {
    let mut worst: Option<(&RunRow, f64)> = None;
    for row in rows {
        let Some(value) = row.metrics.as_ref().and_then(pick) else {
            continue;
        };
        if worst.is_none_or(|(_, largest)| value > largest) {
            worst = Some((row, value));
        }
    }
    worst
}

/// `  radial error rms 0.3300 m: run 57 (case)`, one line per headline figure the runs have.
fn worst_runs(rows: &[RunRow]) -> String {
    let mut lines = String::new();
    for (name, unit, pick) in HEADLINE_FIGURES {
        if let Some((row, value)) = worst_run(rows, pick) {
            lines.push_str(&format!(
                "  {name} {} {unit}: run {} ({})\n",
                compact(value),
                row.index,
                row.case.label()
            ));
        }
    }
    if lines.is_empty() {
        return lines;
    }
    format!("\nworst run per figure over the runs that finished\n{lines}")
}

/// `campaign NAME: N runs, D diverged, F failed (units)`.
fn headline(campaign: &str, rows: &[RunRow]) -> String {
    let diverged = rows.iter().filter(|row| row.diverged).count();
    let failed = rows
        .iter()
        .filter(|row| row.error.is_some() && !row.diverged)
        .count();
    format!(
        "campaign {campaign}: {} runs, {diverged} diverged, {failed} failed (errors in m, m, rad after the metric start; TV in N/s, N/s, N m/s; tau in N, N, N m)\n",
        rows.len()
    )
}

/// The per-run table's columns: the plant's and the streams' after the seed when the campaign
/// varies them, the realistic loop's after `sat %` when a run has them.
fn run_columns(with_plant: bool, with_streams: bool, with_loop: bool) -> Vec<Column<'static>> {
    let (case, rest) = RUN_COLUMNS.split_at(9);
    let (metrics, status) = rest.split_at(rest.len() - 1);
    let mut columns = case.to_vec();
    if with_plant {
        columns.push(("plant", Align::Left));
    }
    if with_streams {
        columns.push(("streams", Align::Left));
    }
    columns.extend_from_slice(metrics);
    if with_loop {
        columns.extend_from_slice(&LOOP_COLUMNS);
    }
    columns.extend_from_slice(status);
    columns
}

/// One row per run: its case, its metrics (`-` for a run that stopped early), its status.
fn runs_table(rows: &[RunRow]) -> String {
    let with_plant = rows.iter().any(|row| row.case.plant.is_some());
    let with_streams = rows.iter().any(|row| row.case.streams.is_some());
    let with_loop = rows.iter().any(|row| {
        row.metrics
            .as_ref()
            .is_some_and(|m| m.realistic_loop.is_some())
    });
    let mut table = TextTable::new(&run_columns(with_plant, with_streams, with_loop));
    for row in rows {
        let mut cells = case_cells(row);
        if with_plant {
            cells.push(row.case.plant.as_ref().map_or("-".into(), |p| p.label()));
        }
        if with_streams {
            cells.push(row.case.streams.map_or("-".into(), |s| s.label()));
        }
        cells.extend(metric_cells(row, with_loop));
        cells.push(row.status().to_string());
        table.row(cells);
    }
    table.render("")
}

/// The metrics' cells of a row (`-` for a run that stopped early, or that has no loop figures).
fn metric_cells(row: &RunRow, with_loop: bool) -> Vec<String> {
    let loop_cells = if with_loop { LOOP_COLUMNS.len() } else { 0 };
    let Some(m) = &row.metrics else {
        return vec!["-".to_string(); 13 + loop_cells];
    };
    let mut cells = Vec::new();
    for pick in METRIC_GROUPS {
        cells.extend(pick(m).iter().map(|value| compact(*value)));
    }
    cells.push(format!("{:.2}", 100.0 * m.saturated_fraction));
    if with_loop {
        match &m.realistic_loop {
            Some(l) => cells.extend([
                compact(l.radial_error_rms_m),
                compact(l.heading_error_max_rad),
                format!("{:.2}", 100.0 * l.refused_fraction),
                compact(l.thruster_tv_per_s),
            ]),
            None => cells.extend(std::iter::repeat_n("-".to_string(), loop_cells)),
        }
    }
    cells
}

/// The case's cells of a row, up to the seed.
fn case_cells(row: &RunRow) -> Vec<String> {
    let c = &row.case;
    vec![
        row.index.to_string(),
        c.controller.name().to_string(),
        c.nominal_inertia_factor.to_string(),
        c.current_speed_m_s.to_string(),
        c.current_direction_deg.to_string(),
        amplitude_text(&c.disturbance_amplitude),
        c.noise_level
            .map_or_else(|| "base".to_string(), |level| level.to_string()),
        c.sample_loss_rate.to_string(),
        c.seed.to_string(),
    ]
}

/// Per controller, in the order the controllers first appear: its runs, how many diverged,
/// and the worst of each metric over its runs that finished (max |e|, TV of tau, max |tau|).
fn worst_case_table(rows: &[RunRow]) -> String {
    let mut controllers: Vec<&str> = Vec::new();
    for row in rows {
        if !controllers.contains(&row.case.controller.name()) {
            controllers.push(row.case.controller.name());
        }
    }
    let mut table = TextTable::new(&WORST_COLUMNS);
    for controller in controllers {
        let of: Vec<&RunRow> = rows
            .iter()
            .filter(|row| row.case.controller.name() == controller)
            .collect();
        let finished: Vec<&RunMetrics> = of.iter().filter_map(|row| row.metrics.as_ref()).collect();
        let mut cells = vec![
            controller.to_string(),
            of.len().to_string(),
            of.iter().filter(|row| row.diverged).count().to_string(),
        ];
        // The mean error is not a worst case: the table skips it.
        for pick in [METRIC_GROUPS[0], METRIC_GROUPS[2], METRIC_GROUPS[3]] {
            cells.extend((0..3).map(|axis| worst(&finished, pick, axis)));
        }
        table.row(cells);
    }
    table.render("")
}

/// The largest value of one metric's axis over `finished`, `-` when none finished.
fn worst(finished: &[&RunMetrics], pick: fn(&RunMetrics) -> [f64; 3], axis: usize) -> String {
    if finished.is_empty() {
        return "-".to_string();
    }
    compact(
        finished
            .iter()
            .map(|m| pick(m)[axis])
            .fold(f64::MIN, f64::max),
    )
}

/// `run I (case): error` for each run that stopped early.
fn stopped_early(rows: &[RunRow]) -> String {
    let stopped: Vec<&RunRow> = rows.iter().filter(|row| row.error.is_some()).collect();
    if stopped.is_empty() {
        return String::new();
    }
    let mut out = "\nruns that stopped early\n".to_string();
    for row in stopped {
        out.push_str(&format!(
            "run {} ({}): {}\n",
            row.index,
            row.case.label(),
            row.error.as_deref().unwrap_or_default()
        ));
    }
    out
}

/// One line of `summary.csv`: the field names are the header. Empty cells for the metrics of
/// a run that stopped early and for a noise level the campaign did not vary.
#[derive(Serialize, Default)]
struct SummaryCsvRow<'a> {
    index: usize,
    controller: &'a str,
    nominal_inertia_factor: Shortest,
    current_speed_m_s: Shortest,
    current_direction_deg: Shortest,
    disturbance_surge_n: Shortest,
    disturbance_sway_n: Shortest,
    disturbance_yaw_nm: Shortest,
    noise_level: Option<Shortest>,
    sample_loss_rate: Shortest,
    seed: u64,
    status: &'a str,
    diverged: bool,
    max_e_x_m: Option<Shortest>,
    max_e_y_m: Option<Shortest>,
    max_e_psi_rad: Option<Shortest>,
    mean_e_x_m: Option<Shortest>,
    mean_e_y_m: Option<Shortest>,
    mean_e_psi_rad: Option<Shortest>,
    tv_tau_x_n_per_s: Option<Shortest>,
    tv_tau_y_n_per_s: Option<Shortest>,
    tv_tau_n_nm_per_s: Option<Shortest>,
    max_abs_tau_x_n: Option<Shortest>,
    max_abs_tau_y_n: Option<Shortest>,
    max_abs_tau_n_nm: Option<Shortest>,
    saturated_fraction: Option<Shortest>,
    error: &'a str,
    // Appended after `error`, so that readers of the older columns by position still read
    // them: empty unless the campaign varies the plant or the streams, or the runs fly the
    // realistic loop.
    plant: Option<String>,
    attitude_hz: Option<Shortest>,
    local_position_hz: Option<Shortest>,
    stream_latency_s: Option<Shortest>,
    radial_error_rms_m: Option<Shortest>,
    heading_error_max_rad: Option<Shortest>,
    refused_fraction: Option<Shortest>,
    thruster_tv_per_s: Option<Shortest>,
}

impl<'a> From<&'a RunRow> for SummaryCsvRow<'a> {
    fn from(row: &'a RunRow) -> Self {
        let c = &row.case;
        let metric = |pick: fn(&RunMetrics) -> [f64; 3]| {
            let values = row.metrics.as_ref().map(|m| shortest3(pick(m)));
            [0, 1, 2].map(|axis| values.map(|v| v[axis]))
        };
        let [max_e_x_m, max_e_y_m, max_e_psi_rad] = metric(|m| m.max_error);
        let [mean_e_x_m, mean_e_y_m, mean_e_psi_rad] = metric(|m| m.mean_error);
        let [tv_tau_x_n_per_s, tv_tau_y_n_per_s, tv_tau_n_nm_per_s] = metric(|m| m.tv_tau_per_s);
        let [max_abs_tau_x_n, max_abs_tau_y_n, max_abs_tau_n_nm] = metric(|m| m.max_abs_tau);
        let [disturbance_surge_n, disturbance_sway_n, disturbance_yaw_nm] =
            shortest3(c.disturbance_amplitude);
        let realistic = row.metrics.as_ref().and_then(|m| m.realistic_loop);
        let figure =
            |pick: fn(&super::LoopMetrics) -> f64| realistic.as_ref().map(|l| Shortest(pick(l)));
        SummaryCsvRow {
            index: row.index,
            controller: c.controller.name(),
            nominal_inertia_factor: Shortest(c.nominal_inertia_factor),
            current_speed_m_s: Shortest(c.current_speed_m_s),
            current_direction_deg: Shortest(c.current_direction_deg),
            disturbance_surge_n,
            disturbance_sway_n,
            disturbance_yaw_nm,
            noise_level: c.noise_level.map(Shortest),
            sample_loss_rate: Shortest(c.sample_loss_rate),
            seed: c.seed,
            status: row.status(),
            diverged: row.diverged,
            max_e_x_m,
            max_e_y_m,
            max_e_psi_rad,
            mean_e_x_m,
            mean_e_y_m,
            mean_e_psi_rad,
            tv_tau_x_n_per_s,
            tv_tau_y_n_per_s,
            tv_tau_n_nm_per_s,
            max_abs_tau_x_n,
            max_abs_tau_y_n,
            max_abs_tau_n_nm,
            saturated_fraction: row.metrics.as_ref().map(|m| Shortest(m.saturated_fraction)),
            error: row.error.as_deref().unwrap_or_default(),
            plant: c.plant.as_ref().map(|plant| plant.label()),
            attitude_hz: c.streams.map(|s| Shortest(s.attitude_hz)),
            local_position_hz: c.streams.map(|s| Shortest(s.local_position_hz)),
            stream_latency_s: c.streams.map(|s| Shortest(s.latency_s)),
            radial_error_rms_m: figure(|l| l.radial_error_rms_m),
            heading_error_max_rad: figure(|l| l.heading_error_max_rad),
            refused_fraction: figure(|l| l.refused_fraction),
            thruster_tv_per_s: figure(|l| l.thruster_tv_per_s),
        }
    }
}

/// The CSV of the table; floats in full (shortest round-trip) precision.
pub fn write_csv(out: &mut impl Write, rows: &[RunRow]) -> std::io::Result<()> {
    write_rows(out, rows.iter().map(SummaryCsvRow::from))
}

#[cfg(test)]
mod tests {
    use super::super::{RunCase, RunMetrics};
    use super::*;

    fn row(index: usize, diverged: bool) -> RunRow {
        RunRow {
            index,
            case: RunCase {
                controller: auvpilot_core::control::ControllerKind::Dlasmc,
                nominal_inertia_factor: 1.3,
                current_speed_m_s: 0.5,
                current_direction_deg: 0.0,
                disturbance_amplitude: [150.0; 3],
                noise_level: None,
                sample_loss_rate: 0.0,
                seed: 1,
                plant: None,
                streams: None,
            },
            diverged,
            error: diverged
                .then(|| "controller diverged at t = 5.690 s on the x axis, k".to_string()),
            metrics: (!diverged).then_some(RunMetrics {
                mean_error: [0.1; 3],
                max_error: [0.2; 3],
                tv_tau_per_s: [5.0; 3],
                max_abs_tau: [300.0; 3],
                saturated_fraction: 0.0,
                realistic_loop: None,
            }),
            wall_time_s: 0.1,
        }
    }

    #[test]
    fn csv_columns_line_up_and_errors_are_quoted() {
        let mut out = Vec::new();
        write_csv(&mut out, &[row(0, false), row(1, true)]).unwrap();
        let text = String::from_utf8(out).unwrap();
        let columns = 35;
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[1].split(',').count(), columns);
        assert!(
            lines[2].ends_with("\"controller diverged at t = 5.690 s on the x axis, k\",,,,,,,,")
        );
        // The quoted comma makes one more split.
        assert_eq!(lines[2].split(',').count(), columns + 1);
    }

    #[test]
    fn compact_keeps_four_digits() {
        assert_eq!(compact(0.1117), "0.1117");
        assert_eq!(compact(2212.34), "2212");
        assert_eq!(compact(4.0e-4), "4.000e-4");
        assert_eq!(compact(0.0245), "0.02450");
    }

    #[test]
    fn table_marks_diverged_runs() {
        let table = render_table("t", &[row(0, false), row(1, true)]);
        assert!(table.contains("1 diverged"), "{table}");
        assert!(table.contains("run 1 ("), "{table}");
    }
}
