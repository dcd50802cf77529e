//! The stress-case table of docs/controller.md, held: each case is run as
//! missions/campaign_robustness.toml runs it (the paper's circle, the join at 20 s, no noise, no
//! sample loss) for `dlasmc` and `ci-dlasmc`, and every max |e| the table prints must be the
//! measured one to its last printed digit (within 0.001).

mod common;

use common::{auvpilot, root};

/// The table's rows: (case, [dlasmc x, y, psi], [ci-dlasmc x, y, psi]).
fn documented() -> Vec<(String, [f64; 3], [f64; 3])> {
    let text = std::fs::read_to_string(root().join("docs/controller.md")).unwrap();
    let start = text
        .find("The stress cases of `missions/campaign_robustness.toml`")
        .expect("docs/controller.md: the stress-case table");
    let triple = |cell: &str| -> [f64; 3] {
        let values: Vec<f64> = cell.split('/').map(|v| v.trim().parse().unwrap()).collect();
        values.try_into().unwrap_or_else(|v| panic!("{v:?}"))
    };
    text[start..]
        .lines()
        .skip_while(|line| !line.starts_with("| case"))
        .skip(2)
        .take_while(|line| line.starts_with('|'))
        .map(|line| {
            let cells: Vec<&str> = line.trim_matches('|').split('|').map(str::trim).collect();
            (cells[0].to_string(), triple(cells[1]), triple(cells[2]))
        })
        .collect()
}

/// Max |e| per axis of `dlasmc` and `ci-dlasmc` under `variations` (campaign TOML lines).
fn measured(variations: &str) -> ([f64; 3], [f64; 3]) {
    let dir = tempfile::tempdir().unwrap();
    let scenario = root().join("missions/paper_circle.toml");
    let campaign = dir.path().join("stress.toml");
    std::fs::write(
        &campaign,
        format!(
            "name = \"stress\"\nscenario = {:?}\nset = [\"guidance.join_time_s=20\"]\n\
             [variations]\ncontroller = [\"dlasmc\", \"ci-dlasmc\"]\n{variations}\n",
            scenario.display().to_string()
        ),
    )
    .unwrap();
    let out = dir.path().join("out");
    let output = auvpilot()
        .arg("campaign")
        .arg(&campaign)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    common::assert_success(&output);
    let runs: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("runs.json")).unwrap()).unwrap();
    let max_error = |controller: &str| -> [f64; 3] {
        let row = runs["rows"]
            .as_array()
            .unwrap()
            .iter()
            .find(|row| row["case"]["controller"] == controller)
            .unwrap_or_else(|| panic!("no {controller} run: {runs}"));
        let values: Vec<f64> = row["metrics"]["max_error"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        values.try_into().unwrap()
    };
    (max_error("dlasmc"), max_error("ci-dlasmc"))
}

#[test]
fn the_stress_case_table_of_docs_controller_md_is_what_the_runs_give() {
    let rows = documented();
    assert_eq!(rows.len(), 2, "{rows:?}");
    for (case, dlasmc, ci_dlasmc) in rows {
        let variations = if case.starts_with("controller inertia 1.3 M, 0.5 m/s current north") {
            "nominal_inertia_factor = [1.3]\ncurrent_speed_m_s = [0.5]\ncurrent_direction_deg = [0.0]"
        } else if case.starts_with("disturbance tripled") {
            "disturbance_amplitude = [450.0]"
        } else {
            panic!("an unknown stress case in docs/controller.md: {case}");
        };
        let (got_dlasmc, got_ci) = measured(variations);
        for (law, documented, got) in [
            ("dlasmc", dlasmc, got_dlasmc),
            ("ci-dlasmc", ci_dlasmc, got_ci),
        ] {
            eprintln!("{case}, {law}: documented {documented:?}, measured {got:?}");
            for axis in 0..3 {
                assert!(
                    (documented[axis] - got[axis]).abs() <= 0.001,
                    "{case}, {law}, axis {axis}: docs/controller.md says {}, the run gives {:.4}",
                    documented[axis],
                    got[axis]
                );
            }
        }
    }
}
