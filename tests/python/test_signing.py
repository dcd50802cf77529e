"""MAVLink 2 signing on the GCS link, against pymavlink's own signing (the real package from
the pinned venv) and the real binary: a signed session works end to end, and every attack the
signing spec names is refused while the real key keeps working.
"""

import re
import socket
import subprocess
import time

import pytest

from conftest import (
    BIN, CMD_ARM_DISARM, CMD_MISSION_START, MISSION_ACCEPTED, RESULT_ACCEPTED, circle_items,
    free_udp_port,
)

EPOCH_2015 = 1420070400
PARAM = "CTL_LAMBDA"


def now_timestamp() -> int:
    """The signing clock: 10 µs units since 2015-01-01."""
    return int((time.time() - EPOCH_2015) * 100_000)


@pytest.fixture
def key_file(tmp_path):
    path = tmp_path / "gcs.key"
    out = subprocess.run([str(BIN), "keygen", str(path)], check=True, capture_output=True,
                         text=True)
    assert "wrote a new signing key" in out.stdout
    assert path.stat().st_mode & 0o777 == 0o600
    text = path.read_text()
    assert re.fullmatch(r"[0-9a-f]{64}\n", text), text
    # keygen never overwrites a key.
    again = subprocess.run([str(BIN), "keygen", str(path)], capture_output=True, text=True)
    assert again.returncode != 0 and "already exists" in again.stderr
    assert path.read_text() == text
    return path


def key_of(path) -> bytes:
    return bytes.fromhex(path.read_text().strip())


def signed_ground(ground_factory, stack, key, system=255, initial_timestamp=None):
    ground = ground_factory(f"udpout:127.0.0.1:{stack.gcs_port}", system=system)
    # No allow_unsigned_callback: pymavlink refuses every unsigned frame from the vehicle.
    ground.link.setup_signing(key, sign_outgoing=True, link_id=0,
                              initial_timestamp=initial_timestamp)
    return ground


def silent(ground, seconds=1.0) -> bool:
    """Nothing at all arrives (a refused sender is not even a peer)."""
    return ground.collect(seconds) == []


def stop_and_read_counters(stack) -> dict:
    stack.stop()
    log = stack.stderr_path.read_text()
    line = [l for l in log.splitlines() if "gcs link signing: accepted_signed=" in l]
    assert line, log[-2000:]
    counters = dict((k, int(v)) for k, v in re.findall(r"(\w+)=(\d+)", line[-1]))
    return counters


def param_set_frame(ground, value) -> bytes:
    """A signed PARAM_SET for PARAM as the ground would send it (its timestamp used up)."""
    msg = ground.mav.param_set_encode(1, 1, PARAM.encode(), value, 9)
    return bytes(msg.pack(ground.mav))


def test_signed_session_end_to_end(stack_factory, ground_factory, key_file):
    stack = stack_factory(extra=["--signing-key-file", str(key_file)])
    ground = signed_ground(ground_factory, stack, key_of(key_file))
    hb = ground.connect()
    assert hb.get_srcSystem() == 1
    assert ground.upload(circle_items(turns=0.3)) == MISSION_ACCEPTED
    assert len(ground.download()) == 2
    assert ground.command(CMD_ARM_DISARM, 1.0).result == RESULT_ACCEPTED
    assert ground.command(CMD_MISSION_START, 0.0, 1.0).result == RESULT_ACCEPTED
    ground.recv("HEARTBEAT", 3.0, lambda m: m.base_mode & 128)
    track = [m for _, m in ground.collect(1.5, ["LOCAL_POSITION_NED"])]
    assert len(track) > 5, len(track)
    first, later = track[0], track[-1]
    moved = ((later.x - first.x) ** 2 + (later.y - first.y) ** 2) ** 0.5
    assert moved > 0.5, f"the vehicle did not fly: moved {moved:.3f} m"
    signing = ground.mav.signing
    # Everything the vehicle sent verified with pymavlink's own check; nothing was unsigned.
    assert signing.goodsig_count > 50, signing.goodsig_count
    assert (signing.badsig_count, signing.reject_count) == (0, 0)
    counters = stop_and_read_counters(stack)
    # MISSION_COUNT, 2 items, REQUEST_LIST, 2 REQUEST_INT, MISSION_ACK, 2 commands, and every
    # HEARTBEAT the ground sent (one at connect, then one a second while it listens).
    assert counters["accepted_signed"] == 9 + ground.hellos_sent, counters
    assert counters["signed_out"] >= signing.goodsig_count, counters
    for cause in ("unsigned", "bad_signature", "replay", "stale_stream"):
        assert counters[cause] == 0, counters


def test_attacks_are_refused_and_the_real_key_keeps_working(stack_factory, ground_factory,
                                                            key_file):
    stack = stack_factory(extra=["--signing-key-file", str(key_file)])
    key = key_of(key_file)
    real = signed_ground(ground_factory, stack, key)
    real.connect()
    assert real.set_param(PARAM, 1.1).param_value == pytest.approx(1.1)

    def real_key_works(value):
        assert real.set_param(PARAM, value).param_value == pytest.approx(value)
        assert real.param(PARAM).param_value == pytest.approx(value)

    # Unsigned: not answered, not even made a peer; the vehicle stays disarmed.
    unsigned = ground_factory(f"udpout:127.0.0.1:{stack.gcs_port}", system=254)
    unsigned.hello()
    unsigned.mav.command_long_send(1, 1, CMD_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    assert silent(unsigned)
    real_key_works(1.2)
    hb = real.recv("HEARTBEAT", 3.0, lambda m: m.get_srcSystem() == 1)
    assert not hb.base_mode & 128, "an unsigned ARM armed the vehicle"

    # Wrong key, from the real ground's own stream (system 255, component 190, link 0).
    wrong = signed_ground(ground_factory, stack, bytes(32 * [0x5A]))
    wrong.hello()
    wrong.mav.param_set_send(1, 1, PARAM.encode(), 9.0, 9)
    assert silent(wrong)
    real_key_works(1.3)

    # Replay of a frame the real ground sent: from the same socket, then from another one.
    replayed = param_set_frame(real, 2.0)
    real.link.write(replayed)
    assert real.recv("PARAM_VALUE", 3.0, lambda m: m.param_id == PARAM).param_value == 2.0
    real_key_works(1.4)
    real.link.write(replayed)
    time.sleep(0.3)
    assert real.param(PARAM).param_value == pytest.approx(1.4), "same-socket replay applied"
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as other:
        other.sendto(replayed, stack.gcs_addr)
    time.sleep(0.3)
    assert real.param(PARAM).param_value == pytest.approx(1.4), "other-socket replay applied"
    real_key_works(1.5)

    # Two frames with one timestamp, both correctly signed with the real key: the second is out.
    stamp = max(real.mav.signing.timestamp, now_timestamp()) + 1000
    real.mav.signing.timestamp = stamp
    real.link.write(param_set_frame(real, 1.55))
    assert real.recv("PARAM_VALUE", 3.0, lambda m: m.param_id == PARAM).param_value == \
        pytest.approx(1.55)
    real.mav.signing.timestamp = stamp
    real.link.write(param_set_frame(real, 3.0))
    time.sleep(0.3)
    assert real.param(PARAM).param_value == pytest.approx(1.55), "same-timestamp frame applied"
    real_key_works(1.6)

    # A forged frame a day in the future on the real stream must not lock the real key out.
    forger = signed_ground(ground_factory, stack, bytes(32 * [0x33]),
                           initial_timestamp=now_timestamp() + 100_000 * 86_400)
    forger.mav.param_set_send(1, 1, PARAM.encode(), 4.0, 9)
    time.sleep(0.3)
    real_key_works(1.7)

    # The real key, but a new stream (system 250) two minutes old: refused.
    stale = signed_ground(ground_factory, stack, key, system=250,
                          initial_timestamp=now_timestamp() - 100_000 * 120)
    stale.mav.param_set_send(1, 1, PARAM.encode(), 5.0, 9)
    assert silent(stale)
    real_key_works(1.8)

    # RADIO_STATUS is accepted unsigned (radios send it on their own).
    radio = ground_factory(f"udpout:127.0.0.1:{stack.gcs_port}", system=51)
    radio.mav.radio_status_send(200, 190, 80, 60, 50, 0, 0)
    assert radio.recv("HEARTBEAT", 3.0).get_srcSystem() == 1

    counters = stop_and_read_counters(stack)
    # unsigned: hello + ARM; bad_signature: wrong key's hello + PARAM_SET, the forged one;
    # replay: same socket, other socket, same timestamp; stale: the old new stream.
    assert counters["unsigned"] == 2, counters
    assert counters["bad_signature"] == 3, counters
    assert counters["replay"] == 3, counters
    assert counters["stale_stream"] == 1, counters
    assert counters["accepted_unsigned"] == 1, counters


def test_setup_signing_only_signed_and_disarmed(stack_factory, ground_factory, key_file):
    stack = stack_factory(extra=["--signing-key-file", str(key_file)])
    old_text = key_file.read_text()
    real = signed_ground(ground_factory, stack, key_of(key_file))
    real.connect()
    new_key = bytes(range(1, 33))

    # Unsigned SETUP_SIGNING: ignored, the key file untouched.
    unsigned = ground_factory(f"udpout:127.0.0.1:{stack.gcs_port}", system=254)
    unsigned.mav.setup_signing_send(1, 1, list(new_key), now_timestamp())
    assert silent(unsigned)
    assert key_file.read_text() == old_text

    # Signed, but armed: refused with a reason.
    assert real.command(CMD_ARM_DISARM, 1.0).result == RESULT_ACCEPTED
    real.mav.setup_signing_send(1, 1, list(new_key), now_timestamp())
    real.recv("STATUSTEXT", 3.0, lambda m: "SETUP_SIGNING refused" in m.text and "armed" in m.text)
    assert key_file.read_text() == old_text
    assert real.command(CMD_ARM_DISARM, 0.0).result == RESULT_ACCEPTED

    # Signed and disarmed: the new key is stored (0600) and in use; the old one is refused.
    real.mav.setup_signing_send(1, 1, list(new_key), now_timestamp())
    time.sleep(0.5)
    assert key_file.read_text() == new_key.hex() + "\n"
    assert key_file.stat().st_mode & 0o777 == 0o600
    # The old key's request goes unanswered; what the vehicle sends no longer verifies for it.
    # First read what was sent before the switch and is still queued for us (telemetry signed
    # with the old key, more of it when the machine is busy).
    real.collect(0.3)
    real.mav.param_request_read_send(1, 1, PARAM.encode(), -1)
    assert silent(real, 0.5), "old key still answered"
    renewed = signed_ground(ground_factory, stack, new_key)
    renewed.connect()
    assert renewed.param(PARAM) is not None
    counters = stop_and_read_counters(stack)
    assert counters["setup_applied"] == 1, counters
    assert counters["setup_refused_armed"] == 1, counters
    assert counters["setup_refused_unsigned"] == 1, counters


# Ahead of the wall clock by this much (10 µs units): the vehicle's timestamp is pushed there
# by a ground station whose clock runs ahead, so that the wall clock after a restart cannot
# cover for a lost timestamp file.
AHEAD = 100_000 * 600


@pytest.mark.parametrize("delete_file", [False, True], ids=["kept", "deleted"])
def test_timestamp_survives_a_crash(stack_factory, ground_factory, key_file, delete_file):
    """The first frame after a SIGKILL and a restart is newer than the last one before it,
    even with our timestamp 10 minutes ahead of the wall clock: it comes from the lease the
    service stored ahead of use (no graceful flush on SIGKILL). With the file deleted the same
    check sees the first frame fall back to the wall clock, behind the last: the check can fail.
    """
    extra = ["--signing-key-file", str(key_file)]
    stack = stack_factory(extra=extra)
    ahead = signed_ground(ground_factory, stack, key_of(key_file),
                          initial_timestamp=now_timestamp() + AHEAD)
    ahead.connect()
    ahead.collect(0.5)
    last = ahead.mav.signing.stream_timestamps[(0, 1, 1)]
    assert last > now_timestamp() + AHEAD // 2, "the vehicle's timestamp did not follow"
    stack.proc.kill()
    stack.proc.wait(5)
    stored_path = key_file.parent / (key_file.name + ".timestamp")
    stored = int(stored_path.read_text().split()[2])
    # A lease renewed when the timestamp jumped: past the last use, by at most a lease (30 s).
    assert last < stored <= last + 100_000 * 30, (stored, last)
    assert stored_path.stat().st_mode & 0o777 == 0o600
    if delete_file:
        stored_path.unlink()

    # The restarted service sends its HEARTBEAT to a listening ground before it hears any
    # frame (which would move its timestamp): the first one shows where it started.
    port = free_udp_port()
    listener = ground_factory(f"udpin:127.0.0.1:{port}")
    listener.link.setup_signing(key_of(key_file), sign_outgoing=False, link_id=0,
                                initial_timestamp=now_timestamp())
    stack_factory(targets=[f"127.0.0.1:{port}"], extra=extra)
    listener.recv("HEARTBEAT", 5.0, lambda m: m.get_srcSystem() == 1)
    first = listener.mav.signing.stream_timestamps[(0, 1, 1)]
    if delete_file:
        assert first < last, (first, last)
    else:
        assert first > last, (first, last)
