"""The OPC UA link against real asyncua servers on 127.0.0.1: the emulated PLC (in-process and as
`hil emulate-plc --opcua`, real FMU plant) and a minimal server built here with another node map
and other data types; a plain asyncua client as an independent peer of the emulated PLC; errors
naming the node or option; watchdog; login and SignAndEncrypt."""

from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys
import threading
import time
from dataclasses import replace

import pytest
from asyncua import Client, Server, ua

from hil.cli import main
from hil.commands.demo import free_port, stop_process
from hil.rig import load_rig, parse_rig
from hil.runner import FINISHED
from hil.scenario import load_scenario
from hil.session import make_plan, run_session
from logs.reader import read_recording
from plc_interface.emulated_opcua import EmulatedOpcUaPLC
from plc_interface.fmu_link import fmu_fault_mask, fmu_plant_factory
from plc_interface.link import (
    CTRL_ENABLE,
    CTRL_FAULT_RESET,
    CTRL_RUN,
    STATUS_FAULT,
    STATUS_READY,
    STATUS_RUNNING,
    STATUS_WATCHDOG,
    LinkError,
    LinkLost,
    LinkTimeout,
    Setpoints,
    Status,
    open_link,
)
from plc_interface.opcua_link import LinkUnreachable, LoginRefused, NodeWriteRefused
from plc_interface.plc_logic import FaultCode
from plc_interface.regmap import SetpointOutOfRange

RIG = load_rig()
RUN = CTRL_ENABLE | CTRL_RUN
NS = RIG.opcua.namespace_uri
HOIST_FS_RPM = RIG.signal.hoist_full_scale_rpm


def start_plc(fmu_path, rig=RIG, **kw):
    factory = fmu_plant_factory(rig, str(fmu_path), None, None)
    return EmulatedOpcUaPLC(rig, factory, plant_fault_mask=fmu_fault_mask(), **kw).start()


@pytest.fixture(scope="module")
def plc(fmu_path):
    p = start_plc(fmu_path)
    yield p
    p.stop()


def run_cycles(link, sp, seconds, heartbeat=True):
    end = time.monotonic() + seconds
    fb = None
    while time.monotonic() < end:
        link.write(sp)
        if heartbeat:
            link.heartbeat()
        fb = link.read()
        time.sleep(0.01)
    return fb


def run_until(link, sp, pred, timeout_s=5.0, heartbeat=True):
    end = time.monotonic() + timeout_s
    while True:
        fb = run_cycles(link, sp, 0.02, heartbeat)
        if pred(fb):
            return fb
        assert time.monotonic() < end, f"condition not reached in {timeout_s} s: {fb}"


def rig_with(text: str):
    return parse_rig(text, "bench.toml")


# -- the emulated PLC ---------------------------------------------------------------------------
def test_link_check_reads_the_emulated_plc_over_opcua(plc, capsys):
    assert main(["link", "check", plc.url, "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["link"] == "opcua" and report["status"] == ["stopped", "remote"] and report["fault"] == "none"
    assert report["cycle_counter"] > 0 and {"teeth_y_m", "volume_m3"} <= set(report["extra"])


@pytest.mark.parametrize("mode", ["poll", "subscribe"])
def test_setpoints_reach_the_plant_and_feedback_comes_back(plc, mode):
    with open_link(f"{plc.url}?mode={mode}", RIG) as link:
        target = 8.0 / 20.0 * HOIST_FS_RPM
        fb = run_until(link, Setpoints(8.0, 4.0, RUN), lambda fb: abs(fb.hoist_speed_rpm - target) < 0.02 * target
                       and fb.crowd_speed_rpm > 0.9 * 4.0 / 20.0 * RIG.signal.crowd_full_scale_rpm)
        assert fb.status_word == STATUS_READY | STATUS_RUNNING | Status.REMOTE and fb.fault_code == 0
        assert plc.last_scan.hoist_output_mA == pytest.approx(8.0)
        assert 0 <= link._heartbeat - fb.heartbeat_echo <= 3  # echoed within a scan or two
        assert link.last_write_rtt_s > 0
        if mode == "subscribe":
            assert link.publishing_interval_ms == pytest.approx(RIG.opcua.publishing_interval_s * 1e3)
    # The link's stop() on exit: the range's zero and the stop bit.
    run_until_stopped = time.monotonic() + 3
    while plc.last_scan.state.value != "stopped":
        assert time.monotonic() < run_until_stopped, plc.last_scan
        time.sleep(0.01)


def test_watchdog_trips_on_heartbeat_loss_and_a_reset_clears_it(plc):
    with open_link(plc.url, RIG) as link:
        run_until(link, Setpoints(8.0, 0.0, RUN), lambda fb: fb.status_word & STATUS_RUNNING)
        t0 = time.monotonic()
        fb = run_until(link, Setpoints(8.0, 0.0, RUN), lambda fb: fb.status_word & STATUS_WATCHDOG, heartbeat=False)
        assert time.monotonic() - t0 >= RIG.plc.watchdog_s
        assert fb.status_word & STATUS_FAULT and fb.fault_code == FaultCode.WATCHDOG
        assert plc.last_scan.hoist_output_mA == 0.0
        assert main(["link", "check", plc.url]) == 1
        fb = run_cycles(link, Setpoints(8.0, 0.0, RUN), 0.1)  # heartbeat back: still latched
        assert fb.fault_code == FaultCode.WATCHDOG
        fb = run_until(link, Setpoints(0.0, 0.0, CTRL_FAULT_RESET), lambda fb: fb.fault_code == 0)
        assert not fb.status_word & (STATUS_WATCHDOG | STATUS_READY)  # cleared; ready once enabled again


def test_a_wrong_node_id_is_one_line_naming_key_and_node(plc, capsys, tmp_path):
    bad = tmp_path / "bench.toml"
    bad.write_text('[opcua]\nheartbeat = "s=HIL.heart_beat"\n')
    rig = load_rig(bad)
    with pytest.raises(LinkError) as err:
        open_link(plc.url, rig).open()
    msg = str(err.value)
    assert "\n" not in msg and "opcua.heartbeat" in msg and "s=HIL.heart_beat" in msg and "BadNodeIdUnknown" in msg
    bench = rig_with('[opcua]\nnamespace_uri = "urn:someone:else"\n')
    with pytest.raises(LinkError, match=r"namespace_uri 'urn:someone:else' is not served.*urn:shovel-hil:emulated-plc"):
        open_link(plc.url, bench).open()
    # The CLI says it in one line and exits 2.
    assert main(["link", "check", f"{plc.url}?mode=subscribe", "--rig", str(bad)]) == 2
    err_text = capsys.readouterr().err
    assert "opcua.heartbeat" in err_text and len(err_text.strip().splitlines()) == 1


def test_url_and_rig_mistakes_are_named(plc):
    with pytest.raises(LinkError, match=r"unknown option 'moed'"):
        open_link(f"{plc.url}?moed=poll", RIG)
    with pytest.raises(LinkError, match=r"security: Input should be 'None', 'Sign' or 'SignAndEncrypt'"):
        open_link(f"{plc.url}?security=Encrypt", RIG)
    with pytest.raises(LinkError, match=r"no password in the URL.*HIL_OPCUA_PASSWORD"):
        open_link("opcua://op:secret@127.0.0.1:4840", RIG)
    with pytest.raises(Exception, match=r"opcua.control_word.*neither a node id"):
        rig_with('[opcua]\ncontrol_word = "HIL.control_word"\n')
    with pytest.raises(LinkUnreachable, match=r"cannot connect"):
        open_link(f"opcua://127.0.0.1:{free_port()}?timeout=1", RIG).open()


def test_out_of_range_setpoints_refused_by_the_link_and_by_the_plc(plc):
    with open_link(plc.url, RIG) as link:
        with pytest.raises(SetpointOutOfRange, match="hoist setpoint 30.0 mA"):
            link.write(Setpoints(30.0, 0.0, RUN))
        link.codec = replace(link.codec, plc=link.codec.plc.model_copy(update={"setpoint_max_mA": 40.0}))
        with pytest.raises(NodeWriteRefused, match=r"opcua.hoist_setpoint.*BadOutOfRange"):
            link.write(Setpoints(30.0, 0.0, RUN))  # the PLC refuses what the link let through
    assert plc.refused_writes >= 1


def test_login_refused_with_a_wrong_password_and_accepted_with_the_right_one(fmu_path, monkeypatch):
    secured = start_plc(fmu_path, users={"operator": "s3cret"})
    try:
        url = secured.url.replace("opcua://", "opcua://operator@")
        monkeypatch.setenv("HIL_OPCUA_PASSWORD", "wrong")
        with pytest.raises(LoginRefused, match=r"user 'operator' refused \(Bad\w+\); check opcua.username"):
            open_link(url, RIG).open()
        with pytest.raises(LoginRefused, match="anonymous login refused"):
            open_link(secured.url, RIG).open()
        monkeypatch.setenv("HIL_OPCUA_PASSWORD", "s3cret")
        link = open_link(url, RIG)
        link.open()
        try:
            assert link.read().status_word & Status.REMOTE  # a live PLC's status
            secured.stop()  # the PLC goes away mid-run: the next cycle says so, within the timeout
            t0 = time.monotonic()
            with pytest.raises(LinkLost):
                run_cycles(link, Setpoints(0.0, 0.0, CTRL_ENABLE), 2.0)
            assert time.monotonic() - t0 < RIG.plc.timeout_s + 1.5
        finally:
            link.close()
        monkeypatch.delenv("HIL_OPCUA_PASSWORD")
        with pytest.raises(LinkError, match=r"needs the password in the environment variable \$HIL_OPCUA_PASSWORD"):
            open_link(url, RIG)
    finally:
        secured.stop()


def test_sign_and_encrypt_with_basic256sha256_and_a_trust_list(fmu_path, tmp_path, monkeypatch):
    from asyncua.crypto.cert_gen import setup_self_signed_certificate
    from cryptography.x509.oid import ExtendedKeyUsageOID

    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "data"))  # where the bench's certificate is made
    trust = tmp_path / "trusted"
    trust.mkdir()
    asyncio.run(setup_self_signed_certificate(tmp_path / "other_key.pem", trust / "other.der", "urn:someone:else",
                                              "localhost", [ExtendedKeyUsageOID.CLIENT_AUTH], {"commonName": "x"}))
    secured = start_plc(fmu_path, security=["SignAndEncrypt"], cert_dir=tmp_path / "server", trust_dir=trust)
    try:
        url = f"{secured.url}?security=SignAndEncrypt"
        with pytest.raises(LinkError, match=r"does not trust the bench's certificate \(BadCertificateUntrusted\): "
                                             r"trust .*client_cert.der on the PLC"):
            open_link(url, RIG).open()
    finally:
        secured.stop()
    bench_cert = tmp_path / "data" / "shovel-hil" / "opcua" / "client_cert.der"
    assert bench_cert.is_file()
    (trust / "bench.der").write_bytes(bench_cert.read_bytes())  # what a commissioning engineer does on the PLC
    secured = start_plc(fmu_path, security=["SignAndEncrypt"], cert_dir=tmp_path / "server", trust_dir=trust)
    try:
        url = f"{secured.url}?security=SignAndEncrypt"
        with open_link(url, RIG) as link:
            fb = run_until(link, Setpoints(0.0, 0.0, CTRL_ENABLE), lambda fb: fb.status_word & STATUS_READY)
            assert fb.fault_code == 0
        with open_link(f"{url}&server_cert={secured.server_certificate}", RIG) as link:  # pinned
            assert link.read().status_word & Status.REMOTE  # a live PLC's status
        with pytest.raises(LinkError, match=r"offers no endpoint with security None"):
            open_link(secured.url, RIG).open()
        with pytest.raises(LinkError, match=r"offers no endpoint with security Sign Basic256Sha256"):
            open_link(f"{secured.url}?security=Sign", RIG).open()
    finally:
        secured.stop()


# -- an independent peer: a plain asyncua client drives the emulated PLC ---------------------------
def test_a_plain_asyncua_client_reads_and_writes_the_emulated_plc(plc):
    async def peer():
        async with Client(plc.endpoint, timeout=4) as c:
            idx = await c.get_namespace_index(NS)
            hil = await c.nodes.objects.get_child(f"{idx}:HIL")
            names = {(await n.read_browse_name()).Name for n in await hil.get_children()}
            node = {n: c.get_node(ua.NodeId(f"HIL.{n}", idx)) for n in names}
            with pytest.raises(ua.UaStatusCodeError):  # feedback is read-only
                await node["status_word"].write_value(ua.Variant(0, ua.VariantType.UInt16))
            status = 0
            for k in range(300):
                await c.write_values(
                    [node["hoist_setpoint"], node["crowd_setpoint"], node["control_word"], node["heartbeat"]],
                    [ua.Variant(10.0, ua.VariantType.Float), ua.Variant(0.0, ua.VariantType.Float),
                     ua.Variant(RUN, ua.VariantType.UInt16), ua.Variant(k + 1, ua.VariantType.UInt16)])
                status, speed, echo = await c.read_values(
                    [node["status_word"], node["hoist_speed_rpm"], node["heartbeat_echo"]])
                if status & STATUS_RUNNING and speed > 0.9 * HOIST_FS_RPM / 2:
                    break
                await asyncio.sleep(0.01)
            await c.write_values([node["control_word"]], [ua.Variant(0, ua.VariantType.UInt16)])
            return names, status, speed, echo, k

    names, status, speed, echo, k = asyncio.run(peer())
    assert {"hoist_setpoint", "control_word", "heartbeat", "hoist_speed_rpm", "status_word", "teeth_y_m"} <= names
    assert status & STATUS_RUNNING and speed > 0.9 * HOIST_FS_RPM / 2  # 10 mA of 20 -> half the hoist's full scale
    assert 0 <= k + 1 - echo <= 3


# -- our link against a server that is not our emulated PLC ---------------------------------------
class MinimalPlc:
    """An asyncua server laid out like an S7-1500 data block: its own namespace, quoted string ids,
    setpoints in analog-output counts (Int16), speeds as Double, words as Int32, no extras. Its loop
    echoes the heartbeat and sets speed = setpoint scaled, so the link's encoding is checked."""

    URI = "urn:test:s7-like"

    def __init__(self, port):
        self.port = port
        self.written: list[tuple] = []
        self._ready = threading.Event()
        self._stop = None
        self._scan = True  # the loop below; EchoOnWritePlc answers in its write service instead
        self._on_write = None

    async def _main(self):
        server = self.server = Server()
        await server.init()
        server.set_endpoint(f"opc.tcp://127.0.0.1:{self.port}/s7/")
        server.set_security_policy([ua.SecurityPolicyType.NoSecurity])
        idx = await server.register_namespace(self.URI)
        await server.register_namespace("urn:test:filler")  # the map's ns= index must not matter
        db = await server.nodes.objects.add_object(ua.NodeId('"DB_HIL"', idx), ua.QualifiedName("DB_HIL", idx))
        types = {"hoist_sp": ua.VariantType.Int16, "crowd_sp": ua.VariantType.Int16, "cw": ua.VariantType.Int32,
                 "hb": ua.VariantType.Int32, "hoist_v": ua.VariantType.Double, "crowd_v": ua.VariantType.Double,
                 "hoist_f": ua.VariantType.Double, "crowd_f": ua.VariantType.Double, "status": ua.VariantType.Int32,
                 "fault": ua.VariantType.Int32, "hb_echo": ua.VariantType.Int32, "counter": ua.VariantType.Int32}
        n = {}
        for name, vt in types.items():
            zero = 0.0 if vt == ua.VariantType.Double else 0
            n[name] = await db.add_variable(ua.NodeId(f'"DB_HIL"."{name}"', idx), ua.QualifiedName(name, idx),
                                            ua.Variant(zero, vt), varianttype=vt)
        for name in ("hoist_sp", "crowd_sp", "cw", "hb"):
            await n[name].set_writable()
        self._stop = asyncio.Event()
        self.loop = asyncio.get_running_loop()
        if self._on_write is not None:
            from asyncua.common.callback import CallbackType

            server.subscribe_server_callback(CallbackType.PostWrite, self._on_write)
        async with server:
            self._ready.set()
            counter = 0
            while self._scan and not self._stop.is_set():
                hsp, csp, cw, hb = [server.read_attribute_value(n[k].nodeid).Value.Value
                                    for k in ("hoist_sp", "crowd_sp", "cw", "hb")]
                self.written.append((hsp, csp, cw, hb))
                counter += 1
                for name, value in (("hoist_v", hsp / 27648 * 1460.0), ("crowd_v", csp / 27648 * 1430.0),  # its own scaling
                                    ("status", STATUS_READY | (STATUS_RUNNING if cw & CTRL_RUN else 0)),
                                    ("hb_echo", hb), ("counter", counter)):
                    await server.write_attribute_value(n[name].nodeid, ua.DataValue(ua.Variant(value, types[name])))
                await asyncio.sleep(0.005)
            await self._stop.wait()

    def __enter__(self):
        self.thread = threading.Thread(target=lambda: asyncio.run(self._main()), daemon=True)
        self.thread.start()
        assert self._ready.wait(30)
        return self

    def __exit__(self, *exc):
        self.loop.call_soon_threadsafe(self._stop.set)
        self.thread.join(10)


S7_RIG = """
[signal]
range = "4-20mA"
[opcua]
namespace_uri = "urn:test:s7-like"
setpoint_unit = "counts"
hoist_setpoint = 's="DB_HIL"."hoist_sp"'
crowd_setpoint = 'nsu=urn:test:s7-like;s="DB_HIL"."crowd_sp"'
control_word = '/DB_HIL/cw'
heartbeat = 's="DB_HIL"."hb"'
hoist_speed_rpm = 's="DB_HIL"."hoist_v"'
crowd_speed_rpm = 's="DB_HIL"."crowd_v"'
hoist_force_N = 's="DB_HIL"."hoist_f"'
crowd_force_N = 's="DB_HIL"."crowd_f"'
status_word = 's="DB_HIL"."status"'
fault_code = 's="DB_HIL"."fault"'
heartbeat_echo = 's="DB_HIL"."hb_echo"'
cycle_counter = 's="DB_HIL"."counter"'
extra_feedback_prefix = 's="DB_HIL".'
"""


@pytest.mark.parametrize("mode", ["poll", "subscribe"])
def test_the_link_drives_a_server_with_another_layout_and_types(mode, caplog):
    rig = rig_with(S7_RIG)
    port = free_port()
    with MinimalPlc(port) as srv:
        url = f"opcua://127.0.0.1:{port}/s7/?mode={mode}"
        with open_link(url, rig) as link:
            assert link.absent_extras == list(rig.opcua.extra_feedback)  # probed once, said once
            assert sum("not served" in r.message for r in caplog.records) == 1
            fb = run_until(link, Setpoints(12.0, 8.0, RUN),
                           lambda fb: fb.status_word & STATUS_RUNNING and fb.hoist_speed_rpm > 0)
            assert fb.extra == {}
            # 12 mA in 4-20 mA is half scale: counts = 13824 (S7: 27648 at 20 mA, 0 at 4 mA)
            assert srv.written[-1][:3] == (13824, 6912, RUN)
            assert isinstance(srv.written[-1][0], int)
            assert fb.hoist_speed_rpm == pytest.approx(13824 / 27648 * 1460.0)
            assert 0 <= link._heartbeat - fb.heartbeat_echo <= 3
        deadline = time.monotonic() + 2
        while not srv.written[-1][2] & 0x8:  # stop() on exit: the stop bit and the range's zero
            assert time.monotonic() < deadline, srv.written[-1]
            time.sleep(0.01)
        assert srv.written[-1][:2] == (0, 0)  # 4 mA = 0 counts
        with pytest.raises(LinkError, match=r"opcua.hoist_force_N: node 's=\"DB_HIL\".\"no\"'.*BadNodeIdUnknown"):
            open_link(url, rig_with(S7_RIG.replace('"hoist_f"', '"no"'))).open()
        with pytest.raises(LinkError, match=r"opcua.control_word: browse path '/DB_HIL/missing'"):
            open_link(url, rig_with(S7_RIG.replace("'/DB_HIL/cw'", "'/DB_HIL/missing'"))).open()


class EchoOnWritePlc(MinimalPlc):
    """The S7-like layout with no scan at all: the server's write service itself copies each
    written hoist setpoint (counts) into hoist_v. So a Read served after the Write returns this
    cycle's setpoint; one served before it, the last cycle's."""

    delay_s = 0.0  # > 0: the write service takes that long (a PLC that stops answering in time)

    async def _main(self):
        async def after_write(event, _dispatcher):
            await asyncio.sleep(self.delay_s)
            for wv in event.request_params.NodesToWrite:
                if wv.NodeId.Identifier == '"DB_HIL"."hoist_sp"':
                    ns = wv.NodeId.NamespaceIndex
                    await self.server.write_attribute_value(
                        ua.NodeId('"DB_HIL"."hoist_v"', ns),
                        ua.DataValue(ua.Variant(float(wv.Value.Value.Value), ua.VariantType.Double)))

        self._scan = False
        self._on_write = after_write
        await super()._main()


def test_the_poll_cycle_reads_after_its_write_is_applied(monkeypatch):
    """cycle() sends the Write and the Read back to back: the server serves them in order, so
    the feedback already holds what this cycle wrote (as it did when the link waited between)."""
    rig = rig_with(S7_RIG)
    port = free_port()
    with EchoOnWritePlc(port) as srv, open_link(f"opcua://127.0.0.1:{port}/s7/?timeout=0.3", rig) as link:
        for k in range(40):
            mA = 4.0 + 0.25 * k
            counts = round((mA - 4.0) / 16.0 * 27648)
            _hb, fb = link.cycle(Setpoints(mA, 4.0, CTRL_ENABLE))
            assert fb.hoist_speed_rpm == pytest.approx(counts), k  # this cycle's, not the last one's
        assert link.last_read_rtt_s >= link.last_write_rtt_s > 0
        # The failing case: a Read sent ahead of its Write sees the previous cycle's setpoint.
        real = link._exchange
        monkeypatch.setattr(link, "_exchange", lambda reqs, what: real(reqs[::-1], what)[::-1])
        _hb, fb = link.cycle(Setpoints(12.0, 4.0, CTRL_ENABLE))
        assert fb.hoist_speed_rpm == pytest.approx(round(0.25 * 39 / 16.0 * 27648))
        _hb, fb = link.cycle(Setpoints(4.0, 4.0, CTRL_ENABLE))
        assert fb.hoist_speed_rpm == pytest.approx(13824)
        monkeypatch.undo()
        # No answer within the timeout: LinkTimeout, counted from the sending; the late answers
        # are dropped and the next cycle is answered right.
        srv.delay_s = 1.0
        t0 = time.monotonic()
        with pytest.raises(LinkTimeout, match="no answer within 0.3 s"):
            link.cycle(Setpoints(8.0, 4.0, CTRL_ENABLE))
        assert 0.3 <= time.monotonic() - t0 < 1.0
        srv.delay_s = 0.0
        time.sleep(1.0)  # the late answers arrive
        _hb, fb = link.cycle(Setpoints(12.0, 4.0, CTRL_ENABLE))
        assert fb.hoist_speed_rpm == pytest.approx(13824)


# -- a whole dig through `hil emulate-plc --opcua` and the runner --------------------------------------
def test_a_whole_dig_runs_over_opcua_with_a_report(tmp_path):
    plan = make_plan(load_scenario(None), tmp_path / "plan")
    surface_json = tmp_path / "surface.json"
    surface_json.write_text(json.dumps(plan.surface.to_dict()))
    port = free_port()
    log_path = tmp_path / "emulated_plc.log"
    with log_path.open("w") as log_file:
        proc = subprocess.Popen(
            [sys.executable, "-m", "hil", "emulate-plc", "--opcua", "--port", str(port), "--surface", str(surface_json),
             "--start-y", repr(plan.start_yz_m[0]), "--start-z", repr(plan.start_yz_m[1])],
            stdout=log_file, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=os.environ.copy())
        try:
            deadline = time.monotonic() + 30
            while "serving opcua://" not in log_path.read_text():
                assert proc.poll() is None and time.monotonic() < deadline, log_path.read_text()
                time.sleep(0.1)
            scenario = replace(load_scenario(None), link=f"opcua://127.0.0.1:{port}", realtime=True)
            result = run_session(scenario, tmp_path / "run", planned=plan, progress=False)
        finally:
            stop_process(proc)
    text = log_path.read_text()
    assert proc.returncode == 0, text
    assert "security None, anonymous" in text and "stopped after" in text
    assert result.run.outcome == FINISHED, result.run.message
    rec = read_recording(result.recording)
    assert rec.metadata["link"] == f"opcua://127.0.0.1:{port}" and not rec.truncated
    fb = rec.feedback
    assert len(fb["cycle"]) == result.run.cycles >= len(plan.profile)  # the whole dig, and the settle
    assert fb["cycle_counter"][-1] > fb["cycle_counter"][0]
    assert fb["hoist_speed_rpm"].max() > 100.0
    assert result.report["html"].exists() and result.report["junit"].exists()
    # The comparison is made (every metric has a value); whether it passes depends on the emulated
    # PLC keeping its 10 ms scan on a shared machine (its plant runs on its own clock), which the
    # benchmark measures, not this test.
    metrics = {m.name: m for m in result.report["comparison"].metrics}
    assert {"hoist_speed.rmse", "fill_factor.error", "timing.overruns_pct"} <= set(metrics)
    assert all(m.value is not None for m in metrics.values())


def test_emulate_plc_opcua_option_mistakes_exit_2_naming_them(capsys, monkeypatch):
    assert main(["emulate-plc", "--opcua", "--rtu", "/dev/ttyS0"]) == 2
    assert "--rtu is Modbus RTU" in capsys.readouterr().err
    monkeypatch.delenv("HIL_OPCUA_PASSWORD", raising=False)
    assert main(["emulate-plc", "--opcua", "--user", "operator"]) == 2
    assert "$HIL_OPCUA_PASSWORD" in capsys.readouterr().err
    assert main(["emulate-plc", "--opcua", "--security", "None,Encrypt", "--port", str(free_port())]) == 2
    assert "'Encrypt'" in capsys.readouterr().err
