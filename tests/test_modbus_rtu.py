"""Modbus RTU over a pty pair (socat): the emulated PLC serves RTU on one end, the project's
RTU link and mbpoll talk on the other. A pty ignores baud rate and parity; framing, CRC, unit id
and timing are real."""

from __future__ import annotations

import re
import shutil
import signal
import subprocess
import sys
import time

import pytest

from hil.rig import load_rig, parse_rig
from plc_interface.emulated_plc import EmulatedPLC
from plc_interface.fmu_link import fmu_fault_mask, fmu_plant_factory
from plc_interface.link import STATUS_READY, STATUS_STOPPED, LinkError, Setpoints, open_link
from plc_interface.modbus_link import LinkUnreachable, ModbusRtuLink, WrongUnitId

RIG = load_rig()
IDEAL = parse_rig('[plant]\nset = "ideal"\n')  # a plant without sensor noise: the resting values are stable


@pytest.fixture
def pty_pair(tmp_path):
    socat = shutil.which("socat")
    assert socat, "socat is needed (make test installs it)"
    a, b = tmp_path / "ttyPLC", tmp_path / "ttyBench"
    proc = subprocess.Popen([socat, f"pty,raw,echo=0,link={a}", f"pty,raw,echo=0,link={b}"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 5
    while not (a.exists() and b.exists()):
        assert time.monotonic() < deadline and proc.poll() is None, "socat did not create the pty pair"
        time.sleep(0.02)
    yield str(a), str(b)
    proc.terminate()
    proc.wait(5)


@pytest.fixture
def rtu_plc(pty_pair, fmu_path):
    plc_end, bench_end = pty_pair
    plc = EmulatedPLC(RIG, fmu_plant_factory(IDEAL, str(fmu_path), None, None), rtu_port=plc_end,
                      plant_fault_mask=fmu_fault_mask()).start()
    yield plc, bench_end
    plc.stop()


def test_rtu_link_writes_and_reads_the_emulated_plc(rtu_plc):
    plc, tty = rtu_plc
    link = open_link(f"modbus-rtu://{tty}?baud=19200&parity=N&timeout=0.5", RIG)
    assert isinstance(link, ModbusRtuLink) and link.port == tty
    with link:
        for _ in range(5):
            link.write(Setpoints(6.0, 3.0, 0))  # stopped: the plant rests on its brakes
            link.heartbeat()
            fb = link.read()
            time.sleep(0.01)
        assert fb.status_word & STATUS_STOPPED and not fb.status_word & STATUS_READY and fb.fault_code == 0
        assert link.read_holding() == (Setpoints(6.0, 3.0, 0), link._heartbeat - 1)
        assert fb.hoist_force_N == pytest.approx(plc.last_scan.feedback.hoist_force_N, rel=1e-3)
        assert fb.hoist_force_N > 100
    # RTU and TCP serve one register image.
    with open_link(plc.url, RIG) as tcp:
        assert tcp.read_holding()[0] == Setpoints(0.0, 0.0, 8)  # the RTU link's stop() on exit


def test_mbpoll_over_rtu_against_hil_emulate_plc_rtu(pty_pair, fmu_path):
    plc_end, bench_end = pty_pair
    proc = subprocess.Popen([sys.executable, "-m", "hil", "emulate-plc", "--port", "0", "--rtu", plc_end,
                             "--fmu", str(fmu_path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        m = re.search(r"serving (modbus-tcp://[^\s;]+) and Modbus RTU on " + re.escape(plc_end), line)
        assert m, line + proc.stderr.read()
        out = subprocess.run(["mbpoll", "-m", "rtu", "-b", "19200", "-P", "none", "-a", "1", "-0", "-1", "-r", "0",
                              "-t", "4", bench_end, "7000", "3000", "0", "42"], capture_output=True, text=True, timeout=10)
        assert out.returncode == 0, out.stdout + out.stderr
        out = subprocess.run(["mbpoll", "-m", "rtu", "-b", "19200", "-P", "none", "-a", "1", "-0", "-1", "-r", "8",
                              "-c", "3", "-t", "3", bench_end], capture_output=True, text=True, timeout=10)
        assert out.returncode == 0, out.stdout + out.stderr
        regs = {int(a): int(v) for a, v in re.findall(r"^\[(\d+)\]:\s+(\S+)", out.stdout, re.M)}
        link = open_link(m.group(1), RIG)
        link.open()  # the same registers over TCP
        try:
            assert link.read_holding() == (Setpoints(7.0, 3.0, 0), 42)
            fb = link.read()
        finally:
            link.close()
        assert regs == {8: fb.status_word, 9: 0, 10: 42}
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(10) == 0


def test_rtu_wrong_unit_and_missing_port(rtu_plc, tmp_path):
    _plc, tty = rtu_plc
    with pytest.raises(WrongUnitId, match="unit 9"):
        open_link(f"modbus-rtu://{tty}?unit=9&timeout=0.3", RIG).open()
    with pytest.raises(LinkUnreachable, match="no such serial port"):
        open_link(f"modbus-rtu://{tmp_path}/ttyNone", RIG).open()


@pytest.mark.parametrize("url, message", [
    ("modbus-rtu:///dev/ttyX?parity=Q", "parity"),
    ("modbus-rtu:///dev/ttyX?baud=fast", "baud"),
    ("modbus-rtu:///dev/ttyX?speed=9600", "unknown option"),
    ("modbus-tcp://127.0.0.1:502?unit=300", "unit=300 is outside 0..255"),
    ("modbus-tcp://:502", "no host"),
    ("modbus-tcp://127.0.0.1:502?timeout=soon", "timeout='soon' is not a number"),
])
def test_bad_link_urls_are_named(url, message):
    with pytest.raises(LinkError, match=message):
        open_link(url, RIG)


# Options outside their bounds: each refused before anything opens, one line naming the option
# (these used to hang, give tracebacks, or silently become port 502).
@pytest.mark.parametrize("url, message", [
    ("modbus-tcp://127.0.0.1:502?retries=1000000", r"retries=1000000 is outside 0\.\.10"),
    ("modbus-tcp://127.0.0.1:502?retries=-1", r"retries=-1 is outside"),
    ("modbus-tcp://127.0.0.1:502?timeout=nan", r"timeout=nan is outside 0\.001\.\.60 s"),
    ("modbus-tcp://127.0.0.1:502?timeout=inf", r"timeout=inf is outside"),
    ("modbus-tcp://127.0.0.1:502?timeout=1e308", r"timeout=1e308 is outside"),
    ("modbus-tcp://127.0.0.1:502?timeout=0", r"timeout=0 is outside"),
    ("modbus-tcp://[::1:502", r"not a valid URL .*IPv6"),
    ("modbus-tcp://127.0.0.1:0", r"port 0 is outside 1\.\.65535"),
    ("modbus-tcp://127.0.0.1:99999", r"not a valid URL"),
    ("modbus-tcp://127.0.0.1:http", r"not a valid URL"),
    ("modbus-rtu:///dev/null?baud=0", r"baud=0 is outside 50\.\.4e\+06 bit/s"),
    ("modbus-rtu:///dev/null?baud=-9600", r"baud=-9600 is outside"),
    ("modbus-rtu:///dev/null?stopbits=3", r"stopbits=3 is outside 1\.\.2"),
    ("modbus-rtu:///dev/null?unit=1.5", r"unit='1\.5' is not an integer"),
])
def test_link_url_options_out_of_bounds_are_one_line_errors(url, message):
    with pytest.raises(LinkError, match=message) as info:
        open_link(url, RIG)
    assert "\n" not in str(info.value)


def test_cli_prints_the_bounded_option_without_a_traceback(capsys):
    from hil.cli import main

    # Refused when the URL is parsed, before any connection (it used to retry a million times).
    assert main(["link", "check", "modbus-tcp://127.0.0.1:502?retries=1000000"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "retries=1000000" in err and "Traceback" not in err
