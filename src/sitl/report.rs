//! The run report (`report.json`, stable schema) and the trace (`trace.csv`).

use serde::{Deserialize, Serialize};

use auvpilot_core::control::ControllerKind;

use super::metrics::{Metrics, Summary};
use super::paper::PaperColumn;
use crate::config::LoadedScenario;
use crate::output::csv::{shortest3, write_rows, Shortest};
use crate::output::table::{Align, TextTable};

/// `report.json`. Fields listed in the README are stable; tools read them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Report {
    pub scenario: String,
    pub controller: String,
    pub vehicle: String,
    /// The vehicle the plant flew, when it was not `vehicle` (`[plant]` in the scenario).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plant_vehicle: Option<String>,
    pub transport: String,
    pub dt_s: f64,
    pub duration_s: f64,
    pub metric_start_s: f64,
    pub steps: u64,
    pub metrics: Metrics,
    /// Steps the metrics are over (0: the run ended before `metric_start_s`).
    #[serde(default)]
    pub metric_samples: u64,
    pub chattering_tv_per_s: [f64; 3],
    /// rms of each wrench component above 1 Hz over its rms below 1 Hz.
    pub chattering_hf_ratio: [f64; 3],
    pub quiet_window: QuietWindow,
    pub max_abs_tau: [f64; 3],
    pub saturated_fraction: f64,
    pub wall_time_s: f64,
    pub realtime_factor: f64,
    /// The realistic loop's figures (absent for the ideal loop).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub realistic_loop: Option<super::realistic::LoopFigures>,
    /// Whether the scenario marks itself as the paper's (`run.compare_with_paper`): only
    /// then are the paper's Table 1 values shown next to ours.
    #[serde(default)]
    pub compare_with_paper: bool,
    /// Present when the run was stopped before its end (e.g. `sitl --realtime` by SIGTERM).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cut_short: Option<CutShort>,
    /// A ground station started a mission during the run (`sitl --realtime --gcs-listen`):
    /// the errors are against what was flown, the paper's values not beside them.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub mission_from_ground: bool,
}

/// A run stopped early: what stopped it, and how far it got (state time).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CutShort {
    pub by: String,
    pub flown_s: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct QuietWindow {
    pub start_s: f64,
    pub end_s: f64,
    pub mean_tau: [f64; 3],
    pub mean_k: [f64; 3],
    /// Steps the means are over (0: the run ended before the window).
    #[serde(default)]
    pub samples: u64,
}

/// How a run's simulator and autopilot talked (the report's `transport`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, strum::IntoStaticStr)]
#[strum(serialize_all = "kebab-case")]
pub enum RunTransport {
    /// In-process structs.
    Inproc,
    /// MAVLink over loopback UDP, in lockstep.
    Udp,
    /// MAVLink over loopback UDP, the plant on the wall clock.
    UdpRealtime,
}

/// The header fields of a report, known before the run.
pub struct ReportHeader<'a> {
    pub scenario: &'a str,
    pub controller: &'a str,
    pub vehicle: &'a str,
    pub plant_vehicle: Option<String>,
    pub transport: RunTransport,
    pub dt_s: f64,
    pub duration_s: f64,
    pub metric_start_s: f64,
    pub quiet_window_s: [f64; 2],
    pub compare_with_paper: bool,
}

impl<'a> ReportHeader<'a> {
    /// The header of a run of `loaded` over `transport`.
    pub fn of(loaded: &'a LoadedScenario, transport: RunTransport) -> Self {
        let scenario = &loaded.scenario;
        ReportHeader {
            scenario: &scenario.name,
            controller: scenario.autopilot.controller.kind.name(),
            vehicle: &loaded.vehicle.name,
            plant_vehicle: loaded.plant_label(),
            transport,
            dt_s: scenario.plant.dt_s,
            duration_s: scenario.run.duration_s,
            metric_start_s: scenario.run.metric_start_s,
            quiet_window_s: scenario.run.quiet_window_s,
            compare_with_paper: scenario.run.compare_with_paper,
        }
    }
}

impl Report {
    pub fn new(header: &ReportHeader, summary: &Summary, steps: u64, wall_time_s: f64) -> Self {
        Report {
            scenario: header.scenario.to_string(),
            controller: header.controller.to_string(),
            vehicle: header.vehicle.to_string(),
            plant_vehicle: header.plant_vehicle.clone(),
            transport: <&str>::from(header.transport).to_string(),
            dt_s: header.dt_s,
            duration_s: header.duration_s,
            metric_start_s: header.metric_start_s,
            steps,
            metrics: summary.metrics,
            chattering_tv_per_s: summary.chattering_tv_per_s,
            chattering_hf_ratio: summary.chattering_hf_ratio,
            quiet_window: QuietWindow {
                start_s: header.quiet_window_s[0],
                end_s: header.quiet_window_s[1],
                mean_tau: summary.quiet_mean_wrench,
                mean_k: summary.quiet_mean_gain,
                samples: summary.quiet_samples,
            },
            max_abs_tau: summary.max_abs_wrench,
            saturated_fraction: summary.saturated_fraction,
            wall_time_s,
            realtime_factor: if wall_time_s > 0.0 {
                header.duration_s / wall_time_s
            } else {
                f64::INFINITY
            },
            realistic_loop: None,
            compare_with_paper: header.compare_with_paper,
            cut_short: None,
            mission_from_ground: false,
            metric_samples: summary.metric_samples,
        }
    }

    /// Marks the report as that of a run whose mission came from a ground station: the errors
    /// are against the reference the vehicle flew (that mission, and HOLD where it held), so
    /// the paper's values are not beside them.
    pub fn flown_from_ground(mut self) -> Self {
        self.compare_with_paper = false;
        self.mission_from_ground = true;
        self
    }

    /// Marks the report as that of a run stopped by `by` after `flown_s` of state time (the
    /// steps and the real-time factor then count what was flown, not what was planned).
    pub fn cut_short(mut self, by: &str, flown_s: f64) -> Self {
        if self.wall_time_s > 0.0 {
            self.realtime_factor = flown_s / self.wall_time_s;
        }
        if self.dt_s > 0.0 {
            let flown_steps = (flown_s / self.dt_s).round() as u64;
            self.steps = self.steps.min(flown_steps);
        }
        self.cut_short = Some(CutShort {
            by: by.to_string(),
            flown_s,
        });
        self
    }

    /// The human-readable report: Table 1 (next to the paper's, for the paper's scenario),
    /// chattering, quiet window, timing.
    pub fn render(&self) -> String {
        let mut out = String::new();
        // The plant's vehicle only when it is another: every other report reads as before.
        let plant = self
            .plant_vehicle
            .as_ref()
            .map_or(String::new(), |plant| format!(" | plant {plant}"));
        out.push_str(&format!(
            "scenario {} | controller {} | vehicle {}{plant} | transport {} | dt {} s | {} s\n",
            self.scenario,
            self.controller,
            self.vehicle,
            self.transport,
            self.dt_s,
            self.duration_s
        ));
        if self.mission_from_ground {
            out.push_str(
                "Mission from the ground: the errors are against the reference flown (the \
                 uploaded mission, and HOLD where it held), not the scenario's\n",
            );
        }
        if let Some(cut) = &self.cut_short {
            out.push_str(&format!(
                "CUT SHORT by {} after {:.1} s of {} s: the figures below are of the flight so far\n",
                cut.by, cut.flown_s, self.duration_s
            ));
        }
        if self.metric_samples == 0 {
            out.push_str(&format!(
                "Tracking errors after {} s: none (the run ended before {} s)\n",
                self.metric_start_s, self.metric_start_s
            ));
        } else {
            self.render_table(&mut out);
        }
        let [tx, ty, tn] = self.chattering_tv_per_s;
        let [hx, hy, hn] = self.chattering_hf_ratio;
        out.push_str(&format!(
            "Chattering: TV of tau {tx:.1} N/s, {ty:.1} N/s, {tn:.1} N m/s; rms >1 Hz / <1 Hz {hx:.3}, {hy:.3}, {hn:.3}\n"
        ));
        let q = &self.quiet_window;
        if q.samples == 0 {
            out.push_str(&format!(
                "Quiet window {}-{} s: not reached (the run ended first)\n",
                q.start_s, q.end_s
            ));
        } else {
            out.push_str(&format!(
                "Quiet window {}-{} s: mean tau [{:.3}, {:.3}, {:.3}], mean k [{:.3}, {:.3}, {:.3}]\n",
                q.start_s,
                q.end_s,
                q.mean_tau[0],
                q.mean_tau[1],
                q.mean_tau[2],
                q.mean_k[0],
                q.mean_k[1],
                q.mean_k[2]
            ));
        }
        out.push_str(&format!(
            "Peak |tau| [{:.1}, {:.1}, {:.1}]; thrusters saturated in {:.2}% of steps\n",
            self.max_abs_tau[0],
            self.max_abs_tau[1],
            self.max_abs_tau[2],
            100.0 * self.saturated_fraction
        ));
        if let Some(figures) = &self.realistic_loop {
            out.push_str(&figures.render());
        }
        out.push_str(&format!(
            "Wall time {:.4} s for {} steps: {:.0}x real time\n",
            self.wall_time_s, self.steps, self.realtime_factor
        ));
        out
    }
}

impl Report {
    /// Table 1: ours, with the paper's in brackets when the scenario is the paper's (its
    /// FFTC's figures beside `fftc`, its proposed controller's beside every other law).
    fn render_table(&self, out: &mut String) {
        let paper = self.compare_with_paper;
        let column = PaperColumn::beside(&self.controller);
        let bracketed = if !paper {
            String::new()
        } else if column.ours == ControllerKind::Fftc {
            "; in brackets the paper's figures for its own FFTC, not reproduced here".to_string()
        } else {
            "; paper's proposed controller in brackets".to_string()
        };
        out.push_str(&format!(
            "Tracking errors after {} s (Table 1 semantics{bracketed})\n",
            self.metric_start_s,
        ));
        let cell = |ours: f64, theirs: &str| {
            if paper {
                format!("{ours:.4} [{theirs}]")
            } else {
                format!("{ours:.4}")
            }
        };
        let mut table = TextTable::new(&[
            ("axis", Align::Left),
            ("norm", Align::Right),
            ("mean |e|", Align::Right),
            ("max |e|", Align::Right),
            ("sigma_max", Align::Right),
        ]);
        let m = &self.metrics;
        for (name, axis, [norm, mean, max]) in [
            ("x (m)", &m.x, column.axes[0]),
            ("y (m)", &m.y, column.axes[1]),
            ("psi (rad)", &m.psi, column.axes[2]),
        ] {
            table.row([
                name.to_string(),
                cell(axis.norm, norm),
                cell(axis.mean, mean),
                cell(axis.max, max),
            ]);
        }
        table.row([
            "combined".to_string(),
            cell(m.combined.norm, column.combined[0]),
            cell(m.combined.mean, column.combined[1]),
            String::new(),
            format!("{:.4}", m.combined.sigma_max),
        ]);
        out.push_str(&table.render("  "));
    }
}

/// One decimated row of `trace.csv`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TraceRow {
    pub time_s: f64,
    pub eta: [f64; 3],
    pub eta_reference: [f64; 3],
    pub error: [f64; 3],
    pub nu: [f64; 3],
    pub tau: [f64; 3],
    pub sliding_surface: [f64; 3],
    pub gain: [f64; 3],
    /// `|d|` of eq. (23), the lumped uncertainty the gain must dominate.
    pub lumped_disturbance: [f64; 3],
    pub saturated: bool,
}

/// One line of `trace.csv`: the field names are the header.
#[derive(Serialize, Default)]
struct TraceCsvRow {
    t_s: Shortest,
    x_m: Shortest,
    y_m: Shortest,
    psi_rad: Shortest,
    x_d_m: Shortest,
    y_d_m: Shortest,
    psi_d_rad: Shortest,
    e_x_m: Shortest,
    e_y_m: Shortest,
    e_psi_rad: Shortest,
    u_m_s: Shortest,
    v_m_s: Shortest,
    r_rad_s: Shortest,
    tau_x_n: Shortest,
    tau_y_n: Shortest,
    tau_n_nm: Shortest,
    s_x: Shortest,
    s_y: Shortest,
    s_psi: Shortest,
    k_x: Shortest,
    k_y: Shortest,
    k_psi: Shortest,
    d_x: Shortest,
    d_y: Shortest,
    d_psi: Shortest,
    /// 1 when the thrusters saturated, else 0.
    saturated: u8,
}

impl From<&TraceRow> for TraceCsvRow {
    fn from(row: &TraceRow) -> Self {
        let [x_m, y_m, psi_rad] = shortest3(row.eta);
        let [x_d_m, y_d_m, psi_d_rad] = shortest3(row.eta_reference);
        let [e_x_m, e_y_m, e_psi_rad] = shortest3(row.error);
        let [u_m_s, v_m_s, r_rad_s] = shortest3(row.nu);
        let [tau_x_n, tau_y_n, tau_n_nm] = shortest3(row.tau);
        let [s_x, s_y, s_psi] = shortest3(row.sliding_surface);
        let [k_x, k_y, k_psi] = shortest3(row.gain);
        let [d_x, d_y, d_psi] = shortest3(row.lumped_disturbance);
        TraceCsvRow {
            t_s: Shortest(row.time_s),
            x_m,
            y_m,
            psi_rad,
            x_d_m,
            y_d_m,
            psi_d_rad,
            e_x_m,
            e_y_m,
            e_psi_rad,
            u_m_s,
            v_m_s,
            r_rad_s,
            tau_x_n,
            tau_y_n,
            tau_n_nm,
            s_x,
            s_y,
            s_psi,
            k_x,
            k_y,
            k_psi,
            d_x,
            d_y,
            d_psi,
            saturated: u8::from(row.saturated),
        }
    }
}

/// Writes `trace.csv`.
pub fn write_trace(path: &std::path::Path, rows: &[TraceRow]) -> std::io::Result<()> {
    let file = std::io::BufWriter::new(std::fs::File::create(path)?);
    write_rows(file, rows.iter().map(TraceCsvRow::from))
}

#[cfg(test)]
mod tests {
    use super::RunTransport;

    #[test]
    fn transports_keep_their_report_names() {
        let names = [
            RunTransport::Inproc,
            RunTransport::Udp,
            RunTransport::UdpRealtime,
        ]
        .map(<&str>::from);
        assert_eq!(names, ["inproc", "udp", "udp-realtime"]);
    }
}
