#!/usr/bin/env python3
"""Vehicle-side state-to-setpoint latency without and with a storm of durable state writes.

Runs the real stack (`auvpilot sitl missions/paper_circle.toml --realtime`, GCS link on, a
state directory in a temporary directory of TMPDIR's file system) twice at a real 50 Hz link
(speed-up 1): once with only a controlling ground station (upload a circle, arm, start), once
with a storm beside it: 50 PARAM_SET/s from one ground station and back-to-back 100-item
mission uploads from another. Every PARAM_SET and every upload is a durable record write
(fsync of the file and of the directory) before its PARAM_VALUE / MISSION_ACK leaves. Prints
the service's own latency figures (p50 / p99 / max of receive-to-setpoint per control step, as
the service measures them) for both, and how many writes were acknowledged.

    cargo build --release
    .venv/bin/python benches/state_storm.py [--seconds 30] [--bin PATH]
"""

import argparse
import os
import pathlib
import re
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

REPO = pathlib.Path(__file__).resolve().parent.parent
BIN = REPO / "target" / "release" / "auvpilot"
# The parameter the storm sets (to the value it has: the flight is not disturbed, the write is
# made all the same). The paper's controller is the sliding-mode law: the PID gain is unused.
STORM_PARAM = "CTL_PID_KD"
PARAM_SETS_PER_S = 50.0
MISSION_ITEMS = 100


def free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def connect(port, system):
    link = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=system)
    link.mav.heartbeat_send(6, 8, 0, 0, 0)
    link.wait_heartbeat(timeout=10)
    return link


def controller(port):
    link = connect(port, 255)
    link.mav.mission_count_send(1, 1, 2, 0)
    items = [(2, 178, (1.0, 1.0, -1.0, 0.0), 0, 0), (1, 18, (5.0, 0.0, -100.0, 0.0), 0, 0)]
    while True:
        msg = link.recv_match(type=["MISSION_REQUEST_INT", "MISSION_ACK"], blocking=True, timeout=5)
        if msg is None or msg.get_type() == "MISSION_ACK":
            break
        frame, command, p, x, y = items[msg.seq]
        link.mav.mission_item_int_send(1, 1, msg.seq, frame, command, 0, 1, *p, x, y, 0.0, 0)
    link.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    link.mav.command_long_send(1, 1, 300, 0, 0, 0, 0, 0, 0, 0, 0)
    return link


def param_storm(port, stop, counts):
    """PARAM_SET at PARAM_SETS_PER_S, each to the value the parameter has; counts the
    PARAM_VALUE answers."""
    link = connect(port, 201)
    link.mav.param_request_read_send(1, 1, STORM_PARAM.encode(), -1)
    first = link.recv_match(type="PARAM_VALUE", blocking=True, timeout=5)
    value = first.param_value if first else 0.0
    period = 1.0 / PARAM_SETS_PER_S
    next_at = time.monotonic()
    while not stop.is_set():
        link.mav.param_set_send(1, 1, STORM_PARAM.encode(), value, 9)
        next_at += period
        while time.monotonic() < next_at:
            msg = link.recv_match(type="PARAM_VALUE", blocking=True,
                                  timeout=max(0.0, next_at - time.monotonic()))
            if msg is not None and msg.param_id == STORM_PARAM:
                counts["param_values"] += 1
        if int(next_at) != int(next_at - period):
            link.mav.heartbeat_send(6, 8, 0, 0, 0)
    link.close()


def upload_storm(port, stop, counts):
    """100-item missions (a speed item and 99 waypoints in the local frame), back to back."""
    link = connect(port, 202)
    version = 0
    while not stop.is_set():
        version += 1
        link.mav.mission_count_send(1, 1, MISSION_ITEMS, 0)
        while not stop.is_set():
            msg = link.recv_match(type=["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"],
                                  blocking=True, timeout=2)
            if msg is None:
                break
            if msg.get_type() == "MISSION_ACK":
                if msg.type == 0:
                    counts["uploads"] += 1
                break
            seq = msg.seq
            if seq == 0:
                link.mav.mission_item_int_send(1, 1, 0, 2, 178, 0, 1, 1.0, 1.0, -1.0, 0.0,
                                               0, 0, 0.0, 0)
            else:
                link.mav.mission_item_int_send(1, 1, seq, 1, 16, 0, 1, 0.0, 0.0, 0.0,
                                               float("nan"), seq * 10, version, 0.0, 0)
        link.mav.heartbeat_send(6, 8, 0, 0, 0)
    link.close()


def storm_only(port):
    """The storm alone, until SIGTERM; prints what was acknowledged."""
    stop = threading.Event()
    counts = {"param_values": 0, "uploads": 0}
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    threads = [threading.Thread(target=f, args=(port, stop, counts))
               for f in (param_storm, upload_storm)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    print(counts["param_values"], counts["uploads"], flush=True)


def run(storm, seconds):
    port = free_port()
    with tempfile.TemporaryDirectory() as state_dir:
        proc = subprocess.Popen(
            [str(BIN), "sitl", str(REPO / "missions" / "paper_circle.toml"), "--realtime",
             "--speedup", "1", "--gcs-listen", f"127.0.0.1:{port}", "--state-dir", state_dir,
             "--set", f"run.duration_s={seconds}", "--set", "run.metric_start_s=0"],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
            env={**os.environ, "RUST_LOG": "warn"},
        )
        time.sleep(0.5)
        control = controller(port)
        # The storm stands in for ground stations on other computers: a process of its own at
        # the lowest priority, as in benches/gcs_latency.py, so that it loads the GCS link and
        # the disk without taking the CPU the service has to itself on a vehicle.
        storm_proc = None
        if storm:
            storm_proc = subprocess.Popen(
                [sys.executable, __file__, "--storm-only", str(port)],
                stdout=subprocess.PIPE, text=True, preexec_fn=lambda: os.nice(19),
            )
        _, stderr = proc.communicate(timeout=seconds + 60)
        acked = (0, 0)
        if storm_proc is not None:
            storm_proc.terminate()
            out, _ = storm_proc.communicate(timeout=30)
            acked = tuple(int(x) for x in out.split())
        control.close()
    line = next((l for l in stderr.splitlines() if l.startswith("vehicle link:")), "")
    found = re.search(r"over (\d+) steps: p50 ([\d.]+) us, p99 ([\d.]+) us, max ([\d.]+) us", line)
    if not found:
        raise SystemExit(f"no latency line in the output:\n{stderr[-2000:]}")
    steps, p50, p99, worst = found.groups()
    return int(steps), float(p50), float(p99), float(worst), acked


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=30.0, help="wall time of each run")
    parser.add_argument("--bin", type=pathlib.Path, default=None,
                        help="the auvpilot binary (default: target/release/auvpilot)")
    parser.add_argument("--storm-only", type=int, metavar="PORT", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.storm_only:
        storm_only(args.storm_only)
        return
    global BIN
    BIN = args.bin or BIN
    for storm in (False, True):
        steps, p50, p99, worst, (params, uploads) = run(storm, args.seconds)
        name = "with the storm   " if storm else "without the storm"
        print(f"{name}: {steps} control steps, state-to-setpoint p50 {p50:.1f} us, "
              f"p99 {p99:.1f} us, max {worst:.1f} us "
              f"({params} PARAM_VALUE answers to PARAM_SET, {uploads} 100-item uploads acked)")


if __name__ == "__main__":
    main()
