//! The paper's Table 1 as the paper prints it: its figures for its own implementation of its
//! proposed law (DL-ASMC) and of its comparator (FFTC, its reference [25]). They are the
//! paper's numbers, shown beside ours for the paper's scenario only; none is computed here, and
//! our `fftc` (a member of the FFTC class, the paper giving no equations or gains) does not
//! claim to reproduce its column.

use auvpilot_core::control::ControllerKind;

use super::report::Report;
use crate::output::table::{Align, TextTable};

/// One law's column of Table 1, after 30 s, digits as the paper prints them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PaperColumn {
    /// The paper's name for the law.
    pub law: &'static str,
    /// Our law of the same class: the one the column stands beside.
    pub ours: ControllerKind,
    /// (norm, mean |e|, max |e|) for x (m), y (m), psi (rad).
    pub axes: [[&'static str; 3]; 3],
    /// The combined error's (norm, mean).
    pub combined: [&'static str; 2],
}

/// Table 1, the proposed controller.
pub const PAPER_DLASMC: PaperColumn = PaperColumn {
    law: "DL-ASMC",
    ours: ControllerKind::Dlasmc,
    axes: [
        ["34.8379", "0.0377", "0.1198"],
        ["36.0943", "0.0447", "0.1101"],
        ["47.2898", "0.0336", "0.1546"],
    ],
    combined: ["52.4064", "0.0387"],
};

/// Table 1, the comparator FFTC, as the paper's own implementation flew it.
pub const PAPER_FFTC: PaperColumn = PaperColumn {
    law: "FFTC",
    ours: ControllerKind::Fftc,
    axes: [
        ["507.87", "0.601", "1.039"],
        ["559.41", "0.688", "1.000"],
        ["32.57", "0.0230", "0.103"],
    ],
    combined: ["756.26", "0.4372"],
};

pub const PAPER_COLUMNS: [PaperColumn; 2] = [PAPER_DLASMC, PAPER_FFTC];

/// A figure as printed, as a number (every one of the constants above parses).
fn value(printed: &str) -> f64 {
    printed.parse().unwrap_or(f64::NAN)
}

impl PaperColumn {
    /// The column a single run's report shows in brackets: the paper's FFTC beside `fftc`,
    /// its proposed law beside every other (as it always has).
    pub fn beside(controller: &str) -> &'static PaperColumn {
        PAPER_COLUMNS
            .iter()
            .find(|column| column.ours.name() == controller)
            .unwrap_or(&PAPER_DLASMC)
    }

    /// `{"law", "beside", "source", "x": {"norm","mean","max"}, "y", "psi",
    /// "combined": {"norm","mean"}}`.
    pub fn to_json(&self) -> serde_json::Value {
        let axis = |[norm, mean, max]: [&str; 3]| serde_json::json!({"norm": value(norm), "mean": value(mean), "max": value(max)});
        serde_json::json!({
            "law": self.law,
            "beside": self.ours.name(),
            "source": "the paper's Table 1: its figures for its own implementation, not a run of ours",
            "x": axis(self.axes[0]),
            "y": axis(self.axes[1]),
            "psi": axis(self.axes[2]),
            "combined": {"norm": value(self.combined[0]), "mean": value(self.combined[1])},
        })
    }

    fn row(&self) -> Vec<String> {
        let mut cells = vec![format!("[paper] {}", self.law)];
        cells.extend(self.axes.iter().map(|axis| axis.join(" / ")));
        cells.push(self.combined.join(" / "));
        cells
    }
}

fn our_row(report: &Report) -> Vec<String> {
    let m = &report.metrics;
    let mut cells = vec![report.controller.clone()];
    for axis in [&m.x, &m.y, &m.psi] {
        cells.push(format!(
            "{:.4} / {:.4} / {:.4}",
            axis.norm, axis.mean, axis.max
        ));
    }
    cells.push(format!("{:.4} / {:.4}", m.combined.norm, m.combined.mean));
    cells
}

/// `sitl --compare` on the paper's scenario: every law's Table 1 figures, each paper column
/// in the row under the law of its class, labelled as the paper's.
pub fn render_beside_ours(reports: &[Report]) -> String {
    let Some(first) = reports.first() else {
        return String::new();
    };
    let mut table = TextTable::new(&[
        ("controller", Align::Left),
        ("x (m)", Align::Right),
        ("y (m)", Align::Right),
        ("psi (rad)", Align::Right),
        ("combined", Align::Right),
    ]);
    for report in reports {
        table.row(our_row(report));
        if let Some(column) = PAPER_COLUMNS
            .iter()
            .find(|column| column.ours.name() == report.controller)
        {
            table.row(column.row());
        }
    }
    format!(
        "\nTable 1 after {} s, norm / mean |e| / max |e| (combined: norm / mean). The [paper] rows are \
         the paper's figures for its own implementations, not runs of ours; ours do not reproduce \
         them (the paper gives no FFTC equations or gains)\n{}",
        first.metric_start_s,
        table.render("  ")
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_printed_figure_parses_and_json_carries_the_papers_digits() {
        for column in PAPER_COLUMNS {
            let printed = column.axes.iter().flatten().chain(&column.combined);
            assert!(printed.clone().all(|text| value(text).is_finite()));
        }
        let fftc = PAPER_FFTC.to_json();
        assert_eq!(fftc["law"], "FFTC");
        assert_eq!(fftc["beside"], "fftc");
        assert_eq!(fftc["x"]["norm"], 507.87);
        assert_eq!(fftc["y"]["max"], 1.0);
        assert_eq!(fftc["psi"]["mean"], 0.023);
        assert_eq!(fftc["combined"]["mean"], 0.4372);
        assert_eq!(PaperColumn::beside("fftc").law, "FFTC");
        assert_eq!(PaperColumn::beside("pid").law, "DL-ASMC");
    }
}
