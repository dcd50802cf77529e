#!/usr/bin/env python3
"""Fly a circular mission on auvpilot from a pymavlink ground-control script.

Connects to the autopilot's GCS link, uploads the mission of a ``missions/*.toml`` file (a
scenario's ``[[mission.items]]``), downloads it back and checks it bit for bit, arms, starts
it, prints the tracking error and our AUV_CONTROLLER_STATE message live (decoded through our
own dialect, generated with mavgen), and disarms at the end.

Against the SITL stack (see README.md)::

    target/release/auvpilot sitl missions/paper_circle.toml --realtime --speedup 20 \\
        --gcs-listen 127.0.0.1:14560 --set run.duration_s=100000 &
    .venv/bin/python examples/circle_mission.py --turns 0.25

Exit status 0 when the mission was flown to its end.
"""

import argparse
import math
import os
import pathlib
import struct
import subprocess
import sys
import tempfile
import time
import tomllib

REPO = pathlib.Path(__file__).resolve().parent.parent

# MAVLink numbers used below (common.xml).
MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_NAV_LOITER_TURNS = 18
MAV_CMD_DO_CHANGE_SPEED = 178
MAV_CMD_MISSION_START = 300
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_MISSION = 2
MAV_MISSION_TYPE_MISSION = 0
MAV_MISSION_ACCEPTED = 0
MAV_RESULT_ACCEPTED = 0


def load_dialect(xml: pathlib.Path, out_dir: pathlib.Path):
    """Generates our dialect with mavgen (MAVLink 2) and returns pymavlink's mavutil using it."""
    os.environ["MAVLINK20"] = "1"
    out = out_dir / "auvpilot.py"
    subprocess.run(
        [sys.executable, "-m", "pymavlink.tools.mavgen", "--lang=Python3",
         "--wire-protocol=2.0", f"--output={out}", str(xml)],
        check=True, stdout=subprocess.DEVNULL,
    )
    sys.path.insert(0, str(out_dir))
    import auvpilot as dialect  # noqa: E402  (generated just now)
    from pymavlink import mavutil  # noqa: E402

    return mavutil, dialect


def mission_items(scenario: dict, turns_override=None):
    """The scenario's mission as MISSION_ITEM_INT field tuples, with the circle encoding of
    docs/protocols.md: DO_CHANGE_SPEED (frame MISSION, p1 = 1, p2 = speed, p3 = -1),
    then NAV_LOITER_TURNS (frame LOCAL_NED, p1 = turns, p3 = +-radius, x/y = centre * 1e4)."""
    speed = scenario.get("guidance", {}).get("speed_m_s", 1.0)
    items = [dict(command=MAV_CMD_DO_CHANGE_SPEED, frame=MAV_FRAME_MISSION,
                  p=(1.0, float(speed), -1.0, 0.0), x=0, y=0, z=0.0)]
    for item in scenario["mission"]["items"]:
        kind = item["kind"]
        if kind == "circle":
            sign = 1.0 if item["direction"] == "clockwise" else -1.0
            turns = float(turns_override if turns_override is not None else item["turns"])
            north, east = item["center_m"]
            items.append(dict(command=MAV_CMD_NAV_LOITER_TURNS, frame=MAV_FRAME_LOCAL_NED,
                              p=(turns, 0.0, sign * float(item["radius_m"]), float("nan")),
                              x=round(north * 1e4), y=round(east * 1e4), z=0.0))
        elif kind == "waypoint":
            items.append(dict(command=MAV_CMD_NAV_WAYPOINT, frame=MAV_FRAME_LOCAL_NED,
                              p=(0.0, 0.0, 0.0, float("nan")),
                              x=round(item["north_m"] * 1e4), y=round(item["east_m"] * 1e4),
                              z=0.0))
        elif kind == "change_speed":
            items.append(dict(command=MAV_CMD_DO_CHANGE_SPEED, frame=MAV_FRAME_MISSION,
                              p=(1.0, float(item["speed_m_s"]), -1.0, 0.0), x=0, y=0, z=0.0))
        else:
            raise SystemExit(f"mission item kind {kind!r} has no MAVLink encoding here")
    return items


def f32_bits(value: float) -> bytes:
    return struct.pack("<f", value)


def same_item(sent: dict, got) -> bool:
    """Bit-exact comparison (NaN included) of an uploaded item and a downloaded one."""
    params = (got.param1, got.param2, got.param3, got.param4)
    return (all(f32_bits(a) == f32_bits(b) for a, b in zip(sent["p"], params))
            and f32_bits(sent["z"]) == f32_bits(got.z)
            and (sent["x"], sent["y"], sent["command"], sent["frame"])
            == (got.x, got.y, got.command, got.frame))


class Ground:
    """A pymavlink connection to the autopilot (system 1, component 1)."""

    def __init__(self, mavutil, dialect, url, target_system=1):
        self.mavutil = mavutil
        self.link = mavutil.mavlink_connection(url, source_system=255, source_component=190)
        self.link.mav = dialect.MAVLink(self.link, srcSystem=255, srcComponent=190)
        self.link.mav.robust_parsing = True
        self.mav = self.link.mav
        self.target = (target_system, 1)
        self.last_heartbeat = 0.0

    def heartbeat(self):
        now = time.monotonic()
        if now - self.last_heartbeat >= 1.0:
            self.mav.heartbeat_send(6, 8, 0, 0, 0)  # MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID
            self.last_heartbeat = now

    def recv(self, types, timeout=5.0, condition=None):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.heartbeat()
            msg = self.link.recv_match(type=types, blocking=True, timeout=0.2)
            if msg is None or msg.get_srcSystem() != self.target[0]:
                continue
            if msg.get_type() == "STATUSTEXT":
                print(f"  [vehicle] {msg.text}")
                if "STATUSTEXT" not in (types if isinstance(types, list) else [types]):
                    continue
            if condition is None or condition(msg):
                return msg
        raise TimeoutError(f"no {types} within {timeout} s")

    def connect(self, timeout=10.0):
        self.heartbeat()
        hb = self.recv("HEARTBEAT", timeout)
        print(f"connected: system {hb.get_srcSystem()}, type {hb.type}, "
              f"custom_mode {hb.custom_mode:#010x}")
        return hb

    def command(self, command, *params, timeout=5.0):
        params = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(*self.target, command, 0, *params)
        ack = self.recv(["COMMAND_ACK", "STATUSTEXT"], timeout,
                        lambda m: m.get_type() == "COMMAND_ACK" and m.command == command)
        return ack.result

    def upload(self, items, timeout=10.0):
        self.mav.mission_count_send(*self.target, len(items), MAV_MISSION_TYPE_MISSION)
        while True:
            msg = self.recv(["MISSION_REQUEST_INT", "MISSION_ACK"], timeout)
            if msg.get_type() == "MISSION_ACK":
                return msg.type
            item = items[msg.seq]
            self.mav.mission_item_int_send(
                *self.target, msg.seq, item["frame"], item["command"], int(msg.seq == 0), 1,
                *item["p"], item["x"], item["y"], item["z"], MAV_MISSION_TYPE_MISSION)

    def download(self, timeout=5.0):
        self.mav.mission_request_list_send(*self.target, MAV_MISSION_TYPE_MISSION)
        count = self.recv("MISSION_COUNT", timeout).count
        items = []
        for seq in range(count):
            self.mav.mission_request_int_send(*self.target, seq, MAV_MISSION_TYPE_MISSION)
            items.append(self.recv("MISSION_ITEM_INT", timeout, lambda m, s=seq: m.seq == s))
        self.mav.mission_ack_send(*self.target, MAV_MISSION_ACCEPTED, MAV_MISSION_TYPE_MISSION)
        return items


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--connect", default="udpout:127.0.0.1:14560",
                        help="pymavlink connection string (default %(default)s)")
    parser.add_argument("--mission", default=str(REPO / "missions" / "paper_circle.toml"),
                        help="a missions/*.toml file with [[mission.items]]")
    parser.add_argument("--turns", type=float, default=None,
                        help="fly this many turns of the circle instead of the file's")
    parser.add_argument("--timeout", type=float, default=600.0,
                        help="give up after this many seconds of wall time (default %(default)s)")
    parser.add_argument("--print-every", type=float, default=0.5, help="seconds between lines")
    args = parser.parse_args(argv)

    with tempfile.TemporaryDirectory(prefix="auvpilot-dialect-") as tmp:
        mavutil, dialect = load_dialect(REPO / "dialects" / "auvpilot.xml", pathlib.Path(tmp))
        scenario = tomllib.loads(pathlib.Path(args.mission).read_text())
        items = mission_items(scenario, args.turns)
        circles = [(i, it) for i, it in enumerate(items) if it["command"] == MAV_CMD_NAV_LOITER_TURNS]

        gcs = Ground(mavutil, dialect, args.connect)
        gcs.connect()

        result = gcs.upload(items)
        if result != MAV_MISSION_ACCEPTED:
            raise SystemExit(f"upload refused: MAV_MISSION_RESULT {result}")
        print(f"uploaded {len(items)} items")
        back = gcs.download()
        if len(back) != len(items) or not all(same_item(a, b) for a, b in zip(items, back)):
            raise SystemExit("downloaded mission differs from the uploaded one")
        print("downloaded it back: identical, bit for bit")

        if gcs.command(MAV_CMD_COMPONENT_ARM_DISARM, 1.0) != MAV_RESULT_ACCEPTED:
            raise SystemExit("arming refused")
        print("armed")
        if gcs.command(MAV_CMD_MISSION_START, 0.0, float(len(items) - 1)) != MAV_RESULT_ACCEPTED:
            raise SystemExit("mission start refused")
        print("mission started")

        last = len(items) - 1
        position = None
        current = 0
        next_print = 0.0
        radial = []
        deadline = time.monotonic() + args.timeout
        try:
            while time.monotonic() < deadline:
                msg = gcs.recv(["LOCAL_POSITION_NED", "AUV_CONTROLLER_STATE", "MISSION_CURRENT",
                                "MISSION_ITEM_REACHED"], timeout=5.0)
                kind = msg.get_type()
                if kind == "LOCAL_POSITION_NED":
                    position = (msg.x, msg.y)
                elif kind == "MISSION_CURRENT":
                    current = msg.seq
                elif kind == "MISSION_ITEM_REACHED":
                    print(f"reached item {msg.seq}")
                    if msg.seq == last:
                        break
                elif kind == "AUV_CONTROLLER_STATE" and time.monotonic() >= next_print:
                    next_print = time.monotonic() + args.print_every
                    line = (f"t={msg.time_boot_ms / 1000:8.2f} s item {current}  "
                            f"e=({msg.tracking_error[0]:+.3f} m, {msg.tracking_error[1]:+.3f} m, "
                            f"{msg.tracking_error[2]:+.4f} rad)  "
                            f"s=({msg.sliding_surface[0]:+.3f}, {msg.sliding_surface[1]:+.3f}, "
                            f"{msg.sliding_surface[2]:+.3f})  "
                            f"k=({msg.adaptive_gain[0]:.2f}, {msg.adaptive_gain[1]:.2f}, "
                            f"{msg.adaptive_gain[2]:.2f})  "
                            f"tau=({msg.wrench[0]:+.1f} N, {msg.wrench[1]:+.1f} N, "
                            f"{msg.wrench[2]:+.1f} N m)")
                    for seq, circle in circles:
                        if position is not None and current == seq:
                            north, east = circle["x"] / 1e4, circle["y"] / 1e4
                            r = math.hypot(position[0] - north, position[1] - east)
                            error = r - abs(circle["p"][2])
                            radial.append(error)
                            line += f"  radial error {error:+.3f} m"
                    print(line)
            else:
                raise SystemExit("mission did not finish in time")
        finally:
            result = gcs.command(MAV_CMD_COMPONENT_ARM_DISARM, 0.0)
            print("disarmed" if result == MAV_RESULT_ACCEPTED else f"disarm: result {result}")
        if radial:
            rms = math.sqrt(sum(e * e for e in radial) / len(radial))
            print(f"radial error on the circle: rms {rms:.3f} m over {len(radial)} samples")
        print("mission complete")
    return 0


if __name__ == "__main__":
    sys.exit(main())
