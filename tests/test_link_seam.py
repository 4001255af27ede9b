"""The Link seam (plc_interface/link.py): a registry that imports only the scheme asked for,
third-party links through entry points, one LinkContext, the default stop at the rig's zero,
and the control/status bits owned in one place."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from hil.rig import load_rig, parse_rig
from plc_interface.link import (
    CTRL_STOP,
    LINKS,
    STATUS_WATCHDOG,
    Control,
    Feedback,
    Link,
    LinkContext,
    LinkError,
    Setpoints,
    Status,
    link_schemes,
    open_link,
)

ROOT = Path(__file__).resolve().parents[1]
RIG = load_rig()


def run_python(code: str, *paths: Path) -> str:
    env_path = ":".join([str(ROOT), *map(str, paths)])
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True,
                         timeout=120, env={"PYTHONPATH": env_path, "PATH": "/usr/bin:/bin"}, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout


def test_opening_fmu_imports_neither_pymodbus_nor_python_can():
    out = run_python("""
        import sys
        from hil.rig import load_rig
        from plc_interface.link import open_link, link_schemes
        link = open_link("fmu:", load_rig())
        print(type(link).__name__, sorted(m for m in ("pymodbus", "can", "canopen") if m in sys.modules))
        link_schemes()  # listing the schemes imports none of them either
        print(sorted(m for m in ("pymodbus", "can", "canopen", "plc_interface.modbus_link") if m in sys.modules))
        open_link("modbus-tcp://127.0.0.1:1502", load_rig())
        print("pymodbus" in sys.modules, "can" in sys.modules)
    """)
    assert out.splitlines() == ["FmuLink []", "[]", "True False"]


def test_a_third_party_link_installs_through_an_entry_point(tmp_path):
    (tmp_path / "acme_link.py").write_text(textwrap.dedent("""
        from plc_interface.link import Feedback, Link, Setpoints

        class AcmeLink(Link):
            @classmethod
            def from_url(cls, url, ctx):
                link = cls(ctx.rig)
                link.url, link.ctx = url, ctx
                return link
            def open(self): self.written = []
            def close(self): pass
            def write(self, sp): self.written.append(sp)
            def read(self):
                return Feedback(1.0, 2.0, 3.0, 4.0, 0x21, 0, self._heartbeat, 9)
    """))
    dist = tmp_path / "acme_link-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: acme-link\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text("[shovel_hil.links]\nacme = acme_link:AcmeLink\nbroken = acme_link:Nope\n")
    out = run_python("""
        import sys
        from hil.rig import load_rig
        from plc_interface.link import Setpoints, link_schemes, open_link, LinkError
        print("acme" in link_schemes(), "acme_link" in sys.modules)
        link = open_link("acme://plc7?x=1", load_rig(), cycle_s=0.02)
        with link:
            hb, fb = link.cycle(Setpoints(5.0, 6.0))
        print(link.scheme, link.url, link.ctx.cycle_s, hb, fb.heartbeat_echo, link.written[-1].control_word)
        try:
            open_link("broken://x", load_rig())
        except LinkError as exc:
            print("error:", exc)
    """, tmp_path)
    lines = out.splitlines()
    assert lines[0] == "True False"  # listed without being imported
    assert lines[1] == "acme acme://plc7?x=1 0.02 1 1 8"  # opened, cycled, stopped on exit (stop bit 8)
    assert lines[2].startswith("error: link 'broken://x': the installed link 'acme_link:Nope' cannot be loaded")


class Recording(Link):
    """A link that only records what it is asked to write."""

    def __init__(self, rig):
        super().__init__(rig)
        self.written: list[Setpoints] = []

    def open(self): ...
    def close(self): ...

    def write(self, setpoints):
        self.written.append(setpoints)

    def read(self):
        return Feedback(0, 0, 0, 0, 0x21, 0, self._heartbeat, 1)


@pytest.mark.parametrize("signal_range, zero_mA", [("4-20mA", 4.0), ("0-20mA", 0.0)])
def test_the_default_stop_sends_the_rigs_zero_not_0_mA(signal_range, zero_mA):
    rig = parse_rig(f'[signal]\nrange = "{signal_range}"\n', "bench.toml")
    link = Recording(rig)
    with link:
        link.cycle(Setpoints(12.0, 12.0))
    # 0 mA in 4-20 mA mode reads as a wire break (NE43): the stop sends the zero-speed current.
    assert link.written[-1] == Setpoints(zero_mA, zero_mA, CTRL_STOP)


def test_link_context_refuses_unknown_arguments_and_schemes_are_listed():
    with pytest.raises(LinkError, match=r"unexpected argument\(s\) surfce; known: boulders, cycle_s"):
        open_link("fmu:", RIG, surfce=None)
    with pytest.raises(LinkError, match="unknown scheme 'modbus'; known: canopen, fmu, modbus-rtu, modbus-tcp"):
        open_link("modbus://127.0.0.1", RIG)
    assert set(LINKS) <= set(link_schemes())
    ctx = LinkContext(RIG, cycle_s=0.005)
    assert open_link("fmu:", ctx).plant_step_s == 0.005  # a context object works as well as keywords
    assert open_link("modbus-tcp://127.0.0.1:1502", ctx).plant_step_s is None  # a PLC runs on its own clock


def test_canopen_emulation_is_a_separate_object_the_link_starts():
    from plc_interface.cia402_drive import InProcessDrives

    real = open_link("canopen://socketcan/can0", RIG)
    emulated = open_link("canopen://virtual/hil9?emulate=1", RIG, cycle_s=0.02)
    assert real.emulation is None and not real.lockstep and real.plant_step_s is None
    assert isinstance(emulated.emulation, InProcessDrives) and emulated.plant_step_s == 0.02


def test_control_and_status_bits_are_flags_with_their_documented_values():
    assert [int(b) for b in Control] == [1, 2, 4, 8]
    assert [int(b) for b in Status] == [1, 2, 4, 8, 16, 32, 64]
    assert Status.names(0x62) == ["running", "stopped", "remote"]
    assert Status.names(0x29) == ["ready", "watchdog tripped", "stopped"]
    assert STATUS_WATCHDOG is Status.WATCHDOG and Control.ENABLE | Control.RUN == 3
