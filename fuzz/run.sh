#!/usr/bin/env bash
# Coverage-guided fuzzing of auvpilot on the stable toolchain (libFuzzer via libfuzzer-sys,
# instrumented with rustc's stable sanitizer-coverage flags; no nightly, no cargo-fuzz).
#
#   fuzz/run.sh ci [RUNS] [SEED]   every target: replay the corpus, then a seeded pass of RUNS
#                                  inputs (default 20000, seed 1) from a scratch copy of the
#                                  corpus: a fixed amount of work, no time bound, so it cannot
#                                  flake; the repository is left as it is.
#   fuzz/run.sh long TARGET [SECONDS]
#                                  a longer run (default 600 s) that grows fuzz/corpus/TARGET;
#                                  crashes land in fuzz/artifacts/TARGET/.
#   fuzz/run.sh build              just build the fuzzers.
#
# A crash found becomes a test: copy the input to fuzz/regressions/TARGET/ (tests/fuzz_corpus.rs
# replays every file there in the ordinary suite), then fix the bug.
#
# A target fails when libFuzzer exits non-zero (a crash, a timeout, an out-of-memory, a bad
# flag) or leaves an artifact. FUZZ_BIN=DIR runs the fuzzers in DIR instead of building them
# (tests/fuzz_corpus.rs checks the exit-status handling with stand-in fuzzers that way).
set -euo pipefail
cd "$(dirname "$0")"

TARGETS=(codec mission params vehicle_link)
HOST=$(rustc -vV | sed -n 's/^host: //p')
# Building for an explicit --target keeps these flags off build scripts and proc macros.
export RUSTFLAGS="-Cpasses=sancov-module -Cllvm-args=-sanitizer-coverage-level=4 \
-Cllvm-args=-sanitizer-coverage-inline-8bit-counters -Cllvm-args=-sanitizer-coverage-pc-table \
-Cllvm-args=-sanitizer-coverage-trace-compares --cfg fuzzing"
BIN="${FUZZ_BIN:-target/$HOST/release}"

build() {
    if [[ -n "${FUZZ_BIN:-}" ]]; then
        return
    fi
    nice cargo build --release --locked --target "$HOST" --bins
}

replay_and_pass() {
    local target=$1 runs=$2 seed=$3
    local scratch status_failed=0
    scratch=$(mktemp -d)
    # shellcheck disable=SC2064
    trap "rm -rf '$scratch'" RETURN
    mkdir -p "$scratch/corpus" "$scratch/artifacts"
    cp -r "corpus/$target/." "$scratch/corpus/"
    local replay=0 pass=0
    # -runs=0 over the corpus: replay every input once. The log is filtered, the exit status
    # kept.
    "$BIN/$target" -runs=0 -artifact_prefix="$scratch/artifacts/" "corpus/$target" \
        >"$scratch/replay.log" 2>&1 || replay=$?
    grep -E "INITED|DONE|ERROR|panicked" "$scratch/replay.log" || true
    nice "$BIN/$target" -seed="$seed" -runs="$runs" -max_len=4096 -timeout=10 \
        -rss_limit_mb=2048 -print_final_stats=1 -artifact_prefix="$scratch/artifacts/" \
        "$scratch/corpus" >"$scratch/pass.log" 2>&1 || pass=$?
    grep -E "^(#[0-9]+[[:space:]]+DONE|Done|stat::number_of_executed_units|==|.*panicked|.*ERROR)" \
        "$scratch/pass.log" || true
    if ((replay != 0 || pass != 0)); then
        echo "fuzz target $target: libFuzzer exited with status $replay (corpus replay), $pass" \
            "(seeded pass)" >&2
        status_failed=1
    fi
    if compgen -G "$scratch/artifacts/*" >/dev/null; then
        mkdir -p "artifacts/$target"
        cp "$scratch"/artifacts/* "artifacts/$target/"
        echo "fuzz target $target: CRASH, inputs kept in fuzz/artifacts/$target/" >&2
        return 1
    fi
    if ((status_failed)); then
        return 1
    fi
    echo "fuzz target $target: $runs inputs (seed $seed), no crash"
}

case "${1:-ci}" in
    build)
        build
        ;;
    ci)
        runs=${2:-20000}
        seed=${3:-1}
        build
        status=0
        for target in "${TARGETS[@]}"; do
            replay_and_pass "$target" "$runs" "$seed" || status=1
        done
        exit $status
        ;;
    long)
        target=${2:?fuzz/run.sh long TARGET [SECONDS]}
        seconds=${3:-600}
        build
        mkdir -p "artifacts/$target"
        nice "$BIN/$target" -max_total_time="$seconds" -max_len=4096 -timeout=10 \
            -artifact_prefix="artifacts/$target/" "corpus/$target"
        ;;
    *)
        echo "usage: fuzz/run.sh [ci [RUNS] [SEED] | long TARGET [SECONDS] | build]" >&2
        exit 2
        ;;
esac
