"""The examples in docs/ run as written: each block is read from its document and run in a
fresh interpreter of the pinned venv, against the real binary, so an example cannot drift from
what works.
"""

import os
import pathlib
import re
import subprocess
import sys

from conftest import BIN, REPO

SIGNING_DOC = REPO / "docs" / "signing-and-logs.md"


def python_block_after(doc: pathlib.Path, marker: str) -> str:
    """The first ```python block of `doc` after the line containing `marker`."""
    text = doc.read_text()
    start = text.index(marker)
    found = re.search(r"```python\n(.*?)```", text[start:], re.S)
    assert found, f"no python block after {marker!r} in {doc}"
    return found.group(1)


def test_the_pymavlink_signing_example_works_as_written(stack_factory, tmp_path):
    key = tmp_path / "gcs.key"
    subprocess.run([str(BIN), "keygen", str(key)], check=True, capture_output=True)
    stack = stack_factory(extra=["--signing-key-file", str(key)])
    code = python_block_after(SIGNING_DOC, "A ground station uses the same key.")
    assert "127.0.0.1:14560" in code, code
    code = code.replace("127.0.0.1:14560", f"127.0.0.1:{stack.gcs_port}")
    # As a user's shell has it: no MAVLINK20 unless the example sets it.
    env = {name: value for name, value in os.environ.items() if name != "MAVLINK20"}
    run = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "signed HEARTBEAT from system 1" in run.stdout, run.stdout + run.stderr
    stack.stop()
    log = stack.stderr_path.read_text()
    line = [l for l in log.splitlines() if "gcs link signing: accepted_signed=" in l]
    assert line, log[-2000:]
    counters = dict((k, int(v)) for k, v in re.findall(r"(\w+)=(\d+)", line[-1]))
    assert counters["accepted_signed"] >= 1, line[-1]
    assert counters["unsigned"] == 0, line[-1]
