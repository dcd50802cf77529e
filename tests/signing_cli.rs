//! Signing and flight-log options as a user meets them: keygen, a signed vehicle link that
//! flies bit-identically, and bad key files named.

mod common;

use common::{auvpilot, paper_text, root};

fn keygen(path: &std::path::Path) {
    let output = auvpilot().arg("keygen").arg(path).output().unwrap();
    assert!(output.status.success(), "{output:?}");
}

fn metrics(output: &std::process::Output) -> serde_json::Value {
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{stderr}");
    let report: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    report["metrics"].clone()
}

#[test]
fn signed_vehicle_link_flies_bit_identically_over_udp() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = dir.path().join("short.toml");
    std::fs::write(
        &scenario,
        paper_text()
            .replace("duration_s = 600.0", "duration_s = 20.0")
            .replace("metric_start_s = 30.0", "metric_start_s = 5.0")
            .replace(
                "quiet_window_s = [100.0, 200.0]",
                "quiet_window_s = [10.0, 20.0]",
            ),
    )
    .unwrap();
    let key = dir.path().join("vehicle.key");
    keygen(&key);
    let run = |extra: &[&str]| {
        auvpilot()
            .arg("sitl")
            .arg(&scenario)
            .arg("--json")
            .args(extra)
            .output()
            .unwrap()
    };
    let inproc = run(&[]);
    let signed = run(&[
        "--transport",
        "udp",
        "--vehicle-signing-key-file",
        key.to_str().unwrap(),
    ]);
    assert_eq!(metrics(&inproc), metrics(&signed));
    let stderr = String::from_utf8_lossy(&signed.stderr);
    assert!(stderr.contains("20000 control steps"), "{stderr}");
    assert!(
        stderr.contains(" garbled=0"),
        "signed frames refused: {stderr}"
    );

    let refused = run(&["--vehicle-signing-key-file", key.to_str().unwrap()]);
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stderr).contains("--transport udp"));
}

#[test]
fn bad_key_files_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.key");
    std::fs::write(&bad, "0123\n").unwrap();
    let output = auvpilot()
        .args([
            "sitl",
            "missions/paper_circle.toml",
            "--realtime",
            "--gcs-listen",
        ])
        .arg("127.0.0.1:0")
        .arg("--signing-key-file")
        .arg(&bad)
        .current_dir(root())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success());
    assert!(
        stderr.contains("bad.key") && stderr.contains("64 hex digits"),
        "{stderr}"
    );

    // In the service config the key path is relative to the config file.
    let config = dir.path().join("serve.toml");
    std::fs::write(
        &config,
        format!(
            "scenario = {:?}\n[gcs]\nlisten = \"127.0.0.1:0\"\n[gcs.signing]\nkey_file = \"missing.key\"\n",
            root().join("missions/paper_circle.toml").display().to_string()
        ),
    )
    .unwrap();
    let output = auvpilot()
        .args(["serve", "--config"])
        .arg(&config)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success());
    let expected = dir.path().join("missing.key");
    assert!(stderr.contains(&expected.display().to_string()), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
}
