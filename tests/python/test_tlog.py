"""The flight log (`--tlog`): written by the real binary during a flight driven by pymavlink,
read back with pymavlink's own tlog reader (mavutil) and its mavlogdump tool."""

import math
import subprocess
import sys
import time

from conftest import (
    CMD_ARM_DISARM, CMD_MISSION_START, MISSION_ACCEPTED, RESULT_ACCEPTED, circle_items,
)


def read_tlog(dialect, path):
    """Every message of a tlog as pymavlink reads it, with our dialect (for the AUV_* ids)."""
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(path), robust_parsing=True)
    log.mav = dialect.MAVLink(log, srcSystem=255, srcComponent=0)
    log.mav.robust_parsing = True
    messages = []
    while True:
        msg = log.recv_match()
        if msg is None:
            break
        if msg.get_type() != "BAD_DATA":
            messages.append(msg)
    log.close()
    return messages


def test_tlog_holds_the_flight(stack_factory, ground_factory, dialect, tmp_path):
    path = tmp_path / "flight.tlog"
    started = time.time()
    stack = stack_factory(extra=["--tlog", str(path), "--tlog-vehicle-link"])
    ground = ground_factory(f"udpout:127.0.0.1:{stack.gcs_port}")
    ground.connect()
    assert ground.upload(circle_items(turns=0.3)) == MISSION_ACCEPTED
    assert ground.command(CMD_ARM_DISARM, 1.0).result == RESULT_ACCEPTED
    assert ground.command(CMD_MISSION_START, 0.0, 1.0).result == RESULT_ACCEPTED
    ground.collect(1.5)
    stack.stop()
    ended = time.time()

    messages = read_tlog(dialect, path)
    assert len(messages) > 200, len(messages)
    stamps = [m._timestamp for m in messages]
    assert all(b >= a for a, b in zip(stamps, stamps[1:])), "tlog times go backwards"
    assert started - 1 <= stamps[0] and stamps[-1] <= ended + 1, (started, stamps[0], stamps[-1])

    def of(kind, system):
        return [m for m in messages if m.get_type() == kind and m.get_srcSystem() == system]

    # In: what the ground station sent.
    assert of("HEARTBEAT", 255)
    assert [m.count for m in of("MISSION_COUNT", 255)] == [2]
    assert [m.seq for m in of("MISSION_ITEM_INT", 255)] == [0, 1]
    arms = [m for m in of("COMMAND_LONG", 255) if m.command == CMD_ARM_DISARM]
    assert [m.param1 for m in arms] == [1.0]
    # Out: the vehicle's answers and telemetry.
    assert any(m.command == CMD_ARM_DISARM and m.result == RESULT_ACCEPTED
               for m in of("COMMAND_ACK", 1))
    beats = of("HEARTBEAT", 1)
    assert not beats[0].base_mode & 128 and beats[-1].base_mode & 128, "no disarmed -> armed"
    track = of("LOCAL_POSITION_NED", 1)
    moved = math.hypot(track[-1].x - track[0].x, track[-1].y - track[0].y)
    assert moved > 1.0, f"the flight moved {moved:.2f} m"
    # The vehicle link too: the plant's states and our wrench setpoints.
    assert len([m for m in messages if m.get_type() == "AUV_STATE"]) > 100
    assert len([m for m in messages if m.get_type() == "AUV_WRENCH_SETPOINT"]) > 100

    # mavlogdump (the standard tool) reads it as well.
    dump = subprocess.run(
        [sys.executable, "-m", "pymavlink.tools.mavlogdump", "--types", "MISSION_ITEM_INT",
         "--robust", str(path)],
        check=True, capture_output=True, text=True, timeout=120)
    assert dump.stdout.count("MISSION_ITEM_INT") == 2, dump.stdout[-2000:]
