"""The GCS link driven by MAVSDK 4.x (the native binding), unmodified, against the real binary.

MAVSDK listens on its own port (`udpin://`) and the stack pushes to it (`--gcs-target`), or
MAVSDK sends first (`udpout://`). A pymavlink ground station watches alongside, which is also
two ground stations served at once, each in its own mode numbering by default (MAVSDK, system
245, PX4's layout; pymavlink, system 255, ArduSub's numbers).
"""

import importlib.metadata
import math
import time

import mavsdk
from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action import Action
from mavsdk.plugins.mission import Mission, MissionItem as PlanItem, MissionPlan
from mavsdk.plugins.mission_raw import MissionItem, MissionRaw
from mavsdk.plugins.param import Param, ParamError
from mavsdk.plugins.telemetry import FlightMode, Telemetry

from conftest import ORIGIN, free_udp_port
from test_pymavlink import fly_and_record, radial_rms_after_capture

import pytest


def test_clients_are_the_pinned_ones():
    assert importlib.metadata.version("mavsdk") == "4.1.0"
    assert importlib.metadata.version("pymavlink") == "2.4.50"
    assert mavsdk.Mavsdk is not None


@pytest.fixture
def mavsdk_factory():
    instances = []

    def connect(url, timeout=10.0):
        instance = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        instances.append(instance)
        assert int(instance.add_any_connection(url)) == 0  # SUCCESS
        system = instance.first_autopilot(timeout)
        assert system is not None, f"MAVSDK found no autopilot on {url}"
        deadline = time.monotonic() + timeout
        while not system.is_connected() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert system.is_connected()
        return system

    yield connect
    for instance in instances:
        instance.destroy()


def mavsdk_stack(stack_factory, extra=()):
    port = free_udp_port()
    stack = stack_factory(targets=[f"127.0.0.1:{port}"], extra=extra)
    return stack, f"udpin://127.0.0.1:{port}"


def wait_flight_mode(telemetry, mode, timeout=5.0):
    deadline = time.monotonic() + timeout
    while telemetry.flight_mode() != mode:
        assert time.monotonic() < deadline, (telemetry.flight_mode(), mode)
        time.sleep(0.05)


# Our modes in PX4's custom_mode layout (main mode in byte 2, sub mode in byte 3).
PX4_MANUAL, PX4_HOLD, PX4_MISSION = 0x0001_0000, 0x0304_0000, 0x0404_0000
# And in ArduSub's numbering (MANUAL, POSHOLD, AUTO).
ARDUSUB_MANUAL, ARDUSUB_POSHOLD, ARDUSUB_AUTO = 19, 16, 3


def test_mavsdk_names_each_mode_by_default(stack_factory, mavsdk_factory, ground_factory):
    """The default numbering is per ground station: MAVSDK (system 245) gets PX4's layout and
    its telemetry names every mode, while the pymavlink watcher (system 255) on the same
    service gets ArduSub's numbers and sets modes in them."""
    stack, url = mavsdk_stack(stack_factory)
    system = mavsdk_factory(url)
    telemetry = Telemetry(system)
    watcher = ground_factory(f"udpout:127.0.0.1:{stack.gcs_port}")
    assert watcher.connect().custom_mode == ARDUSUB_MANUAL
    wait_flight_mode(telemetry, FlightMode.MANUAL)
    MissionRaw(system).upload_mission(raw_circle(turns=0.3))
    action = Action(system)
    action.arm()
    # Set by MAVSDK.
    action.hold()
    wait_flight_mode(telemetry, FlightMode.HOLD)
    MissionRaw(system).start_mission()
    wait_flight_mode(telemetry, FlightMode.MISSION)
    # Set by the other ground station in its own numbers: DO_SET_MODE and SET_MODE.
    assert watcher.command(176, 1.0, ARDUSUB_MANUAL, 0.0).result == 0
    wait_flight_mode(telemetry, FlightMode.MANUAL)
    assert watcher.command(176, 1.0, ARDUSUB_POSHOLD, 0.0).result == 0
    wait_flight_mode(telemetry, FlightMode.HOLD)
    watcher.mav.set_mode_send(1, 1, ARDUSUB_AUTO)
    assert watcher.recv("COMMAND_ACK", 3.0, lambda m: m.command == 176).result == 0
    wait_flight_mode(telemetry, FlightMode.MISSION)
    assert watcher.recv("HEARTBEAT", 3.0, lambda m: m.get_srcSystem() == 1).custom_mode == ARDUSUB_AUTO
    # PX4's values mean nothing in the watcher's numbering: refused with a reason, mode kept.
    watcher.mav.set_mode_send(1, 1, PX4_MANUAL)
    assert watcher.recv("COMMAND_ACK", 3.0, lambda m: m.command == 176).result == 2  # DENIED
    watcher.recv("STATUSTEXT", 3.0, lambda m: "not a mode of ours" in m.text)
    assert telemetry.flight_mode() == FlightMode.MISSION
    action.disarm()


def wait_both(telemetry, watcher, mavsdk_mode, pymavlink_name, timeout=5.0):
    """MAVSDK's telemetry and pymavlink's `flightmode` (from the HEARTBEATs each receives) name
    the vehicle's mode."""
    wait_flight_mode(telemetry, mavsdk_mode, timeout)
    watcher.recv("HEARTBEAT", timeout,
                 lambda m: m.get_srcSystem() == 1 and watcher.link.flightmode == pymavlink_name)


def test_mavsdk_and_pymavlink_name_the_mode_side_by_side(stack_factory, mavsdk_factory, ground_factory):
    """Both ground stations send first (udpout), to one service at once; each names every mode
    whoever set it: MAVSDK's Hold is pymavlink's POSHOLD, Mission its AUTO."""
    stack = stack_factory()
    system = mavsdk_factory(f"udpout://127.0.0.1:{stack.gcs_port}")
    telemetry = Telemetry(system)
    watcher = ground_factory(f"udpout:127.0.0.1:{stack.gcs_port}")
    watcher.connect()
    wait_both(telemetry, watcher, FlightMode.MANUAL, "MANUAL")
    raw = MissionRaw(system)
    raw.upload_mission(raw_circle(turns=0.3))
    action = Action(system)
    action.arm()
    action.hold()
    wait_both(telemetry, watcher, FlightMode.HOLD, "POSHOLD")
    watcher.link.set_mode("AUTO")  # pymavlink by name: DO_SET_MODE(1, 3, 0)
    wait_both(telemetry, watcher, FlightMode.MISSION, "AUTO")
    watcher.link.set_mode("MANUAL")
    wait_both(telemetry, watcher, FlightMode.MANUAL, "MANUAL")
    raw.start_mission()
    wait_both(telemetry, watcher, FlightMode.MISSION, "AUTO")
    raw.pause_mission()
    wait_both(telemetry, watcher, FlightMode.HOLD, "POSHOLD")
    watcher.link.set_mode("POSHOLD")  # already there: accepted, nothing changes
    ack = watcher.recv("COMMAND_ACK", 3.0, lambda m: m.command == 176)
    assert ack.result == 0
    assert telemetry.flight_mode() == FlightMode.HOLD
    action.disarm()


def test_mavsdk_reports_each_mode_with_px4_mode_numbers(stack_factory, mavsdk_factory, ground_factory):
    """Forced PX4 numbering: every ground station, the pymavlink watcher included, gets PX4's
    layout and is read in it."""
    stack, url = mavsdk_stack(stack_factory, extra=["--gcs-mode-numbers", "px4"])
    system = mavsdk_factory(url)
    telemetry = Telemetry(system)
    watcher = ground_factory(f"udpout:127.0.0.1:{stack.gcs_port}")
    assert watcher.connect().custom_mode == PX4_MANUAL
    wait_flight_mode(telemetry, FlightMode.MANUAL)
    MissionRaw(system).upload_mission(raw_circle(turns=0.3))
    action = Action(system)
    action.arm()
    # Set by MAVSDK.
    action.hold()
    wait_flight_mode(telemetry, FlightMode.HOLD)
    MissionRaw(system).start_mission()
    wait_flight_mode(telemetry, FlightMode.MISSION)
    # Set by another ground station, in PX4's numbers: DO_SET_MODE pairs and SET_MODE.
    assert watcher.command(176, 1.0, 1.0, 0.0).result == 0
    wait_flight_mode(telemetry, FlightMode.MANUAL)
    assert watcher.command(176, 1.0, 4.0, 3.0).result == 0
    wait_flight_mode(telemetry, FlightMode.HOLD)
    watcher.mav.set_mode_send(1, 1, PX4_MISSION)
    assert watcher.recv("COMMAND_ACK", 3.0, lambda m: m.command == 176).result == 0
    wait_flight_mode(telemetry, FlightMode.MISSION)
    assert watcher.recv("HEARTBEAT", 3.0, lambda m: m.get_srcSystem() == 1).custom_mode == PX4_MISSION
    # ArduSub's numbers mean nothing in this numbering: refused with a reason, mode unchanged.
    ack = watcher.command(176, 1.0, 3.0, 0.0)
    assert ack.result == 2  # DENIED
    watcher.recv("STATUSTEXT", 3.0, lambda m: "not a mode of ours" in m.text)
    assert telemetry.flight_mode() == FlightMode.MISSION
    action.disarm()


def test_mavsdk_sets_but_cannot_name_forced_ardusub_numbers(stack_factory, mavsdk_factory, ground_factory):
    """Forced ArduSub numbering (`--gcs-mode-numbers ardusub`): MAVSDK decodes a generic
    autopilot's custom_mode as PX4's, so its telemetry names none of our modes; its hold and
    mission commands (PX4 pairs) still work, as HEARTBEAT shows."""
    stack, url = mavsdk_stack(stack_factory, extra=["--gcs-mode-numbers", "ardusub"])
    system = mavsdk_factory(url)
    telemetry = Telemetry(system)
    watcher = ground_factory(f"udpout:127.0.0.1:{stack.gcs_port}")
    assert watcher.connect().custom_mode == ARDUSUB_MANUAL
    Action(system).arm()
    Action(system).hold()
    watcher.recv("HEARTBEAT", 3.0, lambda m: m.custom_mode == ARDUSUB_POSHOLD)
    assert telemetry.flight_mode() == FlightMode.UNKNOWN
    Action(system).disarm()


def test_mavsdk_connects_both_ways(stack_factory, mavsdk_factory):
    stack, url = mavsdk_stack(stack_factory)
    pushed = mavsdk_factory(url)
    assert pushed.get_system_id() == 1
    assert int(pushed.autopilot_type()) == 3, pushed.autopilot_type()  # generic
    sending = mavsdk_factory(f"udpout://127.0.0.1:{stack.gcs_port}")
    assert sending.is_connected()
    # Still connected after more than MAVSDK's 3 s heartbeat timeout.
    time.sleep(3.5)
    assert pushed.is_connected() and sending.is_connected()


def raw_circle(turns, radius=-100.0):
    nan = float("nan")
    return [
        MissionItem(0, 2, 178, 1, 1, 1.0, 1.0, -1.0, 0.0, 0, 0, nan, 0),
        MissionItem(1, 1, 18, 0, 1, turns, 0.0, radius, nan, 0, 0, 0.0, 0),
    ]


def bits(value):
    import struct

    return struct.pack("<f", value)


def test_mission_raw_circle_with_do_set_mode(stack_factory, mavsdk_factory, ground_factory):
    stack, url = mavsdk_stack(stack_factory)
    system = mavsdk_factory(url)
    watcher = ground_factory(f"udpout:127.0.0.1:{stack.gcs_port}")
    watcher.connect()
    raw = MissionRaw(system)
    items = raw_circle(turns=0.3)
    raw.upload_mission(items)
    back = raw.download_mission()
    assert len(back) == 2
    for sent, got in zip(items, back):
        for field in ("param1", "param2", "param3", "param4", "z"):
            assert bits(getattr(sent, field)) == bits(getattr(got, field)), field
        assert (sent.command, sent.frame, sent.x, sent.y) == (got.command, got.frame, got.x, got.y)
    assert math.isnan(back[1].param4)
    Action(system).arm()
    raw.start_mission()  # DO_SET_MODE 4 / 4, with MAVSDK's idea of the armed bit in p1
    hb = watcher.recv("HEARTBEAT", 3.0, lambda m: m.custom_mode == 3)  # AUTO
    assert hb.base_mode & 128
    samples = fly_and_record(watcher, last_seq=1, timeout=60)
    rms, n = radial_rms_after_capture(samples, (0.0, 0.0), 100.0)
    print(f"circle: radial error rms {rms:.4f} m over {n} samples")
    # Measured 0.014-0.015 m, as in test_pymavlink.py: a 3x regression fails.
    assert n > 50 and rms < 0.045, (n, rms)
    Action(system).disarm()


def test_mission_plugin_waypoints(stack_factory, mavsdk_factory, ground_factory):
    stack, url = mavsdk_stack(stack_factory)
    system = mavsdk_factory(url)
    watcher = ground_factory(f"udpout:127.0.0.1:{stack.gcs_port}")
    watcher.connect()
    # The vehicle starts at (0, 110) m from the origin: two waypoints a few metres away.
    lat0, lon0 = ORIGIN
    per_m_lat = 1.0 / 111_319.49
    per_m_lon = per_m_lat / math.cos(math.radians(lat0))

    def at(north, east, speed):
        return PlanItem(latitude_deg=lat0 + north * per_m_lat, longitude_deg=lon0 + east * per_m_lon,
                        relative_altitude_m=0.0, speed_m_s=speed, is_fly_through=True,
                        acceptance_radius_m=0.5)

    mission = Mission(system)
    mission.upload_mission(MissionPlan([at(4.0, 110.0, 1.0), at(4.0, 106.0, 0.8)]))
    downloaded = mission.download_mission()
    assert len(downloaded.mission_items) == 2
    Action(system).arm()
    mission.start_mission()
    deadline = time.monotonic() + 60
    while not mission.is_mission_finished():
        assert time.monotonic() < deadline, "mission did not finish"
        time.sleep(0.2)
    # Skip what queued up while we polled MAVSDK: the last position is the current one.
    pos = watcher.collect(0.5, types=["LOCAL_POSITION_NED"])[-1][1]
    assert math.hypot(pos.x - 4.0, pos.y - 106.0) < 0.5, (pos.x, pos.y)


def test_mavsdk_parameters(stack_factory, mavsdk_factory, ground_factory):
    stack, url = mavsdk_stack(stack_factory)
    system = mavsdk_factory(url)
    param = Param(system)
    everything = param.get_all_params()
    # Every parameter is REAL32, integer-valued ones with integral values.
    assert not everything.int_params, [p.name for p in everything.int_params]
    names = {p.name for p in everything.float_params}
    assert {"CTL_KIND", "CTL_SWITCHING", "CTL_GAMMA", "CTL_ALPHA", "TEL_LPOS_HZ"} <= names
    assert param.get_param_float("CTL_GAMMA") == 400.0
    param.set_param_float("CTL_GAMMA", 250.0)
    assert param.get_param_float("CTL_GAMMA") == 250.0
    assert param.get_param_float("CTL_KIND") == 0.0
    param.set_param_float("CTL_KIND", 2.0)  # pid
    assert param.get_param_float("CTL_KIND") == 2.0
    with pytest.raises(ParamError):
        param.set_param_float("CTL_ALPHA", 1.5)
    assert abs(param.get_param_float("CTL_ALPHA") - 0.99) < 1e-6
    # The change reaches the controller-state message.
    watcher = ground_factory(f"udpout:127.0.0.1:{stack.gcs_port}")
    watcher.connect()
    Action(system).arm()
    watcher.command(176, 1.0, 4.0, 3.0)  # HOLD, so that the controller steps
    watcher.recv("AUV_CONTROLLER_STATE", 3.0, lambda m: m.controller == 2)
