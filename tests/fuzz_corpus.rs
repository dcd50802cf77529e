//! Replays the fuzz seed corpus (`fuzz/corpus/TARGET/`) and every input that once crashed a
//! target (`fuzz/regressions/TARGET/`) through the fuzz targets, uninstrumented: a fixed,
//! quick check in the ordinary suite. The coverage-guided runs are `fuzz/run.sh`.

use std::path::{Path, PathBuf};

use auvpilot::fuzzing::{run, seeds, TARGETS};

/// The files in `dir`, sorted; `dir` must exist.
fn files(dir: &Path) -> Vec<PathBuf> {
    let entries =
        std::fs::read_dir(dir).unwrap_or_else(|error| panic!("{}: {error}", dir.display()));
    let mut files: Vec<PathBuf> = entries
        .filter_map(|entry| entry.ok().map(|e| e.path()))
        .filter(|path| path.is_file())
        .collect();
    files.sort();
    files
}

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fuzz")
}

/// The regression inputs of `target`: fuzz/regressions/ must exist (it holds a README); a
/// target without a directory there has had no crash yet.
fn regressions(target: &str) -> Vec<PathBuf> {
    let dir = root().join("regressions");
    assert!(
        dir.join("README.md").is_file(),
        "{} is missing: the regression inputs would silently not be replayed",
        dir.display()
    );
    let target_dir = dir.join(target);
    if target_dir.exists() {
        files(&target_dir)
    } else {
        Vec::new()
    }
}

#[test]
fn the_regressions_directory_holds_only_targets() {
    let dir = root().join("regressions");
    let entries =
        std::fs::read_dir(&dir).unwrap_or_else(|error| panic!("{}: {error}", dir.display()));
    for entry in entries {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_string_lossy().to_string();
        let known = if path.is_dir() {
            TARGETS.contains(&name.as_str())
        } else {
            name == "README.md"
        };
        assert!(known, "{}: not a fuzz target's directory", path.display());
    }
}

#[test]
fn corpus_and_regressions_replay_cleanly() {
    for target in TARGETS {
        let corpus = files(&root().join("corpus").join(target));
        assert!(!corpus.is_empty(), "fuzz/corpus/{target} is empty");
        let regressions = regressions(target);
        eprintln!(
            "{target}: {} corpus inputs, {} regressions",
            corpus.len(),
            regressions.len()
        );
        for path in corpus.iter().chain(regressions.iter()) {
            let data = std::fs::read(path).unwrap();
            assert!(run(target, &data), "unknown target {target}");
        }
    }
}

#[test]
fn the_committed_seeds_are_the_generated_ones() {
    for (target, name, bytes) in seeds() {
        let path = root().join("corpus").join(target).join(&name);
        let committed = std::fs::read(&path)
            .unwrap_or_else(|e| panic!("{}: {e} (cargo run --example fuzz_seeds)", path.display()));
        assert_eq!(
            committed,
            bytes,
            "{} differs from its generator",
            path.display()
        );
    }
}

#[test]
fn targets_survive_structured_noise() {
    // A deterministic sweep on top of the corpus (not a fuzzer: a fixed set of inputs).
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    for target in TARGETS {
        for len in (0..2048).step_by(97) {
            let data: Vec<u8> = (0..len)
                .map(|_| {
                    state ^= state << 13;
                    state ^= state >> 7;
                    state ^= state << 17;
                    (state >> 24) as u8
                })
                .collect();
            run(target, &data);
        }
    }
}

/// `fuzz/run.sh ci` over stand-in fuzzers (FUZZ_BIN): one exits with libFuzzer's out-of-memory
/// status and leaves no artifact; the run must fail and name it.
#[test]
fn run_sh_fails_on_libfuzzer_s_exit_status() {
    use std::os::unix::fs::PermissionsExt;
    let bin = tempfile::tempdir().unwrap();
    for target in TARGETS {
        let (say, status) = if target == "params" {
            ("==1== ERROR: libFuzzer: out-of-memory", 71)
        } else {
            ("INITED stand-in", 0)
        };
        let path = bin.path().join(target);
        std::fs::write(&path, format!("#!/bin/sh\necho '{say}'\nexit {status}\n")).unwrap();
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o755)).unwrap();
    }
    let output = std::process::Command::new("bash")
        .arg(root().join("run.sh"))
        .args(["ci", "10", "1"])
        .env("FUZZ_BIN", bin.path())
        .output()
        .expect("bash runs fuzz/run.sh");
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "{stdout}\n{stderr}");
    assert!(
        stderr.contains("fuzz target params: libFuzzer exited with status 71 (corpus replay)"),
        "{stderr}"
    );
    for target in ["codec", "mission", "vehicle_link"] {
        assert!(
            stdout.contains(&format!(
                "fuzz target {target}: 10 inputs (seed 1), no crash"
            )),
            "{stdout}"
        );
    }
}
