//! The binary and the test suite are built with one feature set: every crate of `cargo build
//! --release` is built with the same features when `cargo nextest run --release` builds the
//! tests (which add the dev-dependencies), so the test build reuses the main job's artifacts.
//! The unifying entries are in Cargo.toml's `[dependencies]` ("workspace hack").

use std::collections::BTreeSet;
use std::process::Command;

/// `(crate and version, features)` of every crate `cargo tree` resolves, with `extra` args.
fn resolved(extra: &[&str]) -> BTreeSet<String> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".to_string());
    let output = Command::new(cargo)
        .args([
            "tree",
            "--workspace",
            "--locked",
            "--offline",
            "--prefix",
            "none",
        ])
        .args(["-f", "{p} [{f}]"])
        .args(extra)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("cargo tree runs");
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    String::from_utf8(output.stdout)
        .expect("UTF-8")
        .lines()
        .map(|line| line.trim_end_matches(" (*)").to_string())
        .collect()
}

#[test]
fn the_tests_build_every_crate_of_the_binary_with_the_binary_s_features() {
    let binary = resolved(&["-e", "no-dev"]);
    let tests = resolved(&[]);
    assert!(
        binary.iter().any(|line| line.starts_with("serde v1")),
        "{binary:?}"
    );
    let rebuilt: Vec<&String> = binary.difference(&tests).collect();
    assert!(
        rebuilt.is_empty(),
        "built with other features for the tests (add the features to Cargo.toml's \
         [dependencies]):\n{}",
        rebuilt
            .iter()
            .map(|line| line.as_str())
            .collect::<Vec<_>>()
            .join("\n")
    );
}
