"""The flight log (`--tlog`): written by the real binary during a flight driven by pymavlink,
read back with pymavlink's own tlog reader (mavutil) and its mavlogdump tool; and what is left of
it after `kill -9`."""

import math
import signal
import subprocess
import sys
import time

from conftest import (
    BIN, CMD_ARM_DISARM, CMD_MISSION_START, MISSION_ACCEPTED, REPO, RESULT_ACCEPTED, Ground,
    circle_items, free_udp_port,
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
    # The autopilot's (component 1); the plant's (component 200) are in the vehicle link's part.
    beats = [m for m in of("HEARTBEAT", 1) if m.get_srcComponent() == 1]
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


def test_tlog_survives_kill_9(dialect, tmp_path):
    """`serve --tlog`, a PARAM_SET and a mission upload acknowledged, then SIGKILL: the log holds
    the exchange. The service flushes the log at most a second after a frame was recorded; the
    kill comes 2.5 s after the last acknowledgement (room for a busy machine), long before the
    64 KiB buffer of this quiet link could fill and write itself out."""
    gcs_port = free_udp_port()
    config = tmp_path / "serve.toml"
    # No plant behind the vehicle link: the GCS link (and its log) works regardless.
    config.write_text(
        f'scenario = "{REPO / "missions" / "paper_circle.toml"}"\n'
        f'[vehicle_link]\nplant = "127.0.0.1:{free_udp_port()}"\nstatus_interval_s = 0.0\n'
        f'[start]\narmed = false\nmode = "manual"\n'
        f'[gcs]\nlisten = "127.0.0.1:{gcs_port}"\n')
    path = tmp_path / "run1.tlog"
    with open(tmp_path / "serve.log", "w") as log:
        proc = subprocess.Popen(
            [str(BIN), "serve", "--config", str(config), "--state-dir", str(tmp_path / "state"),
             "--tlog", str(path)], stdout=subprocess.DEVNULL, stderr=log)
    ground = Ground(dialect, f"udpout:127.0.0.1:{gcs_port}")
    try:
        deadline = time.monotonic() + 10
        while True:
            try:
                ground.connect(timeout=0.5)
                break
            except TimeoutError:
                assert proc.poll() is None, (tmp_path / "serve.log").read_text()
                assert time.monotonic() < deadline, "serve did not answer"
        value = ground.set_param("CTL_GAMMA", 0.4375)
        assert value.param_value == 0.4375, value
        assert ground.upload(circle_items(turns=0.3)) == MISSION_ACCEPTED
        ground.collect(2.5)
        proc.send_signal(signal.SIGKILL)
        assert proc.wait(5) == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
        ground.close()

    messages = read_tlog(dialect, path)

    def of(kind, system):
        return [m for m in messages if m.get_type() == kind and m.get_srcSystem() == system]

    sets = of("PARAM_SET", 255)
    assert [(m.param_id, m.param_value) for m in sets] == [("CTL_GAMMA", 0.4375)], sets
    assert any(m.param_id == "CTL_GAMMA" and m.param_value == 0.4375
               for m in of("PARAM_VALUE", 1)), "the PARAM_VALUE answer is not in the log"
    assert [m.count for m in of("MISSION_COUNT", 255)] == [2]
    assert [m.seq for m in of("MISSION_ITEM_INT", 255)] == [0, 1]
    acks = of("MISSION_ACK", 1)
    assert [m.type for m in acks] == [MISSION_ACCEPTED], acks
    # Heartbeats kept coming while the ground station listened: the last second at most is lost.
    last_ack = acks[-1]._timestamp
    beats = [m._timestamp for m in of("HEARTBEAT", 1) if m._timestamp > last_ack]
    assert beats and beats[-1] - last_ack >= 1.0, (last_ack, beats)
