"""How links fail, each one way a bench engineer can act on: URL options out of bounds, schemes
and installed links that cannot load, the base Link's cycle and exit, and the Modbus link's
error paths (unreachable, no answer, connection lost and the one reconnect, every exception
code with its name and hint, short answers, extras not served).

Fast on purpose (no FMU; a PLC that stands still or a device framed by hand on 127.0.0.1): the
mutation tests (docs/mutation.md) run these per mutant of plc_interface/link.py and
plc_interface/modbus_link.py. tests/test_modbus_link.py runs the link against the real plant.
"""

from __future__ import annotations

import socket
import struct
import sys
import time
from importlib.metadata import EntryPoint

import pytest
from modbus_raw import FakeDevice, StillPlant

from hil.rig import load_rig, parse_rig
from plc_interface import link as link_mod
from plc_interface.emulated_plc import EmulatedPLC
from plc_interface.link import (
    Control,
    Feedback,
    Link,
    LinkContext,
    LinkError,
    LinkLost,
    LinkTimeout,
    Setpoints,
    Status,
    link_class,
    link_schemes,
    open_link,
    url_option,
)
from plc_interface.modbus_link import (
    EXCEPTION_NAMES,
    LinkUnreachable,
    ModbusExceptionError,
    ModbusRtuLink,
    ModbusTcpLink,
    WrongUnitId,
)
from plc_interface.regmap import SetpointOutOfRange

RIG = load_rig()
URL = "x://h"


# -- url_option ----------------------------------------------------------------------------------
def test_url_option_parses_bounds_and_names_the_option():
    q = {"n": "5", "hex": "0x10", "oct": "0o17", "t": "0.25"}
    assert url_option(q, "n", 1, int, 0, 10, URL) == 5 and "n" not in q  # taken from the query
    assert url_option(q, "hex", 1, int, 0, 127, URL) == 16
    assert url_option(q, "oct", 1, int, 0, 127, URL) == 15
    assert url_option(q, "t", 1.0, float, 0.001, 60, URL, " s") == 0.25
    assert url_option(q, "absent", 7, int, 0, 10, URL) == 7
    assert url_option({"n": "0"}, "n", 1, int, 0, 10, URL) == 0  # both bounds are allowed
    assert url_option({"n": "10"}, "n", 1, int, 0, 10, URL) == 10
    with pytest.raises(LinkError, match=r"^link 'x://h': n=11 is outside 0\.\.10$"):
        url_option({"n": "11"}, "n", 1, int, 0, 10, URL)
    with pytest.raises(LinkError, match=r"^link 'x://h': n=-1 is outside 0\.\.10$"):
        url_option({"n": "-1"}, "n", 1, int, 0, 10, URL)
    with pytest.raises(LinkError, match=r"^link 'x://h': t=61 is outside 0\.001\.\.60 s$"):
        url_option({"t": "61"}, "t", 1.0, float, 0.001, 60, URL, " s")
    for text in ("nan", "inf"):
        with pytest.raises(LinkError, match=f"t={text} is outside"):
            url_option({"t": text}, "t", 1.0, float, 0.0, 1e300, URL)
    with pytest.raises(LinkError, match=r"^link 'x://h': n='1\.5' is not an integer$"):
        url_option({"n": "1.5"}, "n", 1, int, 0, 10, URL)
    with pytest.raises(LinkError, match=r"^link 'x://h': t='fast' is not a number$"):
        url_option({"t": "fast"}, "t", 1.0, float, 0, 10, URL)


# -- the base Link -------------------------------------------------------------------------------
class Recording(Link):
    def __init__(self, rig=None, stop_error=None):
        super().__init__(rig)
        self.events: list = []
        self.stop_error = stop_error

    def open(self):
        self.events.append("open")

    def close(self):
        self.events.append("close")

    def write(self, setpoints):
        if self.stop_error is not None and setpoints.control_word == Control.STOP:
            raise self.stop_error
        self.events.append(("write", setpoints, self._heartbeat))

    def read(self):
        self.events.append("read")
        return Feedback(1.0, 2.0, 3.0, 4.0, int(Status.READY), 0, self._heartbeat, 9)


def test_a_cycle_writes_then_advances_the_heartbeat_then_reads():
    link = Recording(RIG)
    hb, fb = link.cycle(Setpoints(5.0, 6.0))
    assert hb == 1 and fb.heartbeat_echo == 1
    assert link.events == [("write", Setpoints(5.0, 6.0), 0), "read"]
    link._heartbeat = 0xFFFF
    assert link.heartbeat() == 0  # 16 bits wrap
    assert link.last_write_rtt_s == 0.0 and link.last_read_rtt_s == 0.0 and link.notices == []


def test_exit_stops_at_the_rigs_zero_and_always_closes():
    rig = parse_rig('[signal]\nrange = "4-20mA"\n', "ne43.toml")
    with Recording(rig) as link:
        assert link.events == ["open"]
    assert link.events[1:] == [("write", Setpoints(4.0, 4.0, Control.STOP), 0), "close"]
    with Recording(RIG, stop_error=LinkLost("gone")) as link:  # a stop that cannot be sent: closed anyway
        pass
    assert link.events == ["open", "close"]
    with pytest.raises(ValueError, match="bug"), Recording(RIG, stop_error=ValueError("bug")) as link:
        pass  # anything but a LinkError is not swallowed, and the link is still closed
    assert link.events == ["open", "close"]


def test_a_link_without_a_rig_zeroes_at_0_mA_and_runs_on_its_own_clock():
    link = Recording()
    assert link.rig is None and link.zero_mA == 0.0
    link.stop()
    assert link.events == [("write", Setpoints(0.0, 0.0, Control.STOP), 0)]
    assert link.lockstep is False and link.plant_step_s is None

    class Lockstep(Recording):
        cycle_s = 0.004

        @property
        def lockstep(self):
            return True

    assert Lockstep(RIG).plant_step_s == 0.004
    pre = Recording.__new__(Recording)
    pre.rig = RIG  # a subclass that set its rig before calling the base keeps it
    Link.__init__(pre)
    assert pre.rig is RIG
    with pytest.raises(LinkError, match="link 'x:': Recording cannot be opened from a URL"):
        Recording.from_url("x:", LinkContext(RIG))


def test_status_names_and_the_context_passed_to_a_link():
    assert Status.names(Status.FAULT | Status.WIRE_BREAK) == ["fault", "wire break"]
    assert Status.names(0) == []
    ctx = LinkContext.make(RIG, cycle_s=0.01, fmu_path="/x.fmu")
    assert ctx.plant_kwargs() == {"cycle_s": 0.01, "fmu_path": "/x.fmu"}
    assert LinkContext(RIG).plant_kwargs() == {}


# -- schemes and installed links -------------------------------------------------------------------
def entry_points(monkeypatch, **eps):
    monkeypatch.setattr(link_mod.importlib_metadata, "entry_points",
                        lambda group: [EntryPoint(n, v, group) for n, v in eps.items()]
                        if group == link_mod.ENTRY_POINT_GROUP else [])


def fresh_links():
    """New link classes per test (a class attribute set by one test must not pass another)."""

    class Legacy(Recording):
        got = None

        @classmethod
        def from_url(cls, url, rig, **kw):  # the older signature: (url, rig, **plant arguments)
            cls.got = (url, rig, kw)
            return cls(rig)

    class LegacyPlain(Recording):
        @classmethod
        def from_url(cls, url, rig):  # the older signature without plant arguments
            assert rig is RIG, rig
            return cls(rig)

    class Modern(Recording):
        @classmethod
        def from_url(cls, url, ctx):
            return cls(ctx.rig)

    class Varargs(Recording):
        @classmethod
        def from_url(cls, *args):  # (url, ctx) without names
            return cls(args[1].rig)

    return Legacy, LegacyPlain, Modern, Varargs


TEST_SCHEMES = ("acme", "old", "plain", "star", "gone", "wrong", "typo", "inproc", "late")


@pytest.fixture
def registry():
    """The link registry with this file's test schemes removed afterwards (and only them: a
    built-in link module first imported during a test registers its scheme for good)."""
    yield link_mod._REGISTRY
    for scheme in TEST_SCHEMES:
        link_mod._REGISTRY.pop(scheme, None)


def test_installed_links_load_once_and_bad_ones_are_named(monkeypatch, registry):
    Legacy, LegacyPlain, Modern, Varargs = fresh_links()
    monkeypatch.setitem(globals(), "_Modern", Modern)
    monkeypatch.setitem(globals(), "_Legacy", Legacy)
    monkeypatch.setitem(globals(), "_LegacyPlain", LegacyPlain)
    monkeypatch.setitem(globals(), "_Varargs", Varargs)
    entry_points(monkeypatch, acme=f"{__name__}:_Modern", old=f"{__name__}:_Legacy", plain=f"{__name__}:_LegacyPlain",
                 star=f"{__name__}:_Varargs", gone="no_such_pkg_zz:X", wrong="math:pi", typo=f"{__name__}:Nope")
    assert {"acme", "old", "gone", "modbus-tcp", "fmu"} <= set(link_schemes())
    link = open_link("acme://unit/1", RIG, cycle_s=0.02)
    assert type(link) is Modern and Modern.scheme == "acme" and link.rig is RIG
    assert link_class("acme") is Modern and registry["acme"] is Modern  # loaded once
    assert type(open_link("old://x", RIG, cycle_s=0.02, fmu_path="/p.fmu")) is Legacy
    assert Legacy.got == ("old://x", RIG, {"cycle_s": 0.02, "fmu_path": "/p.fmu"})
    assert open_link("plain://x", RIG).rig is RIG and open_link("star://x", RIG).rig is RIG
    with pytest.raises(LinkError, match=r"^link 'gone://x': the installed link 'no_such_pkg_zz:X' cannot be loaded"):
        open_link("gone://x", RIG)
    with pytest.raises(LinkError, match=r"^link 'typo:': the installed link .* cannot be loaded"):
        link_class("typo")
    with pytest.raises(LinkError, match=r"^link 'wrong://x': entry point 'math:pi' is not a Link class$"):
        open_link("wrong://x", RIG)
    with pytest.raises(LinkError, match=r"^link 'nope://x': unknown scheme 'nope'; known: acme, canopen, fmu, gone"):
        open_link("nope://x", RIG)


def test_a_link_registered_in_code_or_in_a_module_imported_on_first_use_opens(monkeypatch, tmp_path, registry):
    _Legacy, _Plain, Modern, _Varargs = fresh_links()
    registered = link_mod.register_link("inproc")(Modern)
    assert registered is Modern and Modern.scheme == "inproc"
    assert type(open_link("inproc://", RIG)) is Modern
    # A built-in scheme whose module is not imported yet: imported on first use, and it registers.
    (tmp_path / "late_link_zz.py").write_text(
        "from plc_interface.link import register_link\n"
        "from plc_interface.fmu_link import FmuLink\n"
        "@register_link('late')\nclass Late(FmuLink):\n    pass\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "late_link_zz", raising=False)  # imported here, not by an earlier run
    monkeypatch.setitem(link_mod.LINKS, "late", "late_link_zz")
    assert type(open_link("late:", RIG)).__name__ == "Late"
    assert link_class("late").scheme == "late"
    sys.modules.pop("late_link_zz", None)


def test_unknown_link_context_arguments_are_listed_with_the_known_ones():
    with pytest.raises(LinkError, match=r"^open_link: unexpected argument\(s\) rate, surfce; known: boulders, cycle_s, fmu_path, "
                                        r"plant_factory, start_yz_m, surface$"):
        open_link("fmu:", RIG, surfce=None, rate=1)


def test_a_built_in_link_whose_package_is_missing_says_which(monkeypatch):
    monkeypatch.setitem(link_mod.LINKS, "ghost", "no_such_pkg_zz.ghost_link")
    with pytest.raises(LinkError, match=r"^link 'ghost://a': needs the Python package 'no_such_pkg_zz' "
                                        r"\(no_such_pkg_zz\.ghost_link\); install it$"):
        open_link("ghost://a", RIG)
    with pytest.raises(LinkError, match=r"^link 'ghost:': needs"):
        link_class("ghost")
    monkeypatch.setitem(link_mod.LINKS, "empty", "plc_interface.registers")  # imports, registers nothing
    with pytest.raises(LinkError, match="unknown scheme 'empty'"):
        link_class("empty")


# -- Modbus URLs ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("url, message", [
    ("modbus-tcp://127.0.0.1:1502?colour=red", r"unknown option\(s\) colour$"),
    ("modbus-tcp://127.0.0.1:1502?b=1&a=2", r"unknown option\(s\) a, b$"),
    ("modbus-tcp://:1502", r"no host \(modbus-tcp://HOST:PORT\)$"),
    ("modbus-tcp://127.0.0.1:0", r"port 0 is outside 1\.\.65535 \(none given: 502\)$"),
    ("modbus-tcp://127.0.0.1:99999", r"not a valid URL"),
    ("modbus-tcp://[::1", r"not a valid URL"),
    ("modbus-tcp://127.0.0.1?unit=256", r"unit=256 is outside 0\.\.255$"),
    ("modbus-tcp://127.0.0.1?retries=11", r"retries=11 is outside 0\.\.10$"),
    ("modbus-tcp://127.0.0.1?timeout=0", r"timeout=0 is outside 0\.001\.\.60 s$"),
    ("modbus-tcp://127.0.0.1?timeout=61", r"timeout=61 is outside 0\.001\.\.60 s$"),
    ("modbus-rtu://", r"no serial port \(modbus-rtu:///dev/ttyX\?baud=\.\.\.\)$"),
    ("modbus-rtu:///dev/ttyS0?parity=X", r"parity 'X': use N, E or O$"),
    ("modbus-rtu:///dev/ttyS0?baud=49", r"baud=49 is outside 50\.\.4e\+06 bit/s$"),
    ("modbus-rtu:///dev/ttyS0?baud=4000001", r"baud=4000001 is outside"),
    ("modbus-rtu:///dev/ttyS0?stopbits=3", r"stopbits=3 is outside 1\.\.2$"),
    ("modbus-rtu:///dev/ttyS0?stopbits=0", r"stopbits=0 is outside 1\.\.2$"),
    ("modbus-rtu:///dev/ttyS0?speed=9600", r"unknown option\(s\) speed$"),
])
def test_bad_modbus_urls_are_refused_naming_the_option(url, message):
    with pytest.raises(LinkError, match=message) as info:
        open_link(url, RIG)
    assert str(info.value).startswith(f"link {url!r}: ")


def test_modbus_url_defaults_and_options():
    tcp = open_link("modbus-tcp://plc.local", RIG)
    assert (tcp.host, tcp.port, tcp.unit_id, tcp.timeout_s, tcp.retries) == (
        "plc.local", 502, RIG.plc.unit_id, RIG.plc.timeout_s, RIG.plc.retries)
    assert tcp.device == "modbus-tcp://plc.local unit 1" and tcp.scheme == "modbus-tcp"
    tcp = open_link("modbus-tcp://127.0.0.1:65535?unit=0&timeout=0.05&retries=0", RIG)
    assert (tcp.port, tcp.unit_id, tcp.timeout_s, tcp.retries) == (65535, 0, 0.05, 0)
    assert open_link("modbus-tcp://127.0.0.1:1", RIG).port == 1
    rtu = open_link("modbus-rtu:///dev/ttyUSB0", RIG)
    assert (rtu.port, rtu.baudrate, rtu.parity, rtu.stopbits) == ("/dev/ttyUSB0", 19200, "N", 1)
    assert rtu.device == "/dev/ttyUSB0 (19200 N1) unit 1"
    for text, parity in (("e", "E"), ("Even", "E"), ("odd", "O"), ("O", "O"), ("none", "N"), ("n", "N")):
        assert open_link(f"modbus-rtu:///dev/ttyS1?parity={text}&baud=50&stopbits=2", RIG).parity == parity
    rtu = open_link("modbus-rtu:///dev/ttyS1?parity=E&baud=4000000&stopbits=2&unit=0x11", RIG)
    assert rtu.device == "/dev/ttyS1 (4000000 E2) unit 17"


# -- Modbus errors against a PLC and devices on 127.0.0.1 -------------------------------------------
def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def plc():
    p = EmulatedPLC(RIG, StillPlant).start()
    yield p
    p.stop()


def exception_pdu(code):
    return lambda unit, pdu: bytes([pdu[0] | 0x80, code])


def test_unreachable_devices_say_why(tmp_path):
    port = free_port()
    link = open_link(f"modbus-tcp://127.0.0.1:{port}?timeout=0.2", RIG)
    with pytest.raises(LinkUnreachable, match=rf"^modbus-tcp://127\.0\.0\.1:{port} unit 1: cannot connect: .*refused "
                                              rf"\(is the PLC on, and is 127\.0\.0\.1:{port} right\?\)$"):
        link.open()
    assert link.client is None  # closed
    missing = open_link(f"modbus-rtu://{tmp_path}/ttyNONE?timeout=0.1", RIG)
    with pytest.raises(LinkUnreachable, match=r"ttyNONE \(19200 N1\) unit 1: cannot connect: no such serial port$"):
        missing.open()
    # A file that exists, readable and writable, but is no serial port.
    plain = tmp_path / "ttyFILE"
    plain.write_text("")
    not_tty = open_link(f"modbus-rtu://{plain}?timeout=0.1", RIG)
    with pytest.raises(LinkUnreachable, match="cannot connect: the serial port cannot be opened$"):
        not_tty.open()
    plain.chmod(0o000)
    if not __import__("os").access(plain, __import__("os").R_OK):  # root reads anything
        with pytest.raises(LinkUnreachable, match=r"permission denied \(is the user in the dialout group\?\)$"):
            open_link(f"modbus-rtu://{plain}?timeout=0.1", RIG).open()


def test_a_listening_port_that_closes_at_once_is_told_apart_from_a_refused_one():
    dev = FakeDevice(lambda unit, pdu: "close")
    try:
        link = open_link(f"modbus-tcp://127.0.0.1:{dev.port}?timeout=0.2", RIG)
        assert link._unreachable_reason() == "connection closed at once"
    finally:
        dev.close()


def test_no_answer_is_a_timeout_and_drops_the_connection():
    dev = FakeDevice(lambda unit, pdu: None)
    try:
        link = open_link(f"modbus-tcp://127.0.0.1:{dev.port}?timeout=0.2&retries=0", RIG)
        t0 = time.monotonic()
        with pytest.raises(LinkTimeout, match=rf"^modbus-tcp://127\.0\.0\.1:{dev.port} unit 1: reading input \(extras\) "
                                              r"registers 12\.\.23: no answer within 1\.0 s$"):
            link.open()  # the open's own allowance (OPEN_TIMEOUT_S), not the cycle's 0.2 s
        assert time.monotonic() - t0 < 3.0
        assert link.client is None
    finally:
        dev.close()


def test_a_lost_connection_is_reconnected_once_and_then_reported(plc):
    port = plc.address[1]
    link = open_link(plc.url + "&timeout=0.3", RIG)
    link.open()
    try:
        assert link.read().status_word == Status.STOPPED | Status.REMOTE and link.reconnects == 0  # not yet enabled
        plc.stop()
        with pytest.raises(LinkLost, match=r"unit 1: writing holding registers 0\.\.3: connection lost and one "
                                           r"reconnect failed$"):
            link.write(Setpoints(1.0, 1.0, 0))
        assert link.reconnects == 1
        back = EmulatedPLC(RIG, StillPlant, port=port).start()
        try:
            link.write(Setpoints(1.0, 2.0, 0))  # the PLC is back: the next request gets through
            assert link.read_holding() == (Setpoints(1.0, 2.0, 0), 0)
        finally:
            back.stop()
    finally:
        link.close()
    # A closed link says so, whatever is asked of it (it used to fail with an AttributeError).
    link.heartbeat()  # rides in a write that cannot happen: nothing to send yet
    for ask in (link.read, link.read_holding, lambda: link.write(Setpoints(0.0, 0.0, 0)), link.heartbeat):
        with pytest.raises(LinkLost, match=r"unit 1: link is not open$"):
            ask()


@pytest.mark.parametrize("code", sorted(EXCEPTION_NAMES) + [9, 12])
def test_every_exception_response_is_named_with_its_hint(code):
    dev = FakeDevice(exception_pdu(code))
    try:
        link = open_link(f"modbus-tcp://127.0.0.1:{dev.port}?timeout=0.5&unit=3", RIG)
        link.client = link._make_client()
        assert link.client.connect()
        with pytest.raises(ModbusExceptionError) as info:
            link.write(Setpoints(1.0, 1.0, 0))
        err = info.value
        assert err.code == code and isinstance(err, WrongUnitId) == (code in (10, 11))
        head = f"modbus-tcp://127.0.0.1:{dev.port} unit 3: writing holding registers 0..3: exception {code} "
        hint = {2: "; the device does not serve these registers: check the [registers] map (or a preset: hil rig presets)",
                3: "; the device refused the value: out of its range",
                10: "; no such unit behind the gateway: check plc.unit_id or ?unit=",
                11: "; no such unit behind the gateway: check plc.unit_id or ?unit="}.get(code, "")
        assert str(err) == head + f"({EXCEPTION_NAMES.get(code, 'unknown exception')})" + hint
        link.close()
    finally:
        dev.close()


def test_extras_not_served_are_dropped_but_other_refusals_are_not():
    def answer(code):
        def f(unit, pdu):
            fc, start, count = pdu[0], *struct.unpack(">HH", pdu[1:5])
            if fc == 4 and start >= RIG.registers.extra_inputs_start:
                return bytes([0x84, code])
            if fc == 4:
                return bytes([4, 2 * count]) + b"\x00\x01" * count
            return bytes([pdu[0] | 0x80, 1])
        return f

    dev = FakeDevice(answer(2))
    try:
        link = open_link(f"modbus-tcp://127.0.0.1:{dev.port}?timeout=0.5", RIG)
        link.open()
        names = ", ".join(RIG.registers.extra_inputs)
        assert link.notices == [f"modbus-tcp://127.0.0.1:{dev.port} unit 1: input registers 12..23 (extras: {names}) "
                                "not served (exception 2); reading the core map only: fill factor N/A, energy from "
                                "speeds and forces"]
        assert link.read().extra == {}
        link.close()
    finally:
        dev.close()
    dev = FakeDevice(answer(4))
    try:
        link = open_link(f"modbus-tcp://127.0.0.1:{dev.port}?timeout=0.5", RIG)
        with pytest.raises(ModbusExceptionError, match="exception 4 .server device failure") as info:
            link.open()
        assert info.value.code == 4 and link.client is None
    finally:
        dev.close()


def test_a_short_answer_is_an_error_naming_what_was_asked():
    def short(unit, pdu):
        count = struct.unpack(">H", pdu[3:5])[0]
        return bytes([pdu[0], 2 * (count - 1)]) + b"\x00\x00" * (count - 1)

    dev = FakeDevice(short)
    rig = parse_rig("[registers]\nextra_inputs = []\n", "core.toml")
    try:
        link = open_link(f"modbus-tcp://127.0.0.1:{dev.port}?timeout=0.5", rig)
        with pytest.raises(LinkError, match=r"unit 1: asked for 12 input registers at 0, got 11$"):
            link.open()
    finally:
        dev.close()


def test_a_holding_feedback_map_reads_with_fc3_and_heartbeats_go_out_alone(plc):
    rig = load_rig("preset:s7-mb-server")
    s7 = EmulatedPLC(rig, StillPlant).start()
    try:
        with open_link(s7.url, rig) as link:
            fb = link.read()
            assert fb.status_word == Status.STOPPED | Status.REMOTE and link.feedback_kind == "holding"
    finally:
        s7.stop()
    with open_link(plc.url, RIG) as link:
        link.write(Setpoints(1.0, 2.0, 0))
        hb = link.heartbeat()  # rides in the next write: the PLC still holds 0
        assert link.read_holding()[1] == 0
        hb = link.heartbeat()  # no write since: sent on its own
        assert link.read_holding() == (Setpoints(1.0, 2.0, 0), hb)
        assert link.last_write_rtt_s > 0 and link.last_read_rtt_s > 0
        with pytest.raises(SetpointOutOfRange):
            link.write(Setpoints(24.5, 0.0, 0))


def test_a_second_controller_gets_busy_and_a_plc_limit_below_the_benchs_gets_exception_3(plc):
    with open_link(plc.url, RIG) as first, open_link(plc.url, RIG) as second:
        first.write(Setpoints(1.0, 1.0, 0))
        with pytest.raises(ModbusExceptionError, match=r"exception 6 \(server device busy\)$") as info:
            second.write(Setpoints(2.0, 2.0, 0))
        assert info.value.code == 6
    low = EmulatedPLC(parse_rig("[plc]\nsetpoint_max_mA = 20.5\n", "low.toml"), StillPlant).start()
    try:
        with open_link(low.url, RIG) as link:
            with pytest.raises(ModbusExceptionError, match="exception 3 .*out of its range"):
                link.write(Setpoints(21.0, 0.0, 0))
    finally:
        low.stop()


def test_the_rtu_link_names_the_serial_settings_in_its_timeout_hint(monkeypatch):
    from pymodbus.exceptions import ModbusIOException

    rtu = ModbusRtuLink.from_url("modbus-rtu:///dev/ttyS9?timeout=0.1", LinkContext(RIG))
    tcp = ModbusTcpLink.from_url("modbus-tcp://127.0.0.1:1502?timeout=0.1", LinkContext(RIG))
    closed = []

    class Silent:
        def close(self):
            closed.append(True)

        def read_input_registers(self, *a, **k):
            raise ModbusIOException("No response received after 0 retries")

    class Mismatched(Silent):
        def read_input_registers(self, *a, **k):
            raise ModbusIOException("answer for transaction 7, not 8")

    for link in (rtu, tcp):
        closed.clear()
        link.client = Silent()
        with pytest.raises(LinkTimeout) as info:
            link.read()
        assert closed
        hint = " (wrong unit id, baud rate or parity?)" if link is rtu else ""
        assert str(info.value).endswith(f"no answer within 0.1 s{hint}")
        link.client = Mismatched()
        with pytest.raises(LinkError, match=r"reading input registers 0\.\.23: mismatched answer: .*transaction 7") as info:
            link.read()
        assert not isinstance(info.value, LinkTimeout)


# -- what the mutation tests found unguarded in the Modbus link ----------------------------------------
def test_quiet_pymodbus_silences_its_logger_unless_the_user_configured_it(monkeypatch):
    import logging

    from plc_interface.modbus_link import quiet_pymodbus

    pm = logging.getLogger("pymodbus.logging")
    monkeypatch.setattr(pm, "level", logging.NOTSET)
    quiet_pymodbus()
    assert pm.level == logging.CRITICAL
    monkeypatch.setattr(pm, "level", logging.INFO)
    quiet_pymodbus()
    assert pm.level == logging.INFO


def test_a_never_opened_link_says_so_and_closes_quietly():
    link = open_link("modbus-tcp://127.0.0.1:1502", RIG)
    link.close()
    with pytest.raises(LinkLost, match="link is not open"):
        link.read()

    class NoReason(ModbusTcpLink):
        """A Modbus link that does not say why it cannot connect."""

        def _make_client(self):
            class Refusing:
                def connect(self):
                    return False

                def close(self):
                    pass

            return Refusing()

    link = NoReason("modbus-tcp://127.0.0.1:1502", RIG, host="127.0.0.1", port=1502, unit_id=1, timeout_s=0.1,
                    retries=0)
    link._unreachable_reason = super(ModbusTcpLink, link)._unreachable_reason  # the base's answer
    with pytest.raises(LinkUnreachable, match="cannot connect: no connection$"):
        link.open()


def test_the_first_heartbeat_before_any_write_goes_out_at_once_and_rtts_are_measured(plc):
    with open_link(plc.url, RIG) as link:
        t0 = time.perf_counter()
        hb = link.heartbeat()
        assert link.read_holding()[1] == hb == 1
        link.write(Setpoints(1.0, 1.0, 0))
        link.read()
        elapsed = time.perf_counter() - t0
        assert 0 < link.last_write_rtt_s < elapsed and 0 < link.last_read_rtt_s < elapsed


def test_each_request_names_itself_in_its_error():
    def answer(unit, pdu):
        fc = pdu[0]
        if fc == 4:
            count = struct.unpack(">H", pdu[3:5])[0]
            return bytes([4, 2 * count]) + b"\x00\x00" * count
        return bytes([fc | 0x80, 4])

    dev = FakeDevice(answer)
    rig = parse_rig("[registers]\nextra_inputs = []\n", "core.toml")
    try:
        link = open_link(f"modbus-tcp://127.0.0.1:{dev.port}?timeout=0.5", rig)
        link.open()
        with pytest.raises(ModbusExceptionError, match=r"unit 1: reading holding registers 0\.\.3: exception 4 "):
            link.read_holding()
        with pytest.raises(ModbusExceptionError, match=r"unit 1: writing heartbeat register 3: exception 4 "):
            link.heartbeat()
        link.close()
    finally:
        dev.close()


def test_retries_are_the_links_and_a_blank_option_is_refused():
    with pytest.raises(LinkError, match=r"unit='' is not an integer$"):
        open_link("modbus-tcp://127.0.0.1:1502?unit=", RIG)
    for retries in (0, 2):
        dev = FakeDevice(lambda unit, pdu: None)
        try:
            link = open_link(f"modbus-tcp://127.0.0.1:{dev.port}?timeout=0.1&retries={retries}", RIG)
            with pytest.raises(LinkTimeout):
                link.open()
            assert len(dev.requests) == retries + 1  # pymodbus's own default would be 3 retries
        finally:
            dev.close()


def test_the_link_connects_to_the_host_it_was_given():
    # A device on 127.0.0.2 (loopback too), not on 127.0.0.1 where an unset host would lead.
    dev = FakeDevice(lambda unit, pdu: bytes([pdu[0] | 0x80, 2]), host="127.0.0.2")
    try:
        link = open_link(f"modbus-tcp://127.0.0.2:{dev.port}?timeout=0.3", RIG)
        with pytest.raises(ModbusExceptionError, match="127.0.0.2"):
            link.open()
        assert dev.requests  # it reached this device, not another one on 127.0.0.1
    finally:
        dev.close()


def test_a_refused_connection_reads_as_the_os_says_it():
    port = free_port()
    with pytest.raises(LinkUnreachable, match=r"cannot connect: Connection refused \(is the PLC on"):
        open_link(f"modbus-tcp://127.0.0.1:{port}?timeout=0.2", RIG).open()


def test_reconnects_are_counted_and_logged_and_a_second_loss_is_reported(caplog):
    state = {"n": 0}

    def every_other(unit, pdu):  # drop the connection on every odd request, answer the even ones
        state["n"] += 1
        if state["n"] % 2:
            return "close"
        count = struct.unpack(">H", pdu[3:5])[0]
        return bytes([pdu[0], 2 * count]) + b"\x00\x00" * count

    rig = parse_rig("[registers]\nextra_inputs = []\n", "core.toml")
    dev = FakeDevice(every_other)
    try:
        link = open_link(f"modbus-tcp://127.0.0.1:{dev.port}?timeout=0.5&retries=0", rig)
        with caplog.at_level("WARNING", logger="plc_interface.modbus_link"):
            link.open()  # lost, reconnected, repeated
            link.read()
        assert link.reconnects == 2
        assert [r.getMessage() for r in caplog.records] == [
            f"modbus-tcp://127.0.0.1:{dev.port} unit 1: connection lost, reconnecting once"] * 2
        link.close()
    finally:
        dev.close()
    dev = FakeDevice(lambda unit, pdu: "close")  # connects, then drops every request
    try:
        link = open_link(f"modbus-tcp://127.0.0.1:{dev.port}?timeout=0.5&retries=0", rig)
        with pytest.raises(LinkLost, match="connection lost and one reconnect failed"):
            link.open()
        assert link.reconnects == 1
    finally:
        dev.close()


def test_the_extras_notice_is_logged_once(caplog):
    def answer(unit, pdu):
        start, count = struct.unpack(">HH", pdu[1:5])
        if start >= RIG.registers.extra_inputs_start:
            return bytes([0x84, 2])
        return bytes([4, 2 * count]) + b"\x00\x00" * count

    dev = FakeDevice(answer)
    try:
        with caplog.at_level("WARNING", logger="plc_interface.modbus_link"):
            link = open_link(f"modbus-tcp://127.0.0.1:{dev.port}?timeout=0.5", RIG)
            link.open()
            link.read()
        assert [r.getMessage() for r in caplog.records] == link.notices and len(link.notices) == 1
        link.close()
    finally:
        dev.close()


def test_a_modbus_error_that_is_not_an_answer_is_named():
    from pymodbus.exceptions import ModbusException

    link = open_link("modbus-tcp://127.0.0.1:1502", RIG)

    class Broken:
        def read_input_registers(self, *a, **k):
            raise ModbusException("frame too short")

        def close(self):
            pass

    link.client = Broken()
    with pytest.raises(LinkError, match=r"^modbus-tcp://127\.0\.0\.1:1502 unit 1: reading input registers 0\.\.23: "
                                        r".*frame too short"):
        link.read()


def test_the_rtu_link_configures_the_port_as_the_url_says(monkeypatch, tmp_path):
    import os


    url = "modbus-rtu:///dev/ttyS7?baud=9600&parity=E&stopbits=2&timeout=0.3&retries=2"
    link = open_link(url, RIG)
    assert link.url == url
    client = link._make_client()
    p = client.comm_params
    assert (p.host, p.baudrate, p.parity, p.stopbits, p.timeout_connect) == ("/dev/ttyS7", 9600, "E", 2, 0.3)
    assert client.retries == 2
    # A port the user may read but not write (the dialout group missing, as seen by os.access).
    port = tmp_path / "ttyRO"
    port.write_text("")
    monkeypatch.setattr(os, "access", lambda path, mode: not mode & os.W_OK)
    with pytest.raises(LinkUnreachable, match=r"permission denied \(is the user in the dialout group\?\)$"):
        open_link(f"modbus-rtu://{port}?timeout=0.1", RIG).open()


def test_a_port_that_never_completes_the_handshake_is_diagnosed_within_the_timeout():
    import threading

    # A listener whose accept queue is full: the kernel drops further SYNs, as a filtering
    # firewall does, so a connection attempt hangs instead of being refused.
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(0)
    port = srv.getsockname()[1]
    fillers = []
    try:
        for _ in range(8):
            s = socket.socket()
            s.setblocking(False)
            s.connect_ex(("127.0.0.1", port))
            fillers.append(s)
        time.sleep(0.1)
        probe = socket.socket()
        probe.settimeout(0.3)
        with pytest.raises(TimeoutError):  # the setup itself: Linux drops SYNs past a full accept queue
            probe.connect(("127.0.0.1", port))
        probe.close()
        link = open_link(f"modbus-tcp://127.0.0.1:{port}?timeout=0.2", RIG)
        out = []
        t = threading.Thread(target=lambda: out.append(link._unreachable_reason()), daemon=True)
        t.start()
        t.join(5.0)  # bounded by the link's timeout, not the kernel's minutes of SYN retries
        assert out == ["no answer within 0.2 s (host down or port filtered?)"]
    finally:
        for s in fillers:
            s.close()
        srv.close()


def test_a_slow_first_answer_opens_and_a_slow_cycle_answer_times_out():
    """The open's requests (before the run, no watchdog counting) may take up to
    OPEN_TIMEOUT_S; a request of the cycle has the rig's timeout."""
    from plc_interface.modbus_link import OPEN_TIMEOUT_S

    slow = {"s": 0.3}

    def answer(unit, pdu):
        time.sleep(slow["s"])
        start, count = struct.unpack(">HH", pdu[1:5])
        return bytes([pdu[0], 2 * count]) + b"\x00\x00" * count

    dev = FakeDevice(answer)
    try:
        link = open_link(f"modbus-tcp://127.0.0.1:{dev.port}?timeout=0.1&retries=0", RIG)
        assert 0.3 < OPEN_TIMEOUT_S
        link.open()  # 0.3 s answers: over the rig's 0.1 s, inside the open's allowance
        with pytest.raises(LinkTimeout, match="no answer within 0.1 s"):
            link.read()
        link.close()
    finally:
        dev.close()


def test_the_clients_time_out_as_the_url_says_and_a_serial_port_follows_each_change():
    """Connecting waits the URL's timeout (the client is built with it); each later change of the
    request timeout (the open's longer allowance, then the cycle's) reaches a serial port's own
    read and write timeouts, and leaves a TCP socket's alone (the TCP client reads
    comm_params per request)."""
    tcp = open_link("modbus-tcp://127.0.0.1:1?timeout=0.07", RIG)
    rtu = open_link("modbus-rtu:///dev/ttyUSB0?timeout=0.09", RIG)
    assert tcp._make_client().comm_params.timeout_connect == 0.07
    assert rtu._make_client().comm_params.timeout_connect == 0.09

    class SerialPort:  # what pyserial's Serial offers the link: two timeouts of its own
        timeout = write_timeout = 5.0

    rtu.client = rtu._make_client()
    rtu.client.socket = SerialPort()
    rtu._set_timeout(1.0)
    assert (rtu.client.socket.timeout, rtu.client.socket.write_timeout) == (1.0, 1.0)
    assert rtu.client.comm_params.timeout_connect == 1.0
    rtu._set_timeout(0.09)
    assert (rtu.client.socket.timeout, rtu.client.socket.write_timeout) == (0.09, 0.09)
    tcp.client = tcp._make_client()
    with socket.socket() as sock:
        sock.settimeout(2.0)
        tcp.client.socket = sock
        tcp._set_timeout(1.0)
        assert sock.gettimeout() == 2.0 and tcp.client.comm_params.timeout_connect == 1.0
    tcp.client.socket = None  # not connected: nothing to set
    tcp._set_timeout(0.07)
    assert tcp.client.comm_params.timeout_connect == 0.07
