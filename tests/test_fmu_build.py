"""The ShovelDrive FMU as a standard FMI 2.0 co-simulation FMU: build, description, exports,
call sequences, instances."""

from __future__ import annotations

import ctypes
import re
import subprocess
import zipfile

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.fmi2 import FMU2Slave
from fmpy.validation import validate_fmu
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fmu.build import ensure_fmu, fmi2_include_dir
from fmu.plant import OUTPUT_NAMES, PlantError, ShovelPlant
from fmu.variables import variable_table
from hil.rig import load_rig, parse_rig

FMI_ERROR = 3


def test_fmpy_validate_reports_no_problems(fmu_path):
    assert validate_fmu(str(fmu_path)) == []


def test_binary_exports_exactly_the_fmi2_functions(fmu_path, tmp_path):
    with zipfile.ZipFile(fmu_path) as z:
        z.extract("binaries/linux64/ShovelDrive.so", tmp_path)
    nm = subprocess.run(["nm", "-D", "--defined-only", str(tmp_path / "binaries/linux64/ShovelDrive.so")],
                        capture_output=True, text=True, check=True).stdout
    names = {line.split()[-1] for line in nm.splitlines() if line.strip() and line.split()[-2] in "TtDdBbRr"}
    names = {n for n in names if not n.startswith("_")}
    assert names and all(n.startswith("fmi2") for n in names), sorted(n for n in names if not n.startswith("fmi2"))
    wanted = {n for n in dir(FMU2Slave) if n.startswith("fmi2")}
    assert wanted <= names


def test_fmu_ships_sources_that_compile_on_their_own(fmu_path, tmp_path):
    with zipfile.ZipFile(fmu_path) as z:
        members = set(z.namelist())
        z.extractall(tmp_path)
    assert {"modelDescription.xml", "sources/model.c", "sources/fmi_core.c", "sources/fmi2Functions.c",
            "sources/model.h", "sources/fmi_core.h", "sources/shovel_variables.h",
            "binaries/linux64/ShovelDrive.so"} <= members
    md = read_model_description(str(fmu_path))
    listed = [f for b in md.buildConfigurations for fs in b.sourceFileSets for f in fs.sourceFiles]
    assert listed == ["model.c", "fmi_core.c", "fmi2Functions.c"]
    sources = [str(tmp_path / "sources" / f) for f in listed]
    out = tmp_path / "rebuilt.so"
    subprocess.run(["gcc", "-std=gnu99", "-shared", "-fPIC", f"-I{fmi2_include_dir()}", *sources, "-o", str(out), "-lm"],
                   check=True, capture_output=True)
    assert out.stat().st_size > 0


def test_model_description_and_c_header_agree_with_the_variable_table(fmu_path):
    table = variable_table()
    md = read_model_description(str(fmu_path))
    got = [(v.name, v.type, v.causality, v.valueReference) for v in md.modelVariables]
    assert got == [(v.name, v.type, v.causality, v.vr) for v in table]
    starts = {v.name: v.start for v in md.modelVariables}
    for v in table:
        if v.start is not None and v.type == "Real":
            assert float(starts[v.name]) == pytest.approx(v.start, rel=1e-15), v.name
    with zipfile.ZipFile(fmu_path) as z:
        header = z.read("sources/shovel_variables.h").decode()
    defines = dict(re.findall(r"#define ([RIB]_\w+) (\d+)\n", header))
    prefix = {"Real": "R_", "Integer": "I_", "Boolean": "B_"}
    assert {f"{prefix[v.type]}{v.name}": str(v.vr) for v in table} == {
        k: val for k, val in defines.items() if not k.endswith(("_START", "_NAME"))}
    assert md.guid in header


def test_status_bits_agree_between_c_and_python(fmu_path):
    # one table (fmu.variables.STATUS_BITS) makes both the header's ST_* and fmu.plant.StatusBit
    from fmu import plant
    from fmu.build import C_DIR

    with zipfile.ZipFile(fmu_path) as z:
        header = z.read("sources/shovel_variables.h").decode()
    c_bits = {name: 1 << int(bit) for name, bit in re.findall(r"#define ST_(\w+) \(1u << (\d+)\)", header)}
    assert c_bits == {name.upper(): bit for name, bit in plant.STATUS_BITS.items()}
    assert all(getattr(plant, name) == bit == plant.StatusBit[name] for name, bit in c_bits.items())
    assert len(c_bits) >= 15
    # no second, hand-written copy of the bits in the C sources
    assert not any(re.search(r"#define ST_\w+\s+\(1u <<", (C_DIR / f).read_text()) for f in ("model.h", "model.c"))


def test_parameter_defaults_are_the_embedded_rig(fmu_path):
    rig = load_rig()
    starts = {v.name: v.start for v in read_model_description(str(fmu_path)).modelVariables}
    assert float(starts["hoist_gear_ratio"]) == rig.drives.hoist.gear_ratio
    assert float(starts["crowd_radius_m"]) == rig.drives.crowd.radius_m
    assert float(starts["K1_Pa"]) == rig.material.K1_Pa
    assert float(starts["deadband_rpm"]) == rig.signal.deadband_rpm
    assert float(starts["internal_step_s"]) == rig.fmu.internal_step_s
    assert float(starts["L_m2_m"]) == rig.structure.L_m2_m
    assert starts["signal_4_20mA"] in ("false", False)


def test_simulate_fmu_runs_it_end_to_end(fmu_path):
    t = np.arange(0.0, 2.0001, 0.01)
    signals = np.zeros(len(t), dtype=[("time", float), ("hoist_setpoint_mA", float),
                                      ("crowd_setpoint_mA", float), ("enable", bool)])
    signals["time"] = t
    signals["hoist_setpoint_mA"] = np.where(t >= 0.2, 6.0, 0.0)
    signals["crowd_setpoint_mA"] = np.where(t >= 0.4, 4.0, 0.0)
    signals["enable"] = True
    res = simulate_fmu(str(fmu_path), stop_time=2.0, output_interval=0.01, input=signals,
                       output=["hoist_speed_rpm", "crowd_speed_rpm", "hoist_force_N", "status_word"])
    assert len(res) == len(t)
    sig = load_rig().signal  # the FMU's defaults are the embedded rig's (machine plant: noise, encoder)
    assert res["hoist_speed_rpm"][-1] == pytest.approx(6.0 / 20.0 * sig.hoist_full_scale_rpm, rel=0.02)
    assert res["crowd_speed_rpm"][-1] == pytest.approx(4.0 / 20.0 * sig.crowd_full_scale_rpm, rel=0.02)
    assert np.all(res["hoist_force_N"] > 0)


class Raw:
    """The FMU's shared library called directly, to check behaviour that fmpy's wrapper hides."""

    def __init__(self, fmu_path, tmp_path):
        from fmpy import extract
        from fmpy.fmi2 import defaultCallbacks

        self.dir = extract(str(fmu_path), unzipdir=str(tmp_path / "raw"))
        self.md = read_model_description(str(fmu_path))
        self.lib = ctypes.CDLL(f"{self.dir}/binaries/linux64/ShovelDrive.so")
        self.cb = defaultCallbacks
        self.lib.fmi2Instantiate.restype = ctypes.c_void_p
        self.lib.fmi2Instantiate.argtypes = [ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p,
                                             ctypes.c_void_p, ctypes.c_int, ctypes.c_int]
        self.lib.fmi2DoStep.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int]
        self.lib.fmi2FreeInstance.argtypes = [ctypes.c_void_p]
        for f in ("fmi2EnterInitializationMode", "fmi2ExitInitializationMode", "fmi2Terminate", "fmi2Reset"):
            getattr(self.lib, f).argtypes = [ctypes.c_void_p]
        for f in ("fmi2SetReal", "fmi2GetReal"):
            getattr(self.lib, f).argtypes = [ctypes.c_void_p, ctypes.POINTER(ctypes.c_uint), ctypes.c_size_t,
                                             ctypes.POINTER(ctypes.c_double)]
        for f in ("fmi2SetInteger", "fmi2GetInteger", "fmi2SetBoolean", "fmi2GetBoolean"):
            getattr(self.lib, f).argtypes = [ctypes.c_void_p, ctypes.POINTER(ctypes.c_uint), ctypes.c_size_t,
                                             ctypes.POINTER(ctypes.c_int)]
        self.lib.fmi2SetupExperiment.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_double, ctypes.c_double,
                                                 ctypes.c_int, ctypes.c_double]
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}

    def instantiate(self, guid=None, kind=1):
        return self.lib.fmi2Instantiate(b"raw", kind, (guid or self.md.guid).encode(), b"file:///tmp",
                                        ctypes.byref(self.cb), 0, 0)

    def set_real(self, c, name, value):
        return self.lib.fmi2SetReal(c, (ctypes.c_uint * 1)(self.vr[name]), 1, (ctypes.c_double * 1)(value))


def test_bad_call_sequences_return_an_error_and_do_not_crash(fmu_path, tmp_path):
    raw = Raw(fmu_path, tmp_path)
    assert raw.instantiate(guid="{00000000-0000-0000-0000-000000000000}") is None
    assert raw.instantiate(kind=0) is None  # model exchange is not offered
    c = raw.instantiate()
    assert c
    try:
        lib = raw.lib
        assert lib.fmi2DoStep(c, 0.0, 0.01, 1) == FMI_ERROR  # before initialisation
        assert lib.fmi2ExitInitializationMode(c) == FMI_ERROR  # not in initialisation mode
        assert raw.set_real(c, "hoist_speed_rpm", 1.0) == FMI_ERROR  # an output
        assert lib.fmi2EnterInitializationMode(c) == 0
        assert lib.fmi2ExitInitializationMode(c) == 0
        assert raw.set_real(c, "hoist_gear_ratio", 10.0) == FMI_ERROR  # fixed parameter after init
        assert raw.set_real(c, "hoist_setpoint_mA", 5.0) == 0  # inputs may change while stepping
        assert lib.fmi2DoStep(c, 0.0, 0.0105, 1) == FMI_ERROR  # not a multiple of 1 ms
        assert lib.fmi2DoStep(c, 0.5, 0.01, 1) == FMI_ERROR  # communication point is not the FMU's time
        assert lib.fmi2DoStep(c, 0.0, 0.01, 1) == 0
        assert lib.fmi2DoStep(c, 0.01, 0.02, 1) == 0  # variable multiples are fine
        assert lib.fmi2EnterInitializationMode(c) == FMI_ERROR
        v = (ctypes.c_double * 1)()
        assert lib.fmi2GetReal(c, (ctypes.c_uint * 1)(10**6), 1, v) == FMI_ERROR  # unknown reference
        assert lib.fmi2Terminate(c) == 0
        assert lib.fmi2DoStep(c, 0.03, 0.01, 1) == FMI_ERROR  # after terminate
        assert lib.fmi2Reset(c) == 0 and lib.fmi2EnterInitializationMode(c) == 0
    finally:
        raw.lib.fmi2FreeInstance(c)


def _run(fmu_path, rig, n=150, **kw):
    with ShovelPlant(fmu_path, rig, **kw) as p:
        return p.run(np.full(n, 8.0), np.full(n, 6.0))


def test_two_instances_with_different_parameters_are_independent(fmu_path):
    rig_a = load_rig()
    rig_b = parse_rig("[drives.hoist]\ngear_ratio = 40.0\n[drives.crowd]\nspeed_loop_bandwidth_rad_s = 8.0\n")
    solo_a, solo_b = _run(fmu_path, rig_a), _run(fmu_path, rig_b)
    with ShovelPlant(fmu_path, rig_a, instance_name="a") as a, ShovelPlant(fmu_path, rig_b, instance_name="b") as b:
        a.set_inputs(8.0, 6.0)
        b.set_inputs(8.0, 6.0)
        rows_a, rows_b = [], []
        for _ in range(150):  # interleaved in one process
            rows_a.append(a.step()["hoist_force_N"])
            rows_b.append(b.step()["hoist_force_N"])
    np.testing.assert_array_equal(rows_a, solo_a["hoist_force_N"])
    np.testing.assert_array_equal(rows_b, solo_b["hoist_force_N"])
    assert np.abs(solo_a["hoist_force_N"] - solo_b["hoist_force_N"]).max() > 100.0
    assert np.abs(solo_a["crowd_speed_rpm"] - solo_b["crowd_speed_rpm"]).max() > 10.0


def test_plant_outputs_carry_the_contract_names(fmu_path):
    with ShovelPlant(fmu_path, load_rig()) as p:
        p.set_inputs(4.0, 4.0)
        out = p.step()
        assert p.outputs is out and p.time_s == pytest.approx(0.01)
        for name in OUTPUT_NAMES:
            assert isinstance(out[name], float if name != "status_word" else int)
        assert out.r_m == out["r_m"]


def test_communication_step_must_be_a_multiple_of_the_internal_step(fmu_path):
    with pytest.raises(PlantError, match="multiple"):
        ShovelPlant(fmu_path, load_rig(), step_s=0.0125 / 10)


def test_ensure_fmu_rebuilds_only_when_sources_change(tmp_path):
    first = ensure_fmu(tmp_path)
    stamp = first.stat().st_mtime_ns
    assert ensure_fmu(tmp_path).stat().st_mtime_ns == stamp
    (tmp_path / "ShovelDrive.fmu.sha256").write_text("stale\n")
    assert ensure_fmu(tmp_path).stat().st_mtime_ns != stamp


def test_hil_fmu_build_prints_the_path_last(tmp_path, capsys):
    from hil.cli import main

    assert main(["fmu", "build", "--out", str(tmp_path)]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert last.endswith("ShovelDrive.fmu") and validate_fmu(last) == []


@pytest.fixture(scope="module")
def raw_lib(fmu_path, tmp_path_factory):
    return Raw(fmu_path, tmp_path_factory.mktemp("raw"))


_REAL = st.sampled_from([0.0, 1.0, -1.0, 5.0, 25.0, 1e-6, 1e9, float("nan"), float("inf"), -float("inf")])
_OPS = st.lists(st.one_of(
    st.tuples(st.sampled_from(["enter", "exit", "terminate", "reset", "setup"])),
    st.tuples(st.just("step"), st.sampled_from([0.0, 0.01, 0.5, -1.0, float("nan")]),
              st.sampled_from([0.01, 0.0105, 0.0, -0.01, 1.0, float("nan"), 1e-12])),
    st.tuples(st.just("set_real"), st.integers(0, 200), _REAL),
    st.tuples(st.just("get_real"), st.integers(0, 200)),
    st.tuples(st.just("set_int"), st.integers(0, 5), st.sampled_from([0, 3, 10, 11, -1, 2**31 - 1])),
    st.tuples(st.just("set_bool"), st.integers(0, 5), st.integers(0, 2)),
), max_size=25)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(ops=_OPS)
def test_any_call_sequence_returns_a_status_and_never_crashes(raw_lib, ops):
    lib = raw_lib.lib
    c = raw_lib.instantiate()
    assert c
    t = 0.0
    d = (ctypes.c_double * 1)()
    i = (ctypes.c_int * 1)()
    try:
        for op in ops:
            if op[0] == "enter":
                rc = lib.fmi2EnterInitializationMode(c)
            elif op[0] == "exit":
                rc = lib.fmi2ExitInitializationMode(c)
            elif op[0] == "terminate":
                rc = lib.fmi2Terminate(c)
            elif op[0] == "reset":
                rc = lib.fmi2Reset(c)
                t = 0.0
            elif op[0] == "setup":
                rc = lib.fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0)
            elif op[0] == "step":
                rc = lib.fmi2DoStep(c, t + op[1], op[2], 1)
                if rc == 0:
                    t += op[2]
            elif op[0] == "set_real":
                d[0] = op[2]
                rc = lib.fmi2SetReal(c, (ctypes.c_uint * 1)(op[1]), 1, d)
            elif op[0] == "get_real":
                rc = lib.fmi2GetReal(c, (ctypes.c_uint * 1)(op[1]), 1, d)
            elif op[0] == "set_int":
                i[0] = op[2]
                rc = lib.fmi2SetInteger(c, (ctypes.c_uint * 1)(op[1]), 1, i)
            else:
                i[0] = op[2]
                rc = lib.fmi2SetBoolean(c, (ctypes.c_uint * 1)(op[1]), 1, i)
            assert rc in (0, 3), (op, rc)
    finally:
        lib.fmi2FreeInstance(c)


def test_two_instances_of_one_loaded_library_do_not_share_state(raw_lib):
    """Both instances live in the same shared object (one dlopen): no global state between them."""
    lib, vr = raw_lib.lib, raw_lib.vr
    outs = (ctypes.c_uint * 2)(vr["hoist_speed_rpm"], vr["hoist_force_N"])

    def start(gear_ratio):
        c = raw_lib.instantiate()
        assert lib.fmi2EnterInitializationMode(c) == 0
        assert raw_lib.set_real(c, "hoist_gear_ratio", gear_ratio) == 0
        assert lib.fmi2ExitInitializationMode(c) == 0
        assert raw_lib.set_real(c, "hoist_setpoint_mA", 8.0) == 0
        return c

    def step(c, k):
        assert lib.fmi2DoStep(c, k * 0.01, 0.01, 1) == 0
        v = (ctypes.c_double * 2)()
        assert lib.fmi2GetReal(c, outs, 2, v) == 0
        return tuple(v)

    solo = {}
    for g in (60.0, 40.0):
        c = start(g)
        solo[g] = [step(c, k) for k in range(100)]
        lib.fmi2FreeInstance(c)
    a, b = start(60.0), start(40.0)
    try:
        both = [(step(a, k), step(b, k)) for k in range(100)]
    finally:
        lib.fmi2FreeInstance(a)
        lib.fmi2FreeInstance(b)
    assert [x for x, _ in both] == solo[60.0]
    assert [y for _, y in both] == solo[40.0]
    assert solo[60.0] != solo[40.0]


def _tampered_fmu(fmu_path, tmp_path, name, change):
    out = tmp_path / name
    with zipfile.ZipFile(fmu_path) as src, zipfile.ZipFile(out, "w") as dst:
        for item in src.infolist():
            dst.writestr(item, change(item.filename, src.read(item.filename)))
    return out


def test_an_fmu_that_cannot_be_loaded_or_instantiated_raises_a_plant_error(fmu_path, tmp_path):
    import os

    rig = load_rig()
    junk = _tampered_fmu(fmu_path, tmp_path, "junk.fmu",
                         lambda n, b: b"not a shared library" if n.endswith(".so") else b)
    cwd = os.getcwd()
    with pytest.raises(PlantError, match="could not be loaded and instantiated"):
        ShovelPlant(junk, rig)
    assert os.getcwd() == cwd  # not left in the removed extraction directory
    md = read_model_description(str(fmu_path))
    other = "{00000000-0000-0000-0000-000000000001}"
    wrong_guid = _tampered_fmu(fmu_path, tmp_path, "guid.fmu",
                               lambda n, b: b.replace(md.guid.encode(), other.encode()) if n == "modelDescription.xml" else b)
    with pytest.raises(PlantError, match="GUID"):  # the FMU's own message reaches the user
        ShovelPlant(wrong_guid, rig)


def test_hil_fmu_validate_names_a_file_that_is_not_an_fmu(fmu_path, tmp_path, capsys):
    from hil.cli import main

    assert main(["fmu", "validate", str(fmu_path)]) == 0
    junk = tmp_path / "junk.fmu"
    junk.write_text("not a zip archive")
    assert main(["fmu", "validate", str(junk)]) == 2
    assert f"{junk}: not a readable FMU" in capsys.readouterr().err
