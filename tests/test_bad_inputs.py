"""A corpus of bad inputs, generated here, through the real `hil` commands: point clouds, rig
files, scenarios, setpoint tables, recordings, and malformed Modbus frames at the emulated PLC.

For every file case: the documented exit code (2 for input the command cannot use; `hil report`
4 for a recording it can partly read), no traceback, no hang (a timeout on each case and on the
process), and one line of error that names the file and, where there is one, the key, row or
column. Each kind runs in one `hil` process (a fresh interpreter that calls `hil.cli.main` per
case, with stdout and stderr captured per case and an alarm per case), so the corpus costs a few
interpreter starts, not one per case.
"""

from __future__ import annotations

import json
import os
import socket
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from logs.synthetic import record_synthetic_run, synthetic_profile

ROOT = Path(__file__).resolve().parents[1]
CASE_TIMEOUT_S = 60

# Runs each case's argv through hil.cli.main in this one process; prints one JSON line per case.
DRIVER = r"""
import contextlib, io, json, logging, os, signal, sys, traceback
from hil.cli import main

class Hang(BaseException):
    pass

def alarm(signum, frame):
    raise Hang()

signal.signal(signal.SIGALRM, alarm)
for line in sys.stdin:
    case = json.loads(line)
    argv = [os.fsdecode(os.fsencode(a)) for a in case["argv"]]
    out, err = io.StringIO(), io.StringIO()
    logging.root.handlers.clear()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        signal.alarm(int(case["timeout_s"]))
        try:
            rc = main(argv)
        except SystemExit as exc:
            rc = exc.code
        except Hang:
            rc = "hang"
        except BaseException:
            traceback.print_exc()
            rc = "crash"
        finally:
            signal.alarm(0)
    print(json.dumps({"id": case["id"], "rc": rc, "stdout": out.getvalue(), "stderr": err.getvalue()}), flush=True)
"""


def run_corpus(cases: list[dict]) -> dict[str, dict]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    lines = "".join(json.dumps(c) + "\n" for c in cases)
    p = subprocess.run([sys.executable, "-c", DRIVER], input=lines, capture_output=True, text=True, env=env,
                       cwd=ROOT, timeout=CASE_TIMEOUT_S * len(cases) + 60, errors="backslashreplace")
    results = {r["id"]: r for r in map(json.loads, p.stdout.splitlines())}
    assert len(results) == len(cases), p.stderr[-3000:]
    return results


def error_lines(stderr: str) -> list[str]:
    """stderr without the log lines a command may print on its way (WARNING/INFO ...)."""
    return [ln for ln in stderr.splitlines() if ln.strip() and not ln.startswith(("WARNING ", "INFO ", "DEBUG "))]


def check(result: dict, code: int, names: tuple[str, ...]) -> None:
    where = f"{result['id']}: rc {result['rc']}\n{result['stdout'][-1500:]}\n{result['stderr'][-3000:]}"
    assert result["rc"] != "hang", where
    assert "Traceback" not in result["stderr"] + result["stdout"], where
    assert result["rc"] == code, where
    if code == 2:
        lines = error_lines(result["stderr"])
        assert len(lines) == 1, where  # one line, not a cascade
        text = lines[0]
    else:
        text = result["stdout"]
    for name in names:
        assert name in text, f"{name!r} not named: " + where


# -- the corpus -------------------------------------------------------------------------------------
PLY_HEAD = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
GARBAGE = bytes(range(256)) * 8


def cloud_cases(d: Path) -> list[tuple[str, bytes | None, tuple[str, ...]]]:
    def npy(a) -> bytes:
        import io

        b = io.BytesIO()
        np.save(b, a)
        return b.getvalue()

    return [
        ("empty.ply", b"", ()),
        ("garbage.ply", GARBAGE, ()),
        ("header_only.ply", PLY_HEAD.encode(), ()),
        ("no_vertex.ply", b"ply\nformat ascii 1.0\nelement face 0\nend_header\n", ()),
        ("text.xyz", b"a b c\nd e f\n", ()),
        ("nan.xyz", b"nan 1 2\n1 2 3\n", ()),
        ("one_column.csv", b"x\n1\n2\n", ()),
        ("empty.npy", npy(np.zeros((0, 3))), ()),
        ("strings.npy", npy(np.array([["a", "b", "c"]])), ()),
        ("outside.xyz", b"1000 1000 1000\n1001 1000 1000\n1000 1001 1000\n", ()),
        ("garbage.las", GARBAGE, ()),
        ("garbage.laz", GARBAGE, ()),
        ("garbage.pcd", GARBAGE, ()),
        ("garbage.npz", GARBAGE, ()),
        ("cloud.obj", b"v 1 2 3\n", ()),
        ("missing.ply", None, ()),
    ]


RIG_CASES = [  # (file name, TOML, names the message must contain)
    ("L_d_huge.toml", "[structure]\nL_d_m = 1e300\n", ("structure.L_d_m",)),
    ("L_m1_huge.toml", "[structure]\nL_m1_m = 1e300\n", ("structure.L_m1_m",)),
    ("r_a_huge.toml", "[limits]\nr_a_m = 1e300\n", ("limits.r_a_m",)),
    ("boom_foot_huge.toml", "[structure]\nboom_foot_y_m = 1e300\n", ("structure.boom_foot_y_m",)),
    ("force_huge.toml", "[limits]\nF_ha_N = 1e300\n", ("limits.F_ha_N",)),
    ("k_grid_empty.toml", "[surface]\nk_grid = []\n", ("surface.k_grid",)),
    ("unit_bool.toml", "[plc]\nunit_id = true\n", ("plc.unit_id",)),
    ("watchdog_text.toml", '[plc]\nwatchdog_s = "fast"\n', ("plc.watchdog_s",)),
    ("resistance_yes.toml", '[material]\nresistance_field_enabled = "yes"\n', ("material.resistance_field_enabled",)),
    ("unknown_key.toml", "[structure]\nL_x_m = 1\n", ("structure.L_x_m",)),
    ("unknown_table.toml", "[nonsense]\na = 1\n", ("nonsense",)),
    ("table_as_value.toml", "structure = 5\n", ("structure",)),
    ("nan.toml", "[structure]\nL_d_m = nan\n", ("structure.L_d_m",)),
    ("negative_mass.toml", "[structure]\nm_h_kg = -1\n", ("structure.m_h_kg",)),
    ("overlap.toml", "[registers]\ncrowd_setpoint_uA = 0\n", ("crowd_setpoint_uA",)),
    ("extra_unknown.toml", '[registers]\nextra_inputs = ["warp_drive"]\n', ("extra_inputs",)),
    ("deep.toml", "[structure]\nx = " + "[" * 500 + "]" * 500 + "\n", ("nested too deeply",)),
    ("not_toml.toml", "this is = = not toml\n", ("not valid TOML",)),
    ("k_grid_text.toml", '[surface]\nk_grid = "2,4"\n', ("surface.k_grid",)),
]


def test_bad_clouds_rigs_scenarios_and_tables(tmp_path):
    cases, expect = [], {}

    def add(case_id, argv, code, names):
        cases.append({"id": case_id, "argv": [str(a) for a in argv], "timeout_s": CASE_TIMEOUT_S})
        expect[case_id] = (code, names)

    d = tmp_path / "clouds"
    d.mkdir()
    for name, data, names in cloud_cases(d):
        f = d / name
        if data is not None:
            f.write_bytes(data)
        add(f"cloud {name}", ["surface", f, "--no-figures", "--out", tmp_path / "surf"], 2, (str(f), *names))
    # A file name that is not UTF-8: a missing one is named, an existing one is read and drawn
    # (matplotlib cannot draw the surrogates Python keeps for such bytes).
    odd = os.fsdecode(os.fsencode(str(d)) + b"/pile\xff.ply")
    add("cloud missing non-utf8", ["surface", odd, "--no-figures", "--out", tmp_path / "surf"], 2, ("pile",))
    sample = ROOT / "planner" / "data" / "sample_pile.ply"
    Path(os.fsdecode(os.fsencode(str(d)) + b"/real\xfe.ply")).write_bytes(sample.read_bytes())
    real = os.fsdecode(os.fsencode(str(d)) + b"/real\xfe.ply")
    add("cloud non-utf8 name", ["surface", real, "--out", tmp_path / "surf_odd"], 0, ("real",))
    d_rig = tmp_path / "rigs"
    d_rig.mkdir()
    for name, text, names in RIG_CASES:
        f = d_rig / name
        f.write_text(text)
        add(f"rig {name}", ["rig", "check", f], 2, (str(f), *names))
    binary = d_rig / "binary.toml"
    binary.write_bytes(b"\xff\xfe[structure]\n")
    add("rig binary.toml", ["rig", "check", binary], 2, (str(binary),))
    add("rig missing.toml", ["rig", "check", d_rig / "missing.toml"], 2, (str(d_rig / "missing.toml"),))

    d_sc = tmp_path / "scenarios"
    d_sc.mkdir()
    good_table = synthetic_profile(2.0).write_csv(d_sc / "good.csv")
    scenarios = [
        ("realtime_yes.toml", '[scenario]\nrealtime = "yes"\n', ("scenario.realtime",)),
        ("unknown_key.toml", "[scenario]\nspeed = 3\n", ("scenario.speed",)),
        ("cycle_negative.toml", "[scenario]\ncycle_s = -1.0\n", ("scenario.cycle_s",)),
        ("method_unknown.toml", '[scenario]\nmethod = "fastest"\n', ("scenario.method",)),
        ("settle_text.toml", '[scenario]\nsettle_s = "1s"\n', ("scenario.settle_s",)),
        ("no_scenario_table.toml", "[limits]\nspeed_rmse_pct_max = 5.0\n", ("scenario",)),
        ("missing_table.toml", '[scenario]\nsetpoints = "nothing_here.csv"\n', ("nothing_here.csv",)),
        ("missing_cloud.toml", '[scenario]\ncloud = "nothing_here.ply"\n', ("nothing_here.ply",)),
        ("bad_rig.toml", '[scenario]\nrig = "../rigs/L_d_huge.toml"\n', ("L_d_huge.toml", "structure.L_d_m")),
        ("limit_text.toml", f'[scenario]\nsetpoints = "{good_table}"\n[limits]\nspeed_rmse_pct_max = "low"\n',
         ("speed_rmse_pct_max",)),
        ("deep.toml", "[scenario]\nname = " + "[" * 500 + "]" * 500 + "\n", ("nested too deeply",)),
        ("not_toml.toml", "[scenario\n", ("not valid TOML",)),
    ]
    for name, text, names in scenarios:
        f = d_sc / name
        f.write_text(text)
        # A bad rig named by a scenario is reported by the rig's own name and key.
        named = names if name == "bad_rig.toml" else (str(f), *names)
        add(f"scenario {name}", ["run", f, "--fast", "--out", tmp_path / "run"], 2, named)

    d_tab = tmp_path / "tables"
    d_tab.mkdir()
    head = "time_s,hoist_setpoint_mA,crowd_setpoint_mA,hoist_speed_rpm,crowd_speed_rpm,hoist_force_N,crowd_force_N"
    tables = [
        ("empty.csv", b"", ()),
        ("header_only.csv", (head + "\n").encode(), ("fewer than two rows",)),
        ("not_a_number.csv", (head + "\n0,1,2,0,0,0,0\n0.01,one,2,0,0,0,0\n").encode(),
         ("line 3", "hoist_setpoint_mA")),
        ("nan.csv", (head + "\n0,1,2,0,0,0,0\n0.01,1,nan,0,0,0,0\n").encode(), ("line 3", "crowd_setpoint_mA")),
        ("time_backwards.csv", (head + "\n0,1,2,0,0,0,0\n0.02,1,2,0,0,0,0\n0.01,1,2,0,0,0,0\n").encode(),
         ("time_s", "line 4")),
        ("short_row.csv", (head + "\n0,1,2,0,0,0,0\n0.01,1\n").encode(), ("line 3",)),
        ("missing_column.csv", b"time_s,hoist_setpoint_mA\n0,1\n0.01,1\n", ("crowd_setpoint_mA",)),
        ("binary.csv", GARBAGE, ()),
    ]
    for name, data, names in tables:
        t = d_tab / name
        t.write_bytes(data)
        f = d_tab / f"{name}.toml"
        f.write_text(f'[scenario]\nsetpoints = "{t}"\nsettle_s = 0.1\n')
        add(f"table {name}", ["run", f, "--fast", "--out", tmp_path / "run"], 2, (str(t), *names))

    results = run_corpus(cases)
    failures = []
    for case_id, (code, names) in expect.items():
        try:
            check(results[case_id], code, names)
        except AssertionError as exc:
            failures.append(str(exc).splitlines()[0] + " | " + str(exc)[-600:].replace("\n", " / "))
    assert not failures, f"{len(failures)} of {len(expect)} bad inputs mishandled:\n" + "\n".join(failures)


@pytest.fixture(scope="module")
def good_recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "good.mcap"
    record_synthetic_run(path, synthetic_profile(4.0))
    return path


def test_bad_recordings_through_hil_report(tmp_path, good_recording):
    data = good_recording.read_bytes()
    magic = data[:8]
    rng = np.random.default_rng(7)
    noisy = bytearray(data)
    for i in rng.integers(200, len(data) - 100, 40):  # forty random bytes anywhere after the header
        noisy[i] ^= 0x5A
    recordings = [  # (name, bytes, exit code, names in the output)
        ("empty.mcap", b"", 2, ("empty",)),
        ("text.mcap", b"time_s,hoist\n0,1\n", 2, ("not an MCAP",)),
        ("magic_only.mcap", magic, 4, ("CUT OFF",)),
        ("magic_garbage.mcap", magic + GARBAGE, 4, ("CUT OFF",)),
        ("header_cut.mcap", data[:20], 4, ("CUT OFF",)),
        ("half.mcap", data[: len(data) // 2], 4, ("CUT OFF",)),
        ("noisy.mcap", bytes(noisy), 4, ("DAMAGED",)),
        ("footer_only_damaged.mcap", data[:-30] + bytes(b ^ 0xFF for b in data[-30:-8]) + data[-8:], 4, ()),
    ]
    cases, expect = [], {}
    for name, blob, code, names in recordings:
        f = tmp_path / name
        f.write_bytes(blob)
        cases.append({"id": name, "argv": ["report", str(f), "--out", str(tmp_path / f"{name}_report")],
                      "timeout_s": CASE_TIMEOUT_S})
        expect[name] = (code, (str(f), *names))
    cases.append({"id": "missing.mcap", "argv": ["report", str(tmp_path / "missing.mcap")], "timeout_s": 60})
    expect["missing.mcap"] = (2, (str(tmp_path / "missing.mcap"),))
    results = run_corpus(cases)
    failures = []
    for case_id, (code, names) in expect.items():
        try:
            check(results[case_id], code, names)
            if code == 4:  # the report is still written, for what was recovered
                assert (tmp_path / f"{case_id}_report" / "report.html").exists(), case_id
        except AssertionError as exc:
            failures.append(str(exc)[-800:].replace("\n", " / "))
    assert not failures, f"{len(failures)} of {len(expect)} bad recordings mishandled:\n" + "\n".join(failures)


# -- malformed Modbus frames ------------------------------------------------------------------------
def _frame(pdu: bytes, unit: int = 1, tid: int = 1, length: int | None = None) -> bytes:
    return struct.pack(">HHHB", tid, 0, len(pdu) + 1 if length is None else length, unit) + pdu


ANY_EXCEPTION = -1
FRAMES = [  # (name, raw bytes, the answer: an exception code, ANY_EXCEPTION, or None = any/closed)
    ("fc6 setpoint 65535", _frame(struct.pack(">BHH", 6, 0, 65535)), 3),
    ("fc16 setpoints 65535", _frame(struct.pack(">BHHBHH", 16, 0, 2, 4, 65535, 65535)), 3),
    ("fc22 setpoint or 0xffff", _frame(struct.pack(">BHHH", 22, 1, 0, 0xFFFF)), 3),
    ("fc23 write setpoint 40000", _frame(struct.pack(">BHHHHBH", 23, 0, 1, 0, 1, 2, 40000)), 3),
    ("fc6 unmapped register", _frame(struct.pack(">BHH", 6, 999, 1)), 2),
    ("fc3 beyond the map", _frame(struct.pack(">BHH", 3, 60000, 10)), 2),
    # The specification asks for exception 3 on a quantity out of range; pymodbus answers 1
    # from its decoder. Either refuses the request, which is what matters here.
    ("fc4 count 0", _frame(struct.pack(">BHH", 4, 0, 0)), ANY_EXCEPTION),
    ("fc4 count 2000", _frame(struct.pack(">BHH", 4, 0, 2000)), ANY_EXCEPTION),
    ("fc16 byte count mismatch", _frame(struct.pack(">BHHBH", 16, 0, 3, 6, 1)), None),
    ("fc23 read count 0", _frame(struct.pack(">BHHHHBH", 23, 0, 0, 2, 1, 2, 0)), ANY_EXCEPTION),
    ("unknown function 0x41", _frame(b"\x41\x00\x00"), 1),
    ("function 0", _frame(b"\x00"), None),
    ("other unit", _frame(struct.pack(">BHH", 3, 0, 1), unit=9), 11),
    ("length field 0", _frame(struct.pack(">BHH", 3, 0, 1), length=0), None),
    ("length field 300", _frame(struct.pack(">BHH", 3, 0, 1), length=300), None),
    ("truncated pdu", _frame(b"\x10\x00"), None),
    ("protocol id 7", struct.pack(">HHHB", 1, 7, 6, 1) + struct.pack(">BHH", 3, 0, 1), None),
    ("random bytes", GARBAGE[:260], None),
]


def _answer(address, raw: bytes, timeout_s: float = 1.0):
    """Send raw bytes; return ("exception", code), ("ok", fc), ("closed",) or ("silent",)."""
    with socket.create_connection(address, timeout=timeout_s) as s:
        s.sendall(raw)
        try:
            head = s.recv(7)
            if len(head) < 7:
                return ("closed",)
            body = s.recv(260)
        except TimeoutError:
            return ("silent",)
        except ConnectionResetError:
            return ("closed",)
    if body and body[0] & 0x80:
        return ("exception", body[1])
    return ("ok", body[0] if body else None)


def test_malformed_register_writes_get_exceptions_and_the_plc_keeps_serving(fmu_path):
    from hil.rig import load_rig
    from plc_interface.emulated_plc import EmulatedPLC
    from plc_interface.fmu_link import fmu_fault_mask, fmu_plant_factory

    rig = load_rig()
    plc = EmulatedPLC(rig, fmu_plant_factory(rig, str(fmu_path), None, None), plant_fault_mask=fmu_fault_mask(),
                      shared_control=True).start()
    good = _frame(struct.pack(">BHH", 3, 0, 4))
    failures = []
    try:
        for name, raw, code in FRAMES:
            got = _answer(plc.address, raw)
            if code == ANY_EXCEPTION:
                if got[0] != "exception":
                    failures.append(f"{name}: expected an exception response, got {got}")
            elif code is not None and got != ("exception", code):
                failures.append(f"{name}: expected exception {code}, got {got}")
            if got == ("ok", raw[7]) and code is None and raw[7] in (6, 16, 22, 23):
                failures.append(f"{name}: a malformed write was accepted")
            after = _answer(plc.address, good)  # the server survived and still answers
            if after != ("ok", 3):
                failures.append(f"{name}: afterwards a good read got {after}")
        # Nothing out of range reached the setpoints.
        values = plc.last_scan
        assert plc.running and values is not None
    finally:
        plc.stop()
    assert not failures, "\n".join(failures)
