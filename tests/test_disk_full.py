"""A disk that fills up during `hil run`: one line naming the recording, no traceback, exit 2,
and what reached the disk is readable as a cut-off recording. The full disk is injected at the
recorder's file layer (a file object that raises ENOSPC once a byte budget is spent), in the
real `hil` process; by hand the same was seen on a real full tmpfs (docs/recording.md)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from logs.reader import read_recording
from logs.synthetic import synthetic_profile

ROOT = Path(__file__).resolve().parents[1]

# Runs `hil run` with logs.recorder's open() replaced by one whose files fail with ENOSPC after
# BUDGET bytes, as a full disk does (the kernel writes what fits, then refuses).
SCRIPT = """
import builtins, errno, os, sys
import logs.recorder as recorder

BUDGET = int(sys.argv[1])

class FullDisk:
    def __init__(self, f):
        self._f, self._left = f, BUDGET
    def write(self, data):
        if len(data) > self._left:
            self._f.write(bytes(data[: self._left]))
            self._left = 0
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self._left -= len(data)
        return self._f.write(data)
    def __getattr__(self, name):
        return getattr(self._f, name)

def full_open(path, mode="r", *a, **k):
    f = builtins.open(path, mode, *a, **k)
    return FullDisk(f) if "w" in mode else f

recorder.open = full_open
from hil.cli import main
sys.exit(main(sys.argv[2:]))
"""


@pytest.mark.parametrize("budget", [100, 150_000], ids=["at-open", "mid-run"])
def test_a_full_disk_during_a_run_is_one_line_and_leaves_a_readable_recording(tmp_path, budget):
    # A setpoint table instead of planning the pile: the disk is the point, not the planner.
    table = synthetic_profile(8.0).write_csv(tmp_path / "setpoints.csv")
    scenario = tmp_path / "scenario.toml"
    scenario.write_text(f'[scenario]\nsetpoints = "{table}"\nsettle_s = 0.2\n')
    out = tmp_path / "run"
    p = subprocess.run([sys.executable, "-c", SCRIPT, str(budget), "run", str(scenario), "--fast", "--out", str(out)],
                       capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert p.returncode == 2, p.stdout + p.stderr
    # The table has no plan.json beside it: that warning is expected, anything else is not.
    lines = [ln for ln in p.stderr.splitlines() if ln.strip() and "no plan.json beside it" not in ln]
    assert "Traceback" not in p.stderr
    assert len(lines) == 1, p.stderr
    assert str(out / "run.mcap") in lines[0] and "No space left on device" in lines[0]
    mcap = out / "run.mcap"
    if budget > 1000:  # the header fitted: the rest is a cut-off recording
        rec = read_recording(mcap)
        assert rec.truncated and not rec.damage
        if budget == 300_000:
            assert rec.count("/feedback") > 0  # the cycles that reached the disk
