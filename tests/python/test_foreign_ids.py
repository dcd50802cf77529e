"""The ArduPilot message ids our dialect does not define (`dialects/src/foreign.rs`), checked
against the pinned pymavlink's own ardupilotmega dialect: every id ArduSub may send that is not
ours is in the table with the CRC extra byte pymavlink uses, and nothing else is.

`python tests/python/test_foreign_ids.py --write` regenerates the table from the pinned pymavlink.
"""

import pathlib
import re
import sys

from pymavlink.dialects.v20 import ardupilotmega

REPO = pathlib.Path(__file__).resolve().parents[2]
TABLE = REPO / "dialects" / "src" / "foreign.rs"
HEADER = """//! Message ids of the ArduPilot dialect (`ardupilotmega.xml` and the dialects it includes)
//! that ours does not define, with each one's CRC extra byte: enough to check a frame's CRC, and
//! so to tell a valid frame of ArduSub's own messages (SIMSTATE, AHRS2, EKF_STATUS_REPORT, ...)
//! from noise. Such a frame is counted as another dialect's (`not_ours`), never as garbled
//! bytes, and is not decoded.
//!
//! Generated from the pinned pymavlink's `dialects/v20/ardupilotmega` by
//! `python tests/python/test_foreign_ids.py --write`; that test fails when the two disagree.

/// (message id, CRC extra, name), sorted by id.
pub const FOREIGN_MESSAGES: &[(u32, u8, &str)] = &[
"""


def our_ids():
    ids = set()
    for name in ["common.xml", "standard.xml", "minimal.xml", "auvpilot.xml"]:
        text = (REPO / "dialects" / name).read_text()
        ids |= {int(i) for i in re.findall(r'<message id="(\d+)"', text)}
    return ids


def foreign_rows():
    ours = our_ids()
    return sorted(
        (m.id, m.crc_extra, m.msgname)
        for m in ardupilotmega.mavlink_map.values()
        if m.id not in ours
    )


def render(rows):
    body = "".join(f'    ({i}, {crc}, "{name}"),\n' for i, crc, name in rows)
    return HEADER + body + "];\n"


def committed_rows():
    text = TABLE.read_text()
    return [
        (int(i), int(crc), name)
        for i, crc, name in re.findall(r'\((\d+), (\d+), "(\w+)"\)', text)
    ]


def test_the_foreign_table_is_pymavlinks_ardupilotmega_less_ours():
    rows = foreign_rows()
    # ArduSub's own messages on its default link are among them.
    names = {name for _, _, name in rows}
    assert {"AHRS", "AHRS2", "SIMSTATE", "EKF_STATUS_REPORT", "MEMINFO", "RANGEFINDER"} <= names
    # ...and none of common.xml's, which ours decodes.
    assert not {"VFR_HUD", "ATTITUDE", "HEARTBEAT"} & names
    assert committed_rows() == rows, "run: python tests/python/test_foreign_ids.py --write"
    assert TABLE.read_text() == render(rows)


if __name__ == "__main__" and sys.argv[1:] == ["--write"]:
    TABLE.write_text(render(foreign_rows()))
