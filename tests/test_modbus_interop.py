"""Interop: `hil emulate-plc` as its own process read and written by mbpoll (Debian), the
project's client against a libmodbus server (C, compiled here), word order included; a PLC
process killed mid-run; SIGTERM stops the emulated PLC cleanly."""

from __future__ import annotations

import json
import re
import shutil
import signal
import socket
import struct
import subprocess
import sys
from pathlib import Path

import pytest

from hil.cli import main
from hil.rig import load_rig, parse_rig
from plc_interface.link import CTRL_ENABLE, LinkLost, Setpoints, open_link

ROOT = Path(__file__).resolve().parents[1]
RIG = load_rig()


def start_emulator(fmu_path, *extra):
    """`python -m hil emulate-plc --port 0` (a free port); returns (process, url) once it serves."""
    cmd = [sys.executable, "-m", "hil", "emulate-plc", "--port", "0", "--fmu", str(fmu_path), *extra]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    line = proc.stdout.readline()
    m = re.search(r"serving (modbus-tcp://127\.0\.0\.1:(\d+)\?unit=1)", line)
    if not m:
        proc.kill()
        raise AssertionError(f"emulate-plc did not start: {line!r} {proc.stderr.read()[-2000:]}")
    return proc, m.group(1), int(m.group(2))


def stop(proc, sig=signal.SIGTERM):
    if proc.poll() is None:
        proc.send_signal(sig)
    try:
        return proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()


@pytest.fixture(scope="module")
def emulator(fmu_path, tmp_path_factory):
    # the ideal plant set: no sensor noise, so two reads of the resting plant give the same values
    rig = tmp_path_factory.mktemp("rig") / "ideal.toml"
    rig.write_text('[plant]\nset = "ideal"\n')
    proc, url, port = start_emulator(fmu_path, "--rig", str(rig))
    yield url, port
    assert stop(proc, signal.SIGTERM) == 0  # SIGTERM stops it cleanly
    assert "stopped after" in proc.stdout.read()


def mbpoll(*args) -> dict[int, str]:
    out = subprocess.run(["mbpoll", "-m", "tcp", "-a", "1", "-0", "-1", *args], capture_output=True, text=True, timeout=10)
    assert out.returncode == 0, out.stdout + out.stderr
    return {int(a): v for a, v in re.findall(r"^\[(\d+)\]:\s+(\S+)", out.stdout, re.M)}


def test_mbpoll_writes_what_the_project_reads_back(emulator):
    url, port = emulator
    out = subprocess.run(["mbpoll", "-m", "tcp", "-a", "1", "-0", "-1", "-p", str(port), "-r", "0", "-t", "4",
                          "127.0.0.1", "10000", "5000", "0", "7"], capture_output=True, text=True, timeout=10)
    assert out.returncode == 0 and "Written 4 references" in out.stdout
    link = open_link(url, RIG)
    link.open()
    try:
        assert link.read_holding() == (Setpoints(10.0, 5.0, 0), 7)
    finally:
        link.close()


def test_mbpoll_reads_the_documented_values_in_big_word_order(emulator):
    url, port = emulator
    link = open_link(url, RIG)
    link.open()
    try:
        fb = link.read()
        floats = mbpoll("-p", str(port), "-r", "0", "-c", "4", "-t", "3:float", "-B", "127.0.0.1")
        raw = mbpoll("-p", str(port), "-r", "0", "-c", "12", "-t", "3", "127.0.0.1")
        swapped = mbpoll("-p", str(port), "-r", "4", "-c", "1", "-t", "3:float", "127.0.0.1")
        fb2 = link.read()
    finally:
        link.close()
    # The plant rests (stopped): mbpoll and the project read the same values.
    names = ["hoist_speed_rpm", "crowd_speed_rpm", "hoist_force_N", "crowd_force_N"]
    for i, name in enumerate(names):
        assert float(floats[2 * i]) == pytest.approx(getattr(fb2, name), rel=1e-4, abs=1e-3)
        # mbpoll -B prints the raw words decoded high-word-first: the documented order.
        hi, lo = int(raw[2 * i]), int(raw[2 * i + 1])
        assert struct.unpack(">f", struct.pack(">HH", hi, lo))[0] == pytest.approx(float(floats[2 * i]), rel=1e-5, abs=1e-6)
    assert fb.hoist_force_N > 100  # holding the dipper: a non-zero force, so word order shows
    assert float(swapped[4]) != pytest.approx(float(floats[4]), rel=1e-3)  # little order reads garbage
    assert int(raw[8]) == fb2.status_word and int(raw[9]) == fb2.fault_code == 0


def test_emulated_plc_stops_cleanly_on_sigint(fmu_path):
    proc, url, _port = start_emulator(fmu_path)
    with open_link(url, RIG) as link:
        link.write(Setpoints(0.0, 0.0, CTRL_ENABLE))
    assert stop(proc, signal.SIGINT) == 0
    assert "stopped after" in proc.stdout.read()


def test_plc_process_killed_mid_run_is_link_lost(fmu_path):
    proc, url, _port = start_emulator(fmu_path)
    link = open_link(url, RIG)
    link.open()
    try:
        for _ in range(5):
            link.write(Setpoints(4.0, 0.0, CTRL_ENABLE))
            link.heartbeat()
            link.read()
        stop(proc, signal.SIGKILL)
        with pytest.raises(LinkLost, match="connection lost"):
            for _ in range(3):  # the first request may still find the socket half-open
                link.write(Setpoints(4.0, 0.0, CTRL_ENABLE))
                link.read()
    finally:
        link.close()


def test_link_check_cli_against_the_emulator_and_an_absent_device(emulator, capsys):
    url, _port = emulator
    assert main(["link", "check", url, "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["link"] == "modbus-tcp" and report["status"] == ["stopped", "remote"]
    assert report["read_rtt_ms"] > 0 and "fill_factor" in report["extra"]
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        free = s.getsockname()[1]
    assert main(["link", "check", f"modbus-tcp://127.0.0.1:{free}"]) == 2
    err = capsys.readouterr().err
    assert "cannot connect" in err and "Traceback" not in err


@pytest.fixture(scope="module")
def libmodbus_server(tmp_path_factory):
    exe = tmp_path_factory.mktemp("libmodbus") / "libmodbus_server"
    cc = shutil.which("gcc") or shutil.which("cc")
    assert cc, "a C compiler is needed (make test installs gcc and libmodbus-dev)"
    subprocess.run([cc, "-O1", "-o", str(exe), str(ROOT / "tests" / "data" / "libmodbus_server.c"), "-lmodbus"],
                   check=True, capture_output=True)
    return exe


@pytest.mark.parametrize("order", ["big", "little"])
def test_project_client_against_a_libmodbus_server(libmodbus_server, order):
    proc = subprocess.Popen([str(libmodbus_server), "0", order], stdout=subprocess.PIPE, text=True)
    try:
        port = int(proc.stdout.readline().split()[1])
        rig = parse_rig(f'[registers]\nword_order = "{order}"\n', "bench.toml")
        wrong = parse_rig(f'[registers]\nword_order = "{"little" if order == "big" else "big"}"\n', "bench.toml")
        with open_link(f"modbus-tcp://127.0.0.1:{port}?timeout=1", rig) as link:
            link.heartbeat()
            link.write(Setpoints(12.5, 4.0, CTRL_ENABLE))  # carries heartbeat 1
            fb = link.read()
            assert (fb.hoist_speed_rpm, fb.crowd_speed_rpm, fb.hoist_force_N, fb.crowd_force_N) == (
                1234.5, -12.25, 38760.0, 0.0625)
            assert fb.status_word == 0x21 and fb.heartbeat_echo == 1
            assert link.read_holding() == (Setpoints(12.5, 4.0, CTRL_ENABLE), 1)
        with open_link(f"modbus-tcp://127.0.0.1:{port}?timeout=1", wrong) as link:
            assert link.read().hoist_speed_rpm != 1234.5
    finally:
        proc.kill()
        proc.wait(5)
