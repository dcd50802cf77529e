"""The GCS link driven by pymavlink, against the real binary in real time (sped up)."""

import math
import random
import socket
import subprocess
import sys
import time

from conftest import (
    ORIGIN,
    CMD_ARM_DISARM, CMD_DO_CHANGE_SPEED, CMD_DO_SET_MODE, CMD_MISSION_START, CMD_REQUEST_MESSAGE,
    CMD_SET_MESSAGE_INTERVAL, FRAME_LOCAL_NED, FRAME_MISSION, MISSION_ACCEPTED, REPO, RESULT_ACCEPTED,
    RESULT_DENIED, RESULT_UNSUPPORTED, circle_items, float_as_int, free_udp_port, int_as_float,
    random_bytes, same_item,
)


def radial_rms_after_capture(samples, center, radius, capture_m=0.5):
    """rms of |p - c| - r over the samples from the first one within `capture_m` on."""
    errors = [math.hypot(x - center[0], y - center[1]) - radius for x, y in samples]
    first = next((i for i, e in enumerate(errors) if abs(e) < capture_m), None)
    assert first is not None, f"never captured: errors {errors[:5]} ... {errors[-5:]}"
    tail = errors[first:]
    return math.sqrt(sum(e * e for e in tail) / len(tail)), len(tail)


def fly_and_record(ground, last_seq, timeout):
    """Positions while the circle item is current, until the last item is reached."""
    samples, current = [], 0
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        msg = ground.recv(["LOCAL_POSITION_NED", "MISSION_CURRENT", "MISSION_ITEM_REACHED"],
                          timeout=5.0)
        kind = msg.get_type()
        if kind == "MISSION_CURRENT":
            current = msg.seq
        elif kind == "LOCAL_POSITION_NED" and current == last_seq:
            samples.append((msg.x, msg.y))
        elif kind == "MISSION_ITEM_REACHED" and msg.seq == last_seq:
            return samples
    raise AssertionError("mission did not finish in time")


def test_heartbeat_fields(stack, ground_factory):
    ground = ground_factory(f"udpout:127.0.0.1:{stack.gcs_port}")
    hb = ground.connect()
    assert hb.get_srcComponent() == 1
    assert hb.type == 12  # MAV_TYPE_SUBMARINE
    assert hb.autopilot == 0  # MAV_AUTOPILOT_GENERIC
    assert hb.base_mode == 1  # CUSTOM_MODE_ENABLED, disarmed
    assert hb.custom_mode == 19  # ArduSub's MANUAL
    # pymavlink names it, and sets modes by name, from ArduSub's table.
    assert ground.link.flightmode == "MANUAL", ground.link.flightmode
    assert hb.system_status == 3  # STANDBY
    assert ground.command(CMD_ARM_DISARM, 1.0).result == RESULT_ACCEPTED
    hb = ground.recv("HEARTBEAT", 3.0, lambda m: m.get_srcSystem() == 1 and m.base_mode & 128)
    assert hb.base_mode == 1 | 128
    assert hb.system_status == 4  # ACTIVE
    assert ground.command(CMD_DO_SET_MODE, 1.0, 4.0, 3.0).result == RESULT_ACCEPTED  # MAVSDK's
    hb = ground.recv("HEARTBEAT", 3.0, lambda m: m.custom_mode == 16)
    assert hb.base_mode & 128, "DO_SET_MODE must not disarm"
    assert ground.link.flightmode == "POSHOLD", ground.link.flightmode
    # pymavlink's own set_mode by name: DO_SET_MODE(1, 19, 0).
    assert ground.link.mode_mapping()["MANUAL"] == 19
    ground.link.set_mode("MANUAL")
    ground.recv("COMMAND_ACK", 3.0, lambda m: m.command == CMD_DO_SET_MODE and m.result == 0)
    ground.recv("HEARTBEAT", 3.0, lambda m: m.custom_mode == 19)


def test_unknown_modes_are_refused_with_a_reason(stack, ground_factory):
    ground = ground_factory(f"udpout:127.0.0.1:{stack.gcs_port}")
    ground.connect()
    # ArduSub's STABILIZE (0) and GUIDED (4), PX4's POSCTL... pair, and junk: DENIED, named.
    for params in [(1.0, 0.0, 0.0), (1.0, 4.0, 0.0), (1.0, 4.0, 5.0), (1.0, 2.5, 0.0)]:
        ack = ground.command(CMD_DO_SET_MODE, *params)
        assert ack.result == RESULT_DENIED, (params, ack)
        ground.recv("STATUSTEXT", 2.0, lambda m: "not a mode of ours" in m.text)
    # The SET_MODE message is answered too (as ArduPilot does), here with a refusal.
    ground.mav.set_mode_send(1, 1, 7)
    ack = ground.recv("COMMAND_ACK", 3.0, lambda m: m.command == CMD_DO_SET_MODE)
    assert ack.result == RESULT_DENIED
    hb = ground.recv("HEARTBEAT", 3.0, lambda m: m.get_srcSystem() == 1)
    assert hb.custom_mode == 19, "a refused mode changes nothing"


def test_standard_modes_home_and_global_position(stack, ground_factory):
    ground = ground_factory(f"udpout:127.0.0.1:{stack.gcs_port}")
    ground.connect()
    ground.command(CMD_REQUEST_MESSAGE, 435.0, 0.0)
    modes = {}
    while len(modes) < 3:
        msg = ground.recv("AVAILABLE_MODES", 3.0)
        modes[msg.mode_name] = (msg.custom_mode, msg.standard_mode, msg.number_modes)
    assert modes == {"MANUAL": (19, 0, 3), "POSHOLD": (16, 0, 3), "AUTO": (3, 6, 3)}, modes
    # CURRENT_MODE and HOME_POSITION are streamed at 0.5 Hz (and answer requests).
    current = ground.recv("CURRENT_MODE", 5.0)
    assert (current.custom_mode, current.standard_mode) == (19, 0)
    home = ground.recv("HOME_POSITION", 5.0)
    assert (home.latitude, home.longitude) == (round(ORIGIN[0] * 1e7), round(ORIGIN[1] * 1e7))
    assert (home.x, home.y, home.z) == (0.0, 0.0, 0.0)
    # GET_HOME_POSITION: the ACK, then HOME_POSITION at once.
    ground.mav.command_long_send(*ground.target, 410, 0, 0, 0, 0, 0, 0, 0, 0)
    got = [m for _, m in ground.collect(1.0, types=["COMMAND_ACK", "HOME_POSITION"])]
    acks = [i for i, m in enumerate(got) if m.get_type() == "COMMAND_ACK" and m.command == 410]
    assert acks and got[acks[0]].result == RESULT_ACCEPTED, got
    assert any(m.get_type() == "HOME_POSITION" for m in got[acks[0]:]), got
    # GLOBAL_POSITION_INT with the configured origin agrees with LOCAL_POSITION_NED.
    local = ground.recv("LOCAL_POSITION_NED", 3.0)
    glob = ground.recv("GLOBAL_POSITION_INT", 3.0)
    north = math.radians(glob.lat / 1e7 - ORIGIN[0]) * 6_378_137.0
    east = (math.radians(glob.lon / 1e7 - ORIGIN[1]) * 6_378_137.0
            * math.cos(math.radians(ORIGIN[0])))
    assert math.hypot(north - local.x, east - local.y) < 0.5, (north, east, local)
    # SYS_STATUS: the estimate present and healthy, no fence (and so no breach).
    status = ground.recv("SYS_STATUS", 3.0)
    ahrs, fence, motors = 0x200000, 0x100000, 0x8000
    assert status.onboard_control_sensors_present & ahrs
    assert status.onboard_control_sensors_health & ahrs
    assert not status.onboard_control_sensors_present & fence
    assert status.onboard_control_sensors_health & fence
    assert not status.onboard_control_sensors_enabled & motors  # disarmed
    # MAVLink FTP: a NAK at once (no file server), not a timeout.
    payload = bytes([7, 0, 0, 4, 0, 0, 0, 0]) + bytes(4) + b"@PARAM/param.pck"
    ground.mav.file_transfer_protocol_send(0, 1, 1, list(payload.ljust(251, b"\0")))
    nak = ground.recv("FILE_TRANSFER_PROTOCOL", 1.0)
    assert list(nak.payload[:6]) == [8, 0, 0, 129, 1, 4] and nak.payload[12] == 10
    # Capability bits: no FTP, C-cast parameter encoding (every parameter is REAL32).
    ground.command(CMD_REQUEST_MESSAGE, 148.0)
    caps = ground.recv("AUTOPILOT_VERSION", 3.0).capabilities
    assert caps == 4 | 8 | 8192 | 131072, caps  # MISSION_INT, COMMAND_INT, MAVLINK2, C_CAST
    assert not caps & 32 and not caps & 16, "no FTP, not PARAM_ENCODE_BYTEWISE"


def test_two_ground_stations_at_once(stack_factory, ground_factory):
    listening_port = free_udp_port()
    stack = stack_factory(targets=[f"127.0.0.1:{listening_port}"])
    pushed = ground_factory(f"udpin:127.0.0.1:{listening_port}")
    first = ground_factory(f"udpout:127.0.0.1:{stack.gcs_port}")
    second = ground_factory(f"udpout:127.0.0.1:{stack.gcs_port}", system=254)
    # The listening one gets heartbeats without ever sending.
    assert pushed.recv("HEARTBEAT", 3.0).type == 12
    first.connect()
    second.connect()
    # Each gets the answer to its own request, at its own address.
    first.mav.param_request_read_send(1, 1, b"CTL_GAMMA", -1)
    second.mav.param_request_read_send(1, 1, b"CTL_LAMBDA", -1)
    assert first.recv("PARAM_VALUE", 3.0).param_id == "CTL_GAMMA"
    assert second.recv("PARAM_VALUE", 3.0).param_id == "CTL_LAMBDA"
    # And all three keep receiving telemetry.
    for ground in (pushed, first, second):
        assert ground.recv("LOCAL_POSITION_NED", 3.0) is not None


def test_circle_mission_with_mission_start(stack, ground_factory):
    ground = ground_factory(f"udpout:127.0.0.1:{stack.gcs_port}")
    ground.connect()
    items = circle_items(turns=0.3)
    assert ground.upload(items) == MISSION_ACCEPTED
    back = ground.download()
    assert len(back) == 2
    assert all(same_item(a, b) for a, b in zip(items, back)), "not bit-exact"
    assert math.isnan(back[1].param4) and math.isnan(back[0].z)
    assert ground.command(CMD_ARM_DISARM, 1.0).result == RESULT_ACCEPTED
    assert ground.command(CMD_MISSION_START, 0.0, 1.0).result == RESULT_ACCEPTED
    samples = fly_and_record(ground, last_seq=1, timeout=60)
    rms, n = radial_rms_after_capture(samples, (0.0, 0.0), 100.0)
    assert n > 50, n
    print(f"circle: radial error rms {rms:.4f} m over {n} samples")
    # Measured 0.014-0.015 m (pymavlink and MAVSDK, 3 runs each, on a loaded 2-core machine):
    # a 3x regression fails.
    assert rms < 0.045, f"radial error rms {rms:.3f} m"
    # At the end: HOLD (POSHOLD, 16) at the mission's last point.
    ground.recv("HEARTBEAT", 3.0, lambda m: m.custom_mode == 16)
    assert any("mission complete" in t for t in ground.statustexts), ground.statustexts


def test_mission_start_without_mission_is_refused(stack, ground_factory):
    ground = ground_factory(f"udpout:127.0.0.1:{stack.gcs_port}")
    ground.connect()
    ack = ground.command(CMD_MISSION_START)
    assert ack.result == RESULT_DENIED
    ground.recv("STATUSTEXT", 2.0, lambda m: "no mission" in m.text)
    assert ground.command(CMD_DO_SET_MODE, 1.0, 4.0, 4.0).result == RESULT_DENIED
    assert ground.command(31337).result == RESULT_UNSUPPORTED


def test_telemetry_rates_interval_and_request(stack, ground_factory):
    ground = ground_factory(f"udpout:127.0.0.1:{stack.gcs_port}")
    ground.connect()
    seconds = 2.0
    got = ground.collect(seconds)
    counts = {}
    for _, msg in got:
        counts[msg.get_type()] = counts.get(msg.get_type(), 0) + 1
    for name in ["LOCAL_POSITION_NED", "ATTITUDE", "MISSION_CURRENT", "SYS_STATUS",
                 "AUV_CONTROLLER_STATE"]:
        assert counts.get(name, 0) / seconds >= 4.0, (name, counts)
    # ATTITUDE at 25 Hz for us.
    assert ground.command(CMD_SET_MESSAGE_INTERVAL, 30.0, 40_000.0).result == RESULT_ACCEPTED
    got = ground.collect(seconds, types=["ATTITUDE"])
    assert 20 <= len(got) / seconds <= 30, len(got)
    # Off.
    assert ground.command(CMD_SET_MESSAGE_INTERVAL, 30.0, -1.0).result == RESULT_ACCEPTED
    ground.collect(0.3)
    assert len(ground.collect(1.0, types=["ATTITUDE"])) == 0
    # REQUEST_MESSAGE: AUTOPILOT_VERSION with the capabilities MAVSDK needs, HOME_POSITION.
    assert ground.command(CMD_REQUEST_MESSAGE, 148.0).result == RESULT_ACCEPTED
    version = ground.recv("AUTOPILOT_VERSION", 2.0)
    for bit in (4, 8, 8192):  # MISSION_INT, COMMAND_INT, MAVLINK2
        assert version.capabilities & bit, bit
    assert ground.command(CMD_REQUEST_MESSAGE, 242.0).result == RESULT_ACCEPTED
    home = ground.recv("HOME_POSITION", 2.0)
    assert abs(home.latitude / 1e7 - 47.3769) < 1e-6


def test_parameters_list_get_set(stack, ground_factory):
    ground = ground_factory(f"udpout:127.0.0.1:{stack.gcs_port}")
    ground.connect()
    ground.mav.param_request_list_send(1, 1)
    values = {}
    count = None
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and (count is None or len(values) < count):
        msg = ground.recv("PARAM_VALUE", 3.0)
        count = msg.param_count
        values[msg.param_index] = msg
    assert count is not None and len(values) == count
    assert sorted(values) == list(range(count))
    names = {m.param_id for m in values.values()}
    assert {"CTL_GAMMA", "CTL_KIND", "TEL_ATT_HZ", "FS_STATE_TMO"} <= names
    assert all(len(name) <= 16 for name in names)
    # By index.
    ground.mav.param_request_read_send(1, 1, b"", 3)
    assert ground.recv("PARAM_VALUE", 3.0).param_index == 3

    # A gain: set, read back, and the old value kept on an out-of-range set.
    assert ground.set_param("CTL_LAMBDA", 1.5).param_value == 1.5
    assert ground.param("CTL_LAMBDA").param_value == 1.5
    refused = ground.set_param("CTL_ALPHA", 1.3)
    assert abs(refused.param_value - 0.99) < 1e-6
    ground.recv("STATUSTEXT", 2.0, lambda m: "CTL_ALPHA" in m.text)
    assert abs(ground.param("CTL_ALPHA").param_value - 0.99) < 1e-6
    # Wrong type (INT32: every parameter is REAL32) is refused too.
    assert ground.set_param("CTL_GAMMA", int_as_float(5), param_type=6).param_value == 400.0
    assert values[0].param_id == "CTL_KIND" and values[0].param_type == 9

    # The controller choice (integer-valued, REAL32) and a gain show up in
    # AUV_CONTROLLER_STATE; a fraction is refused.
    assert ground.command(CMD_ARM_DISARM, 1.0).result == RESULT_ACCEPTED
    assert ground.command(CMD_DO_SET_MODE, 1.0, 16.0).result == RESULT_ACCEPTED  # POSHOLD
    assert ground.set_param("CTL_KIND", 1.5).param_value == 0.0
    ground.recv("STATUSTEXT", 2.0, lambda m: "whole number" in m.text)
    kind = ground.set_param("CTL_KIND", 1.0)  # fixed-smc
    assert kind.param_value == 1.0 and kind.param_type == 9
    ground.set_param("CTL_FIXED_GAIN", 7.5)
    state = ground.recv("AUV_CONTROLLER_STATE", 3.0,
                        lambda m: m.controller == 1 and abs(m.adaptive_gain[0] - 7.5) < 1e-6)
    assert list(state.adaptive_gain) == [7.5, 7.5, 7.5]


def test_bad_items_are_refused_with_the_specific_result(stack, ground_factory):
    ground = ground_factory(f"udpout:127.0.0.1:{stack.gcs_port}")
    ground.connect()
    good = circle_items(turns=1.0)
    assert ground.upload(good) == MISSION_ACCEPTED
    loiter = good[1]
    cases = [
        ({**loiter, "command": 31999}, 3),                   # MAV_MISSION_UNSUPPORTED
        ({**loiter, "command": 22}, 3),                      # NAV_TAKEOFF: unsupported
        ({**loiter, "frame": 8}, 2),                         # BODY_NED: UNSUPPORTED_FRAME
        ({**loiter, "p": (float("nan"), 0.0, -100.0, 0.0)}, 6),   # INVALID_PARAM1
        ({**loiter, "p": (1.0, 0.0, 0.0, 0.0)}, 8),          # zero radius: INVALID_PARAM3
        ({**good[0], "p": (1.0, float("nan"), -1.0, 0.0)}, 7),    # speed NaN: INVALID_PARAM2
        ({**loiter, "z": float("nan")}, 12),                 # depth NaN: INVALID_PARAM7
        ({**loiter, "z": float("inf")}, 12),                 # depth infinite: INVALID_PARAM7
    ]
    for bad, expected in cases:
        items = [good[0], bad] if bad["command"] != 178 else [bad, loiter]
        result = ground.upload(items)
        assert result == expected, (bad, result)
        back = ground.download()
        assert len(back) == 2 and all(same_item(a, b) for a, b in zip(good, back))


def test_unused_fields_are_ignored_and_a_depth_is_flagged_once(stack, ground_factory):
    """DO_CHANGE_SPEED's x / y / z and NAV_WAYPOINT's yaw are not read: NaN is fine there. A
    finite depth is accepted and reported once per upload."""
    ground = ground_factory(f"udpout:127.0.0.1:{stack.gcs_port}")
    ground.connect()
    speed = dict(command=CMD_DO_CHANGE_SPEED, frame=FRAME_MISSION,
                 p=(float("nan"), 1.0, float("nan"), float("nan")), x=0, y=0, z=float("nan"))
    waypoint = dict(command=16, frame=FRAME_LOCAL_NED, p=(0.0, 0.0, 0.0, float("nan")),
                    x=100_000, y=1_100_000, z=0.0)
    assert ground.upload([speed, waypoint]) == MISSION_ACCEPTED
    ground.statustexts.clear()
    deep = [speed, {**waypoint, "z": 5.0}, {**waypoint, "z": 12.5}]
    assert ground.upload(deep) == MISSION_ACCEPTED
    ground.recv("STATUSTEXT", 2.0, lambda m: "depth not controlled" in m.text)
    ground.collect(0.5)
    warnings = [t for t in ground.statustexts if "depth" in t]
    assert warnings == ["depth not controlled: z ignored on 2 item(s)"], warnings
    back = ground.download()
    assert [b.z for b in back[1:]] == [5.0, 12.5]


def test_abandoned_upload_times_out_and_leaves_the_mission(stack, ground_factory):
    ground = ground_factory(f"udpout:127.0.0.1:{stack.gcs_port}")
    ground.connect()
    good = circle_items(turns=1.0)
    assert ground.upload(good) == MISSION_ACCEPTED
    ground.mav.mission_count_send(1, 1, 3, 0)
    first = ground.recv("MISSION_REQUEST_INT", 2.0)
    assert first.seq == 0
    ground.send_item(0, good[0])
    started = time.monotonic()
    requests = 0
    while True:
        msg = ground.recv(["MISSION_REQUEST_INT", "MISSION_ACK"], 5.0)
        if msg.get_type() == "MISSION_ACK":
            assert msg.type == 15  # OPERATION_CANCELLED
            break
        assert msg.seq == 1
        requests += 1
    elapsed = time.monotonic() - started
    assert requests >= 4 and 5.0 < elapsed < 10.0, (requests, elapsed)
    back = ground.download()
    assert len(back) == 2 and all(same_item(a, b) for a, b in zip(good, back))


def test_commands_for_another_system_are_ignored(stack, ground_factory):
    ground = ground_factory(f"udpout:127.0.0.1:{stack.gcs_port}")
    ground.connect()
    for target in [(2, 1), (1, 5), (42, 0)]:
        ground.mav.command_long_send(*target, CMD_ARM_DISARM, 0, 1.0, 0, 0, 0, 0, 0, 0)
    acks = [m for _, m in ground.collect(1.0, types=["COMMAND_ACK"])]
    assert acks == []
    hb = ground.recv("HEARTBEAT", 3.0, lambda m: m.get_srcSystem() == 1)
    assert not hb.base_mode & 128
    # Broadcast (0, 0) is for us.
    assert ground.command(CMD_ARM_DISARM, 1.0, target=(0, 0)).result == RESULT_ACCEPTED


def test_random_bytes_and_truncated_frames(stack, ground_factory, dialect):
    ground = ground_factory(f"udpout:127.0.0.1:{stack.gcs_port}")
    ground.connect()
    assert ground.upload(circle_items()) == MISSION_ACCEPTED
    rng = random.Random(4)
    mav = dialect.MAVLink(None, srcSystem=250, srcComponent=190)
    arm = mav.command_long_encode(1, 1, CMD_ARM_DISARM, 0, 1.0, 0, 0, 0, 0, 0, 0).pack(mav)
    clear = mav.mission_clear_all_encode(1, 1, 0).pack(mav)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as junk:
        for i in range(3000):
            kind = i % 4
            if kind == 0:
                data = random_bytes(rng, rng.randrange(0, 400))
            elif kind == 1:
                frame = arm if i % 8 == 1 else clear
                data = frame[: rng.randrange(0, len(frame))]
            elif kind == 2:
                data = bytearray(arm)
                data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
                data = bytes(data)
            else:
                data = b"\xfd" + random_bytes(rng, rng.randrange(0, 300))
            junk.sendto(data, stack.gcs_addr)
    time.sleep(0.5)
    assert stack.alive()
    hb = ground.recv("HEARTBEAT", 3.0, lambda m: m.get_srcSystem() == 1)
    assert not hb.base_mode & 128, "junk armed the vehicle"
    assert len(ground.download()) == 2, "junk changed the mission"


def test_example_script_runs_to_completion(stack):
    result = subprocess.run(
        [sys.executable, str(REPO / "examples" / "circle_mission.py"),
         "--connect", f"udpout:127.0.0.1:{stack.gcs_port}", "--turns", "0.05",
         "--timeout", "60", "--print-every", "1"],
        capture_output=True, text=True, timeout=120,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    out = result.stdout
    assert "identical, bit for bit" in out
    assert "s=(" in out and "k=(" in out, out  # controller state printed
    assert "disarmed" in out and "mission complete" in out, out


def test_local_waypoints_with_legacy_mission_item(stack, ground_factory):
    """Old pymavlink scripts send MISSION_ITEM (float x/y): accepted and flown."""
    ground = ground_factory(f"udpout:127.0.0.1:{stack.gcs_port}")
    ground.connect()
    ground.mav.mission_count_send(1, 1, 2, 0)
    for _ in range(2):
        req = ground.recv("MISSION_REQUEST_INT", 3.0)
        north, east = [(0.0, 104.0), (-3.0, 104.0)][req.seq]
        ground.mav.mission_item_send(1, 1, req.seq, FRAME_LOCAL_NED, 16, 0, 1,
                                     0, 0, 0, float("nan"), north, east, 0.0, 0)
    assert ground.recv("MISSION_ACK", 3.0).type == MISSION_ACCEPTED
    back = ground.download()
    assert [(b.x, b.y) for b in back] == [(0, 1_040_000), (-30_000, 1_040_000)]
    assert ground.command(CMD_ARM_DISARM, 1.0).result == RESULT_ACCEPTED
    assert ground.command(CMD_MISSION_START).result == RESULT_ACCEPTED
    ground.recv("MISSION_ITEM_REACHED", 60.0, lambda m: m.seq == 1)
    pos = ground.recv("LOCAL_POSITION_NED", 2.0)
    assert math.hypot(pos.x + 3.0, pos.y - 104.0) < 0.5, (pos.x, pos.y)


def test_arming_is_refused_during_a_failsafe(tmp_path, ground_factory):
    """`serve` with no plant behind it: the loss-of-state failsafe trips (CRITICAL in the
    heartbeat), and arming is refused with a reason, until state returns."""
    from conftest import BIN, SCENARIO

    gcs_port, plant_port = free_udp_port(), free_udp_port()
    config = tmp_path / "serve.toml"
    config.write_text(
        f'scenario = "{SCENARIO}"\n'
        "[vehicle_link]\n"
        f'plant = "127.0.0.1:{plant_port}"\n'
        'bind = "127.0.0.1:0"\n'
        "state_timeout_s = 0.3\n"
        "[start]\narmed = false\nmode = \"manual\"\n"
        "[gcs]\n"
        f'listen = "127.0.0.1:{gcs_port}"\n'
    )
    proc = subprocess.Popen([str(BIN), "serve", "--config", str(config)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        ground = ground_factory(f"udpout:127.0.0.1:{gcs_port}")
        deadline = time.monotonic() + 10
        heartbeat = None
        while time.monotonic() < deadline:
            ground.hello()
            try:
                heartbeat = ground.recv("HEARTBEAT", 1.0, lambda m: m.get_srcSystem() == 1)
            except TimeoutError:
                continue
            if heartbeat.system_status == 5:  # MAV_STATE_CRITICAL: a failsafe is active
                break
        assert heartbeat is not None and heartbeat.system_status == 5, heartbeat
        assert heartbeat.base_mode & 128 == 0  # not armed
        ack = ground.command(CMD_ARM_DISARM, 1.0)
        assert ack.result in (1, 2), ack  # TEMPORARILY_REJECTED or DENIED
        ground.recv("STATUSTEXT", 2.0, lambda m: "failsafe" in m.text.lower())
        # Still disarmed afterwards.
        heartbeat = ground.recv("HEARTBEAT", 3.0, lambda m: m.get_srcSystem() == 1)
        assert heartbeat.base_mode & 128 == 0
    finally:
        proc.terminate()
        proc.wait(5)


def test_mission_start_while_flying_joins_from_the_current_motion(stack, ground_factory):
    """MISSION_START during the mission restarts it from item 0; on the circle it is flying the
    vehicle enters it at its current speed: it does not brake to a standstill."""
    ground = ground_factory(f"udpout:127.0.0.1:{stack.gcs_port}")
    ground.connect()
    assert ground.upload(circle_items(turns=0.6)) == MISSION_ACCEPTED
    assert ground.command(CMD_ARM_DISARM, 1.0).result == RESULT_ACCEPTED
    assert ground.command(CMD_MISSION_START, 0.0, 1.0).result == RESULT_ACCEPTED

    def speed(m):
        return math.hypot(m.vx, m.vy)

    def on_the_circle(m):
        # Within 0.3 m of it and moving along it at cruise speed (not still on the transit
        # line from 10 m outside, which crosses r = 100 m radially).
        r = math.hypot(m.x, m.y)
        radial = (m.x * m.vx + m.y * m.vy) / r
        return abs(r - 100.0) < 0.3 and abs(radial) < 0.1 and speed(m) > 0.95

    ground.recv("LOCAL_POSITION_NED", 30.0, on_the_circle)
    ground.recv("LOCAL_POSITION_NED", 2.0, on_the_circle)
    assert ground.command(CMD_MISSION_START, 0.0, 1.0).result == RESULT_ACCEPTED
    after = [m for _, m in ground.collect(1.5, types=["LOCAL_POSITION_NED"])]
    assert len(after) > 5
    slowest = min(speed(m) for m in after)
    assert slowest > 0.9, f"braked to {slowest:.2f} m/s after MISSION_START"
    # And it stays on the circle (the bound is loose: a real-time run at 25x on a busy machine
    # tracks less well; the claim here is the speed).
    assert max(abs(math.hypot(m.x, m.y) - 100.0) for m in after) < 3.0
