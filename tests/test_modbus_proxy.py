"""The Modbus fault proxy between a bench and a PLC (all on 127.0.0.1): frames pass unchanged,
each bus fault does what it says to the requests it is limited to, its timeline starts at the
bench's first run write, and a proxy that makes a run late stops it safely."""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from pymodbus.client import ModbusTcpClient

from hil.faults import unguarded_plc_kwargs
from hil.rig import parse_rig
from hil.runner import Runner
from hil.supervision import LATE
from plc_interface.link import CTRL_ENABLE, CTRL_RUN, open_link
from plc_interface.modbus_proxy import BusFault, ModbusProxy, ProxyError
from tests.test_runner import Events, profile


@pytest.fixture(scope="module")
def rig():
    # The PLC runs in this process: a link timeout with slack for a busy machine (below the watchdog).
    return parse_rig("[plc]\ntimeout_s = 0.1\n", "test-rig.toml")


@pytest.fixture
def plc(rig, fmu_path):
    from plc_interface.emulated_plc import EmulatedPLC
    from plc_interface.fmu_link import fmu_fault_mask, fmu_plant_factory

    p = EmulatedPLC(rig, fmu_plant_factory(rig, str(fmu_path), None, None), plant_fault_mask=fmu_fault_mask(),
                    **unguarded_plc_kwargs())  # the proxy reconnects: a new upstream client each time
    p.start()
    yield p
    p.stop()


def proxied(plc, *faults, started=True):
    proxy = ModbusProxy(*plc.address, list(faults)).start()
    if started:
        proxy.start_timeline()
    return proxy


def client(proxy, timeout=0.3):
    c = ModbusTcpClient(proxy.address[0], port=proxy.address[1], timeout=timeout, retries=0)
    assert c.connect()
    return c


def test_frames_pass_unchanged_without_faults(plc):
    with proxied(plc) as proxy:
        c = client(proxy)
        try:
            assert not c.write_registers(0, [1234, 2345], device_id=1).isError()
            assert c.read_holding_registers(0, count=2, device_id=1).registers == [1234, 2345]
            direct = ModbusTcpClient(plc.address[0], port=plc.address[1])
            direct.connect()
            held = direct.read_holding_registers(0, count=4, device_id=1).registers
            direct.close()
            assert held[:2] == [1234, 2345]
            # A request for an absent unit keeps its answer (exception 11) through the proxy.
            rr = c.read_input_registers(0, count=2, device_id=9)
            assert rr.isError() and rr.exception_code == 11
        finally:
            c.close()


@pytest.mark.skipif(shutil.which("mbpoll") is None, reason="mbpoll (Debian package) not installed")
def test_an_independent_client_reads_the_same_through_the_proxy(plc):
    with proxied(plc) as proxy:
        cmd = ["mbpoll", "-m", "tcp", "-a", "1", "-0", "-r", "8", "-c", "4", "-t", "3", "-1"]
        direct = subprocess.run(cmd + ["-p", str(plc.address[1]), "127.0.0.1"], capture_output=True, text=True,
                                timeout=20)
        through = subprocess.run(cmd + ["-p", str(proxy.address[1]), "127.0.0.1"], capture_output=True, text=True,
                                 timeout=20)
    assert through.returncode == 0, through.stdout + through.stderr
    rows = [ln for ln in through.stdout.splitlines() if ln.startswith("[")]
    assert len(rows) == 4 and len([ln for ln in direct.stdout.splitlines() if ln.startswith("[")]) == 4


def test_exception_drop_and_corrupt_act_on_their_function_codes_and_registers_only(plc):
    faults = [BusFault("exception", 0.0, 60.0, function_codes=(6,), exception_code=6),
              BusFault("corrupt", 0.0, 60.0, function_codes=(3,), registers=(1, 1), xor_mask=0x00FF),
              BusFault("drop", 0.0, 60.0, function_codes=(4,), registers=(100, 110))]
    with proxied(plc, *faults) as proxy:
        c = client(proxy)
        try:
            rr = c.write_register(3, 7, device_id=1)
            assert rr.isError() and rr.exception_code == 6  # function 6 answered by the proxy
            assert not c.write_registers(0, [1000, 2000, 0, 5], device_id=1).isError()  # function 16 passes
            assert c.read_holding_registers(0, count=4, device_id=1).registers == [1000, 2000 ^ 0x00FF, 0, 5]
            assert not c.read_input_registers(0, count=4, device_id=1).isError()  # outside 100..110: passes
            from pymodbus.exceptions import ModbusIOException

            t0 = time.monotonic()
            with pytest.raises(ModbusIOException):
                c.read_input_registers(100, count=2, device_id=1)
            assert time.monotonic() - t0 >= 0.25  # no answer at all: the client waited its timeout
        finally:
            c.close()
    assert proxy.applied["exception"] == 1 and proxy.applied["corrupt"] == 1 and proxy.applied["drop"] >= 1


def test_the_timeline_starts_at_the_first_run_write_and_faults_end_on_time(plc):
    fault = BusFault("exception", at_s=0.2, duration_s=0.3, function_codes=(3,))
    with proxied(plc, fault, started=False) as proxy:
        c = client(proxy)
        try:
            time.sleep(0.4)
            assert not c.read_holding_registers(0, count=1, device_id=1).isError()  # no run yet: t = None
            assert proxy.now_s() is None
            c.write_registers(2, [CTRL_ENABLE], device_id=1)
            assert proxy.now_s() is None  # enable alone is not the run
            c.write_registers(2, [CTRL_ENABLE | CTRL_RUN], device_id=1)
            assert proxy.now_s() is not None
            assert not c.read_holding_registers(0, count=1, device_id=1).isError()  # t < 0.2 s
            time.sleep(0.25)
            assert c.read_holding_registers(0, count=1, device_id=1).isError()  # inside 0.2..0.5 s
            time.sleep(0.35)
            assert not c.read_holding_registers(0, count=1, device_id=1).isError()  # after it
        finally:
            c.close()


def test_a_disconnect_closes_connections_and_refuses_new_ones_while_it_lasts(plc):
    with proxied(plc, BusFault("disconnect", at_s=0.1, duration_s=0.4)) as proxy:
        c = client(proxy)
        try:
            assert not c.read_holding_registers(0, count=1, device_id=1).isError()
            time.sleep(0.2)
            raw = __import__("socket").create_connection(proxy.address, timeout=1)
            assert raw.recv(1) == b""  # accepted and closed at once
            raw.close()
            time.sleep(0.4)
            c.close()
            assert c.connect() and not c.read_holding_registers(0, count=1, device_id=1).isError()
        finally:
            c.close()
    assert proxy.applied["disconnect"] >= 2


def test_bad_bus_faults_are_refused():
    with pytest.raises(ProxyError, match="kind 'flood'"):
        BusFault("flood", 0, 1)
    with pytest.raises(ProxyError, match="probability 2"):
        BusFault("drop", 0, 1, probability=2)


def test_a_proxy_adding_5_ms_per_request_stops_the_run_late_within_one_cycle(rig, plc):
    """The issue's case: 5 ms more per request and the dig fell 6.7 s behind. Now the run stops at
    the first cycle that starts later than the lateness budget, and says so."""
    with proxied(plc, BusFault("latency", at_s=0.0, duration_s=60.0, delay_s=0.005), started=False) as proxy:
        link = open_link(proxy.url, rig)
        link.open()
        rec = Events()
        try:
            res = Runner(link, profile(6.0), cycle_s=rig.plc.cycle_s, realtime=True, settle_s=0.0, recorder=rec,
                         watchdog_s=rig.plc.watchdog_s, plc_cycle_s=rig.plc.cycle_s, supervision=rig.supervision,
                         progress=False).run()
        finally:
            link.close()
    budget = rig.supervision.lateness_budget_s
    assert res.outcome == LATE and res.exit_code == 5, res.message
    assert res.cycles < 550  # stopped, not streamed to the end
    late = np.array([t["lateness_s"] for t in rec.timings])
    assert late.max() <= budget  # every cycle that went out was within the budget ...
    stop = [m for k, lvl, m in rec.events if k == "lateness"]
    assert stop and f"cycle {res.cycles} " in stop[0]  # ... and the very next one was stopped
    assert rec.kinds()[-2:] == ["stop", LATE]
    assert proxy.applied["latency"] >= 2 * res.cycles  # each cycle's write and read were held


def test_hil_proxy_serves_until_sigterm_and_applies_its_faults_file(plc, tmp_path):
    faults = tmp_path / "faults.toml"
    faults.write_text('[[faults]]\nkind = "exception"\nfunction_codes = [3]\nat_s = 0\nduration_s = 60\n'
                      'expect = "alarm"\n[[faults]]\nkind = "heartbeat_lost"\nat_s = 1\nexpect = "watchdog_trip"\n')
    proc = subprocess.Popen([sys.executable, "-m", "hil", "proxy", "--listen", "127.0.0.1:0", "--upstream",
                             f"modbus-tcp://127.0.0.1:{plc.address[1]}", "--faults", str(faults)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert line.startswith("proxying Modbus TCP 127.0.0.1:"), line + proc.stderr.read()
        port = int(line.split()[3].split(":")[1])
        c = ModbusTcpClient("127.0.0.1", port=port, timeout=1)
        assert c.connect()
        c.write_registers(2, [CTRL_ENABLE | CTRL_RUN], device_id=1)  # starts the timeline
        rr = c.read_holding_registers(0, count=1, device_id=1)
        c.close()
        assert rr.isError() and rr.exception_code == 4
    finally:
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    assert "'exception': 1" in out
    assert "not bus faults, not applied by the proxy" in err and "heartbeat_lost at 1 s" in err
    bad = subprocess.run([sys.executable, "-m", "hil", "proxy", "--upstream", "tcp://x"], capture_output=True,
                         text=True, timeout=60)
    assert bad.returncode == 2 and "expected modbus-tcp://HOST:PORT" in bad.stderr and "Traceback" not in bad.stderr
