#!/usr/bin/env bash
# Every check of auvpilot, from a fresh clone: `cargo fmt --check`, clippy with warnings as
# errors, the Rust suite (cargo nextest, release build, real
# binaries and loopback sockets) and the Python suite against the real ground clients (pymavlink,
# MAVSDK, MAVProxy), installed at pinned versions into .venv. A missing tool fails the run.
set -euo pipefail
cd "$(dirname "$0")/.."

if ! cargo nextest --version >/dev/null 2>&1; then
    echo "cargo-nextest not found: installing it" >&2
    cargo install cargo-nextest --locked
fi

# Debian packages are installed as root, through sudo when not root (README: what is installed).
sudo=""
[ "$(id -u)" -eq 0 ] || sudo="sudo"

# The Slurm test (tests/slurm.rs) starts a real one-node cluster: Debian's slurm-wlm and munge.
if ! command -v slurmctld >/dev/null 2>&1 || ! command -v slurmd >/dev/null 2>&1 \
    || ! command -v munged >/dev/null 2>&1 || ! command -v sbatch >/dev/null 2>&1; then
    echo "Slurm or munge not found: installing slurm-wlm and munge" >&2
    $sudo apt-get update
    DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y --no-install-recommends slurm-wlm munge
fi

if [ ! -x .venv/bin/python ]; then
    python3 -m venv .venv
fi
.venv/bin/python -m pip install --quiet --disable-pip-version-check -r tests/python/requirements.txt
# MAVProxy without its GUI dependencies (what it needs headless is in requirements.txt).
.venv/bin/python -m pip install --quiet --disable-pip-version-check --no-deps -r tests/python/requirements-nodeps.txt

if ! cargo fmt --version >/dev/null 2>&1 || ! cargo clippy --version >/dev/null 2>&1; then
    echo "rustfmt or clippy not found: installing them" >&2
    rustup component add rustfmt clippy
fi

# The fuzzers (fuzz/run.sh, its own workspace and target directory) build in the background
# from here on at the idle scheduling class: they take only the CPU that nothing else wants (the
# serial steps of the main build, and the real-time tests' waits), so the tests keep the
# machine and the build costs little wall time. libFuzzer needs a C++ compiler.
if ! command -v c++ >/dev/null 2>&1; then
    echo "no C++ compiler (needed to build libFuzzer): installing g++" >&2
    $sudo apt-get update -qq && $sudo apt-get install -y -qq g++
fi
# In a process group of its own (job control on for the launch), so that it can be stopped as
# one; not in a session of its own, which the kernel's autogroup would schedule as an equal of
# the whole run whatever the class.
fuzz_log=$(mktemp)
set -m
chrt --idle 0 bash fuzz/run.sh build >"$fuzz_log" 2>&1 &
fuzz_build=$!
set +m
wait_for_fuzz_build() {
    if ! wait "$fuzz_build"; then
        cat "$fuzz_log" >&2
        echo "the fuzzers' build failed (its output above)" >&2
        exit 1
    fi
    rm -f "$fuzz_log"
}
# A failing step stops the run: the background build stops with it.
trap 'kill -- -"$fuzz_build" 2>/dev/null || true' EXIT

# Formatting and lints first: cheap, and a red CI names them before the long suite runs.
# Clippy in the release profile: the build scripts (the dialect's code generation among them)
# and proc macros it compiles and runs are then the ones the release build of the tests reuses.
cargo fmt --all --check
cargo clippy --release --workspace --all-targets -- -D warnings

# The Slurm test keeps both cores busy with its cluster's jobs: it runs on its own after the
# rest, so that the real-time tests never share the machine with it.
cargo nextest run --release --workspace --no-fail-fast -E 'not binary_id(auvpilot::slurm)'
cargo nextest run --release --no-fail-fast --test slurm

.venv/bin/python -m pytest tests/python -q

# Coverage-guided fuzzing on the stable toolchain (docs/fuzzing.md): replay the corpus, then a
# seeded pass of a fixed number of inputs per target, with the fuzzers built above.
wait_for_fuzz_build
bash fuzz/run.sh ci
