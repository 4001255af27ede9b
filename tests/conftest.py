"""Shared fixtures. `fmu_path`: the ShovelDrive FMU, built once per test session into a temporary
directory by the same function `hil fmu build` uses (fmu.build.build_fmu). `block_spill`: a
SpillDir whose columns are read back 16 samples at a time and refuse to be read whole."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def fmu_path(tmp_path_factory):
    from fmu.build import build_fmu

    return build_fmu(tmp_path_factory.mktemp("fmu"))


@pytest.fixture(scope="session")
def core_plc_exe(tmp_path_factory):
    """tests/data/core_plc.c compiled: an independent PLC on libmodbus (C) that serves only the
    core map, in a layout given on its command line (see the file's header)."""
    import shutil
    import subprocess
    from pathlib import Path

    exe = tmp_path_factory.mktemp("core_plc") / "core_plc"
    cc = shutil.which("gcc") or shutil.which("cc")
    assert cc, "a C compiler is needed (make sysdeps installs gcc and libmodbus-dev)"
    src = Path(__file__).parent / "data" / "core_plc.c"
    subprocess.run([cc, "-O1", "-o", str(exe), str(src), "-lmodbus", "-lm"], check=True, capture_output=True)
    return exe


@pytest.fixture
def core_plc(core_plc_exe):
    """Start the independent PLC: `core_plc(*options)` -> its port; stopped by its PID afterwards."""
    import subprocess

    procs = []

    def start(*options: str) -> int:
        proc = subprocess.Popen([str(core_plc_exe), "0", *options], stdout=subprocess.PIPE, text=True)
        procs.append(proc)
        return int(proc.stdout.readline().split()[1])

    yield start
    for proc in procs:
        proc.kill()
        proc.wait(5)


@pytest.fixture
def block_spill(monkeypatch):
    """Spilled columns read back in blocks of 16 samples, and a block column that refuses to be
    read whole (np.asarray of it raises): the streamed path must read a block at a time."""
    from logs import columns

    monkeypatch.setattr(columns, "BLOCK", 16)

    def refuse(self, *args, **kwargs):
        raise AssertionError(f"{self!r} read whole into memory")

    monkeypatch.setattr(columns.BlockColumn, "__array__", refuse, raising=False)
    spill = columns.SpillDir()
    yield spill
    spill.close()
