#!/usr/bin/env python3
"""Vehicle-side state-to-setpoint latency with 0 and with 10 ground stations polling.

Runs the real stack (`auvpilot sitl missions/paper_circle.toml --realtime`, GCS link on) twice:
once with only a controlling ground station (upload a circle, arm, start), once with 10 more
that poll parameters (PARAM_REQUEST_LIST) and the mission (MISSION_REQUEST_LIST + every item)
in a loop. Prints the service's own latency figures (p50 / p99 of receive-to-send per control
step, as the service measures them) for both.

    cargo build --release
    .venv/bin/python benches/gcs_latency.py [--seconds 30] [--speedup 10]
"""

import argparse
import os
import pathlib
import re
import signal
import socket
import sys
import subprocess
import threading
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

REPO = pathlib.Path(__file__).resolve().parent.parent
BIN = REPO / "target" / "release" / "auvpilot"
SAME_PRIORITY = False


def free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def controller(port):
    link = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255)
    link.mav.heartbeat_send(6, 8, 0, 0, 0)
    link.wait_heartbeat(timeout=10)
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


def poller(port, stop, counts, index):
    link = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=200 + index)
    link.mav.heartbeat_send(6, 8, 0, 0, 0)
    while not stop.is_set():
        link.mav.param_request_list_send(1, 1)
        got = 0
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:
            msg = link.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
            if msg is not None:
                got += 1
                if got == msg.param_count:
                    break
        link.mav.mission_request_list_send(1, 1, 0)
        msg = link.recv_match(type="MISSION_COUNT", blocking=True, timeout=1.0)
        for seq in range(msg.count if msg else 0):
            link.mav.mission_request_int_send(1, 1, seq, 0)
            link.recv_match(type="MISSION_ITEM_INT", blocking=True, timeout=1.0)
        link.mav.heartbeat_send(6, 8, 0, 0, 0)
        counts[index] += 1
    link.close()


def run(pollers, seconds, speedup):
    port = free_port()
    duration = max(seconds * speedup, 60)
    proc = subprocess.Popen(
        [str(BIN), "sitl", str(REPO / "missions" / "paper_circle.toml"), "--realtime",
         "--speedup", str(speedup), "--gcs-listen", f"127.0.0.1:{port}",
         "--set", f"run.duration_s={duration}", "--set", "run.metric_start_s=0"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "RUST_LOG": "warn"},
    )
    time.sleep(0.5)
    control = controller(port)
    # The pollers are a load generator standing in for ground stations, which in the field run
    # on other computers: on this 2-core machine they run in a process of their own at the
    # lowest priority, so that they load the GCS link with requests without taking the CPU the
    # service would have to itself on a vehicle. (`--same-priority` keeps them beside us.)
    poll_proc = None
    if pollers:
        poll_proc = subprocess.Popen(
            [sys.executable, __file__, "--poll-only", str(port), str(pollers)],
            stdout=subprocess.PIPE, text=True,
            preexec_fn=None if SAME_PRIORITY else (lambda: os.nice(19)),
        )
    _, stderr = proc.communicate(timeout=duration / speedup + 60)
    polls = 0
    if poll_proc is not None:
        poll_proc.terminate()
        out, _ = poll_proc.communicate(timeout=30)
        polls = int(out.strip() or 0)
    control.close()
    line = next((l for l in stderr.splitlines() if l.startswith("vehicle link:")), "")
    found = re.search(r"over (\d+) steps: p50 ([\d.]+) us, p99 ([\d.]+) us, max ([\d.]+) us", line)
    if not found:
        raise SystemExit(f"no latency line in the output:\n{stderr[-2000:]}")
    steps, p50, p99, worst = found.groups()
    return int(steps), float(p50), float(p99), float(worst), polls


def poll_only(port, pollers):
    """The pollers alone, until SIGTERM; prints how many polls they made."""
    stop = threading.Event()
    counts = [0] * pollers
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    threads = [threading.Thread(target=poller, args=(port, stop, counts, i)) for i in range(pollers)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    print(sum(counts), flush=True)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=30.0, help="wall time of each run")
    parser.add_argument("--speedup", type=float, default=10.0)
    parser.add_argument("--same-priority", action="store_true",
                        help="run the pollers at normal priority (they then compete for the cores)")
    parser.add_argument("--poll-only", nargs=2, type=int, metavar=("PORT", "N"),
                        help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.poll_only:
        poll_only(*args.poll_only)
        return
    global SAME_PRIORITY
    SAME_PRIORITY = args.same_priority
    results = {}
    for pollers in (0, 10):
        steps, p50, p99, worst, polls = run(pollers, args.seconds, args.speedup)
        results[pollers] = p99
        print(f"{pollers:2d} polling ground stations: {steps} control steps, "
              f"state-to-setpoint p50 {p50:.1f} us, p99 {p99:.1f} us, max {worst:.1f} us "
              f"({polls} parameter+mission polls)")
    ratio = results[10] / results[0] if results[0] > 0 else float("inf")
    print(f"p99 with 10 / with 0: {ratio:.2f} (target: within 2x)")


if __name__ == "__main__":
    main()
