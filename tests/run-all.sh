#!/usr/bin/env bash
# Every test of auvpilot, from a fresh clone: the Rust suite (cargo nextest, release build, real
# binaries and loopback sockets) and the Python suite against the real ground clients (pymavlink,
# MAVSDK, MAVProxy), installed at pinned versions into .venv. A missing tool fails the run.
set -euo pipefail
cd "$(dirname "$0")/.."

if ! cargo nextest --version >/dev/null 2>&1; then
    echo "cargo-nextest not found: installing it" >&2
    cargo install cargo-nextest --locked
fi

if [ ! -x .venv/bin/python ]; then
    python3 -m venv .venv
fi
.venv/bin/python -m pip install --quiet --disable-pip-version-check -r tests/python/requirements.txt
# MAVProxy without its GUI dependencies (what it needs headless is in requirements.txt).
.venv/bin/python -m pip install --quiet --disable-pip-version-check --no-deps -r tests/python/requirements-nodeps.txt

cargo nextest run --release --workspace --no-fail-fast

.venv/bin/python -m pytest tests/python -q
