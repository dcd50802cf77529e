"""The GCS link driven by MAVProxy (pinned in requirements-nodeps.txt), as a new user would:
a scripted session at MAVProxy's own prompt, through a pseudo-terminal (pexpect).

The session connects, fetches the parameters, sets a float and an integer-valued one and reads
them back, loads a QGC WPL 110 file with a NAV_LOITER_TURNS circle in a global frame around a
centre away from the origin, arms, switches to the mission mode by name, follows the vehicle on
MAVProxy's own telemetry (GLOBAL_POSITION_INT), holds, disarms, and leaves a tlog that pymavlink
reads back. Any line of the session saying "Unknown mode", "Failed to set", "fence breach", an
FTP timeout or an UNSUPPORTED we did not ask for fails the test.
"""

import importlib.metadata
import math
import os
import pathlib
import re
import sys

import pexpect
import pytest

from conftest import ORIGIN

MAVPROXY = pathlib.Path(sys.executable).parent / "mavproxy.py"

# Our circle: centre 10 m north, 20 m east of the origin, radius 90 m (the stack's vehicle starts
# at (0, 110), about half a metre outside it), counter-clockwise, a fifth of a turn at 1 m/s.
CENTRE_M = (10.0, 20.0)
RADIUS_M = 90.0
TURNS = 0.2
EARTH_RADIUS_M = 6_378_137.0

FORBIDDEN = [
    "Unknown mode",
    "Failed to set",
    "fence breach",
    "FTP: request timed out",
    "UNSUPPORTED",
    "Traceback",
    "No mode mapping",
]


def to_global(north_m, east_m):
    lat0, lon0 = ORIGIN
    lat = lat0 + math.degrees(north_m / EARTH_RADIUS_M)
    lon = lon0 + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
    return lat, lon


def to_local(lat, lon):
    lat0, lon0 = ORIGIN
    north = math.radians(lat - lat0) * EARTH_RADIUS_M
    east = math.radians(lon - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
    return north, east


def wpl_file(path):
    lat, lon = to_global(*CENTRE_M)
    # seq current frame command p1 p2 p3 p4 x y z autocontinue
    lines = [
        "QGC WPL 110",
        "0\t1\t2\t178\t1\t1.0\t-1\t0\t0\t0\t0\t1",
        f"1\t0\t3\t18\t{TURNS}\t0\t{-RADIUS_M}\t0\t{lat:.8f}\t{lon:.8f}\t0\t1",
    ]
    path.write_text("\n".join(lines) + "\n")


class Session:
    """MAVProxy at its prompt; every line it prints is kept for the checks at the end."""

    def __init__(self, port, workdir):
        self.log_path = workdir / "session.txt"
        self.mission_complete = False
        self.log = open(self.log_path, "w")
        env = {**os.environ, "TERM": "dumb", "PYTHONUNBUFFERED": "1"}
        self.child = pexpect.spawn(
            sys.executable,
            [str(MAVPROXY), f"--master=udpout:127.0.0.1:{port}", "--source-system=255",
             "--logfile=session.tlog", f"--state-basedir={workdir}"],
            cwd=str(workdir), env=env, encoding="utf-8", timeout=30, logfile=self.log,
            dimensions=(50, 400),
        )

    def expect(self, pattern, timeout=20):
        self.child.expect(pattern, timeout=timeout)
        return self.child.match

    def command(self, line, pattern=None, timeout=20):
        self.child.sendline(line)
        if pattern is not None:
            return self.expect(pattern, timeout)
        return None

    def position(self, timeout=10):
        """(lat, lon) of the last GLOBAL_POSITION_INT MAVProxy holds (its `status` command),
        both from the same message. What MAVProxy printed before the answer is searched for
        the end of the mission too: pexpect drops it once the answer matched."""
        self.child.sendline("status GLOBAL_POSITION_INT")
        self.expect(r"GLOBAL_POSITION_INT {[^}]*\blat : (-?\d+), lon : (-?\d+)", timeout)
        self.mission_complete |= "mission complete" in self.child.before
        return int(self.child.match.group(1)) / 1e7, int(self.child.match.group(2)) / 1e7

    def close(self):
        if self.child.isalive():
            # End of input is how MAVProxy's prompt quits (`exit` only with `requireexit`).
            self.child.sendeof()
            try:
                self.child.expect(pexpect.EOF, timeout=10)
            except pexpect.TIMEOUT:
                self.child.terminate(force=True)
        self.child.close()
        if not self.log.closed:
            self.log.close()

    def text(self):
        return self.log_path.read_text()


def test_mavproxy_is_the_pinned_one():
    assert importlib.metadata.version("MAVProxy") == "1.8.75"
    assert MAVPROXY.exists(), MAVPROXY


@pytest.fixture
def session_factory(tmp_path):
    sessions = []

    def start(port):
        session = Session(port, tmp_path)
        sessions.append(session)
        return session

    yield start
    for session in sessions:
        session.close()


def test_mavproxy_session_flies_a_global_circle(stack, session_factory, tmp_path, dialect):
    mission = tmp_path / "circle.waypoints"
    wpl_file(mission)
    s = session_factory(stack.gcs_port)
    # Connected, and the prompt names our mode.
    s.expect(r"MANUAL>", timeout=20)
    s.expect(r"Received (\d+) parameters", timeout=20)
    count = int(s.child.match.group(1))
    assert count >= 20, count
    # Parameters: a float and an integer-valued one, set and read back.
    s.command("param set CTL_GAMMA 250")
    s.command("param fetch CTL_GAMMA", r"CTL_GAMMA = ([\d.]+)")
    assert float(s.child.match.group(1)) == 250.0
    s.command("param set CTL_SWITCHING 2")
    s.command("param fetch CTL_SWITCHING", r"CTL_SWITCHING = ([\d.]+)")
    assert float(s.child.match.group(1)) == 2.0
    # The mission: a circle in a global frame around a centre that is not the origin.
    s.command(f"wp load {mission}", r"mission stored: 2 items", timeout=20)
    s.command("wp list", r"Requesting 2 waypoints", timeout=10)
    s.command("arm throttle", r"COMPONENT_ARM_DISARM: ACCEPTED")
    s.command("mode AUTO", r"AUTO>")
    # Follow the vehicle on MAVProxy's telemetry until the mission is done.
    radial_errors = []
    s.child.timeout = 120
    for _ in range(400):
        index = s.child.expect([r"mission complete", pexpect.TIMEOUT], timeout=0.3)
        if index == 0 or s.mission_complete:
            break
        north, east = to_local(*s.position())
        radial_errors.append(abs(math.hypot(north - CENTRE_M[0], east - CENTRE_M[1]) - RADIUS_M))
    else:
        raise AssertionError("the mission did not complete")
    # On the circle around the non-zero centre all along (the gains were just changed in
    # flight: CTL_SWITCHING 2 is the tanh law).
    # The median is what the circle is flown at; the maximum only bounds the transients (the
    # real-time run at 25x shows short ones when the machine is busy).
    assert len(radial_errors) >= 5, radial_errors
    median = sorted(radial_errors)[len(radial_errors) // 2]
    shown = " ".join(f"{e:.2f}" for e in radial_errors)
    assert median < 0.3 and max(radial_errors) < 3.0, (median, shown)
    # Hold by name, disarm.
    s.command("mode POSHOLD", r"POSHOLD>")
    s.command("disarm", r"COMPONENT_ARM_DISARM: ACCEPTED")
    s.expect(r"DISARMED", timeout=5)
    # A few more seconds in the log (MAVProxy writes the tlog from a thread of its own).
    s.child.expect([pexpect.TIMEOUT], timeout=2.5)
    s.close()
    text = s.text()
    for bad in FORBIDDEN:
        assert bad not in text, f"{bad!r} in the MAVProxy session:\n{text[-3000:]}"

    # The tlog MAVProxy wrote reads back with pymavlink, and holds the flight.
    from pymavlink import mavutil

    tlog = mavutil.mavlink_connection(str(tmp_path / "session.tlog"), dialect="common")
    modes, positions = set(), 0
    while True:
        msg = tlog.recv_match(type=["HEARTBEAT", "GLOBAL_POSITION_INT"])
        if msg is None:
            break
        if msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == 1:
            modes.add(msg.custom_mode)
        elif msg.get_type() == "GLOBAL_POSITION_INT":
            positions += 1
    assert {19, 3, 16} <= modes, modes  # MANUAL, AUTO, POSHOLD
    assert positions > 20, positions
    assert re.search(r"Received \d+ parameters", text)
