//! Replays the fuzz seed corpus (`fuzz/corpus/TARGET/`) and every input that once crashed a
//! target (`fuzz/regressions/TARGET/`) through the fuzz targets, uninstrumented: a fixed,
//! quick check in the ordinary suite. The coverage-guided runs are `fuzz/run.sh`.

use std::path::{Path, PathBuf};

use auvpilot::fuzzing::{run, seeds, TARGETS};

fn files(dir: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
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

#[test]
fn corpus_and_regressions_replay_cleanly() {
    for target in TARGETS {
        let corpus = files(&root().join("corpus").join(target));
        assert!(!corpus.is_empty(), "fuzz/corpus/{target} is empty");
        for path in corpus
            .iter()
            .chain(files(&root().join("regressions").join(target)).iter())
        {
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
