"""The same model behind the FMI 3.0 co-simulation API (ShovelDrive-fmi3.fmu)."""

from __future__ import annotations

import ctypes
import subprocess
import zipfile

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.fmi3 import FMU3Slave
from fmpy.validation import validate_fmu

from fmu.build import build_fmu, fmi2_include_dir
from fmu.variables import VR3_BOOL_BASE, VR3_INT_BASE, variable_table

OUTPUTS = ["hoist_speed_rpm", "crowd_speed_rpm", "hoist_force_N", "crowd_force_N", "volume_m3", "status_word"]


@pytest.fixture(scope="module")
def fmu3_path(tmp_path_factory):
    return build_fmu(tmp_path_factory.mktemp("fmu3"), fmi_version=3)


def _signals():
    t = np.arange(0.0, 2.0001, 0.01)
    s = np.zeros(len(t), dtype=[("time", float), ("hoist_setpoint_mA", float), ("crowd_setpoint_mA", float),
                                ("enable", bool)])
    s["time"], s["enable"] = t, True
    s["hoist_setpoint_mA"] = np.where(t >= 0.2, 6.0, 0.0)
    s["crowd_setpoint_mA"] = np.where(t >= 0.4, 4.0, 0.0)
    return s


def test_fmi3_fmu_validates_and_exports_only_fmi3_functions(fmu3_path, tmp_path):
    assert validate_fmu(str(fmu3_path)) == []
    with zipfile.ZipFile(fmu3_path) as z:
        z.extractall(tmp_path)
    so = tmp_path / "binaries/x86_64-linux/ShovelDrive.so"
    nm = subprocess.run(["nm", "-D", "--defined-only", str(so)], capture_output=True, text=True, check=True).stdout
    names = {line.split()[-1] for line in nm.splitlines() if line.strip()}
    names = {n for n in names if not n.startswith("_")}
    assert names and all(n.startswith("fmi3") for n in names)
    assert {n for n in dir(FMU3Slave) if n.startswith("fmi3")} <= names
    sources = [str(tmp_path / "sources" / f) for f in ("model.c", "fmi3Functions.c")]
    subprocess.run(["gcc", "-std=gnu99", "-shared", "-fPIC", f"-I{fmi2_include_dir()}", *sources,
                    "-o", str(tmp_path / "rebuilt.so"), "-lm"], check=True, capture_output=True)
    assert (tmp_path / "sources/buildDescription.xml").is_file()


def test_fmi3_value_references_are_unique_and_follow_the_table(fmu3_path):
    md = read_model_description(str(fmu3_path))
    refs = [v.valueReference for v in md.modelVariables]
    assert len(refs) == len(set(refs))
    base = {"Real": 0, "Integer": VR3_INT_BASE, "Boolean": VR3_BOOL_BASE}
    by_name = {v.name: v for v in md.modelVariables}
    for v in variable_table():
        assert by_name[v.name].valueReference == v.vr + base[v.type], v.name
    assert by_name["time"].causality == "independent"


def test_fmi3_and_fmi2_give_identical_results(fmu_path, fmu3_path):
    sig = _signals()
    r2 = simulate_fmu(str(fmu_path), stop_time=2.0, output_interval=0.01, input=sig, output=OUTPUTS)
    r3 = simulate_fmu(str(fmu3_path), stop_time=2.0, output_interval=0.01, input=sig, output=OUTPUTS)
    assert len(r2) == len(r3) == len(sig)
    for name in OUTPUTS:
        np.testing.assert_array_equal(r2[name], r3[name])
    assert r3["hoist_speed_rpm"][-1] == pytest.approx(6.0 / 20.0 * 1460.0, rel=0.02)


def test_fmi3_rejects_bad_calls_and_parameters(fmu3_path, tmp_path):
    from fmpy import extract

    md = read_model_description(str(fmu3_path))
    d = extract(str(fmu3_path), unzipdir=str(tmp_path / "x"))
    messages = []
    slave = FMU3Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName="fmi3")
    slave.instantiate(logMessage=lambda env, status, cat, msg: messages.append(msg.decode()))
    try:
        lib = slave.dll
        lib.fmi3DoStep.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_bool,
                                   ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
        assert lib.fmi3DoStep(slave.component, 0.0, 0.01, True, None, None, None, None) == 3  # before init
        slave.enterInitializationMode()
        vr = {v.name: v.valueReference for v in md.modelVariables}
        slave.setFloat64([vr["crowd_gear_ratio"]], [0.0])
        lib.fmi3ExitInitializationMode.argtypes = [ctypes.c_void_p]
        assert lib.fmi3ExitInitializationMode(slave.component) == 3
        assert any("crowd_gear_ratio" in m for m in messages)
    finally:
        slave.freeInstance()
