"""The Link seam: one small interface that hardware and simulation both implement.

A link is opened by URL (`open_link("modbus-tcp://127.0.0.1:5020", rig)`); the scheme picks the
class, as python-can's `Bus(interface=...)` does. The registry (`LINKS`) maps each scheme to the
module that defines it and imports only the one asked for, so opening `fmu:` imports neither
pymodbus nor python-can. Third-party links install as packages and declare an entry point in the
group `shovel_hil.links` (`scheme = "package.module:Class"`).

What a link is (docs/architecture.md, "Adding a link"):
- `from_url(url, ctx)` builds it (not yet open) from its URL and a `LinkContext` (the rig, and
  for an in-process plant the pile, start pose and cycle);
- `open()` / `close()`; per cycle `cycle(setpoints)` = `write()`, `heartbeat()`, `read()`;
- `stop()` sends the rig's zero (the range's zero current: 4 mA in 4-20 mA mode, where 0 mA
  would read as a wire break) with the stop bit;
- `lockstep` and `plant_step_s`: whether the plant advances only when the link cycles, and by how
  much (in-process simulation), so the runner can refuse a mismatched cycle;
- `notices`: what the link found at open and says once; `last_write_rtt_s`, `last_read_rtt_s`.
The control and status bits are `Control` and `Status` (IntFlag), defined here and nowhere else.
"""

from __future__ import annotations

import abc
import enum
import importlib
import inspect
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from importlib import metadata as importlib_metadata
from typing import TYPE_CHECKING, Any

from planner.errors import UserError

if TYPE_CHECKING:
    from hil.rig import Rig

log = logging.getLogger(__name__)

ENTRY_POINT_GROUP = "shovel_hil.links"


class LinkError(UserError, RuntimeError):
    """A link that cannot do what was asked; the message names the device, register or node."""


class LinkTimeout(LinkError):
    """The device did not answer in time."""


class LinkLost(LinkError):
    """The connection to the device is gone (refused, reset, closed)."""


class Control(enum.IntFlag):
    """Control-word bits, bench -> PLC (docs/registers.md)."""

    ENABLE = 1 << 0
    RUN = 1 << 1
    FAULT_RESET = 1 << 2
    STOP = 1 << 3


class Status(enum.IntFlag):
    """Status-word bits, PLC -> bench (docs/registers.md)."""

    READY = 1 << 0
    RUNNING = 1 << 1
    FAULT = 1 << 2
    WATCHDOG = 1 << 3
    WIRE_BREAK = 1 << 4
    STOPPED = 1 << 5
    REMOTE = 1 << 6  # the PLC accepts the bench's commands (its mode switch at remote); optional

    @classmethod
    def names(cls, word: int) -> list[str]:
        """The documented names of the bits set in `word`, in bit order ("watchdog tripped"...)."""
        return [_STATUS_TEXT[b] for b in cls if int(word) & b]


_STATUS_TEXT = {Status.READY: "ready", Status.RUNNING: "running", Status.FAULT: "fault",
                Status.WATCHDOG: "watchdog tripped", Status.WIRE_BREAK: "wire break", Status.STOPPED: "stopped",
                Status.REMOTE: "remote"}

# The same bits under their older flat names (kept so code written against them still runs).
CTRL_ENABLE, CTRL_RUN, CTRL_FAULT_RESET, CTRL_STOP = Control.ENABLE, Control.RUN, Control.FAULT_RESET, Control.STOP
STATUS_READY, STATUS_RUNNING, STATUS_FAULT = Status.READY, Status.RUNNING, Status.FAULT
STATUS_WATCHDOG, STATUS_WIRE_BREAK, STATUS_STOPPED = Status.WATCHDOG, Status.WIRE_BREAK, Status.STOPPED


@dataclass(frozen=True)
class LinkContext:
    """What `from_url` gets besides the URL: the rig, and what an in-process plant needs.

    rig: the rig (register map, unit id, timeouts, signal range, drives).
    surface: the pile an in-process plant digs (planner.surface.Surface), None = no pile.
    start_yz_m: the teeth's start pose (y, z) in m, None = the rig's dig.start_y_m/start_z_m.
    boulders: the boulders the scan shows (`fmu.boulders.ScanBoulder`s or dicts with y_m, z_m,
      radius_m), which an in-process machine plant adds to its seeded ones; None = none.
    cycle_s: the runner's cycle (s) = one plant step of a lock-step link; None = plc.cycle_s.
    fmu_path: the FMU an in-process plant loads; None = the project's (built on first use).
    plant_factory: a callable returning the plant, instead of the FMU (tests, other plants).
    A link that runs against real hardware ignores everything but `rig`.
    """

    rig: Rig
    surface: Any = None
    start_yz_m: tuple[float, float] | None = None
    boulders: tuple | None = None
    cycle_s: float | None = None
    fmu_path: str | None = None
    plant_factory: Callable[[], Any] | None = None

    @classmethod
    def make(cls, rig: Rig, **kwargs) -> LinkContext:
        known = {f.name for f in fields(cls)} - {"rig"}
        unknown = sorted(set(kwargs) - known)
        if unknown:
            raise LinkError(f"open_link: unexpected argument(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}")
        return cls(rig, **kwargs)

    def plant_kwargs(self) -> dict[str, Any]:
        """The in-process plant's arguments that are set (for links written against the older
        `from_url(url, rig, **kw)` signature)."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "rig" and getattr(self, f.name) is not None}


@dataclass(frozen=True)
class Setpoints:
    """What the bench sends each cycle: the inverters' analog references and the control word."""

    hoist_setpoint_mA: float
    crowd_setpoint_mA: float
    control_word: int = CTRL_ENABLE | CTRL_RUN


@dataclass(frozen=True)
class Feedback:
    """What comes back each cycle."""

    hoist_speed_rpm: float
    crowd_speed_rpm: float
    hoist_force_N: float
    crowd_force_N: float
    status_word: int
    fault_code: int
    heartbeat_echo: int
    cycle_counter: int
    extra: dict[str, float] = field(default_factory=dict)  # link-specific (torques, teeth pose...)


class Link(abc.ABC):
    """Base of every link. Use as a context manager: `with open_link(url, rig) as link: ...`
    (the exit sends `stop()` and closes)."""

    scheme: str = ""

    def __init__(self, rig: Rig | None = None) -> None:
        # A subclass that set self.rig before calling this (written before the base took the rig) keeps it.
        self.rig = rig if rig is not None else getattr(self, "rig", None)
        self.last_write_rtt_s: float = 0.0
        self.last_read_rtt_s: float = 0.0
        self._heartbeat: int = 0
        self.notices: list[str] = []  # what the link found at open and says once (absent extras...)

    # -- construction ---------------------------------------------------------------------------
    @classmethod
    def from_url(cls, url: str, ctx: LinkContext) -> Link:
        """Build the link (not yet open) from its URL; LinkError naming the option if it is bad.
        Every registered link overrides it (a link built in code, a test double, need not)."""
        raise LinkError(f"link {url!r}: {cls.__name__} cannot be opened from a URL")

    # -- lifecycle ----------------------------------------------------------------------------
    @abc.abstractmethod
    def open(self) -> None:
        """Connect (with the rig's timeout); raise LinkError naming the device if it fails."""

    @abc.abstractmethod
    def close(self) -> None:
        """Release the connection. Safe to call twice."""

    def __enter__(self) -> Link:
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        try:
            self.stop()
        except LinkError:
            pass
        finally:
            self.close()

    # -- per cycle ----------------------------------------------------------------------------
    @abc.abstractmethod
    def write(self, setpoints: Setpoints) -> None:
        """Send the setpoints and control word (one cycle)."""

    @abc.abstractmethod
    def read(self) -> Feedback:
        """Read speeds, forces, status, fault code and heartbeat echo."""

    def cycle(self, setpoints: Setpoints) -> tuple[int, Feedback]:
        """One bench cycle: write the setpoints, send the heartbeat, read the feedback; returns
        (heartbeat sent, feedback). A lock-step link's plant advances one `plant_step_s` here."""
        self.write(setpoints)
        hb = self.heartbeat()
        return hb, self.read()

    def heartbeat(self) -> int:
        """Advance and send the heartbeat counter; returns the value sent. Links without a
        separate heartbeat register send it with the next write."""
        self._heartbeat = (self._heartbeat + 1) & 0xFFFF
        self._send_heartbeat(self._heartbeat)
        return self._heartbeat

    def _send_heartbeat(self, value: int) -> None:  # noqa: B027 - optional hook
        pass

    @property
    def zero_mA(self) -> float:
        """The range's zero current (rig signal.range): 0 mA, or 4 mA with 4-20 mA."""
        return self.rig.signal.zero_mA if self.rig is not None else 0.0

    def stop(self) -> None:
        """Zero the setpoints at the range's zero (never 0 mA in 4-20 mA mode, which the PLC's
        NE43 check reads as a wire break) and set the stop bit."""
        z = self.zero_mA
        self.write(Setpoints(z, z, Control.STOP))

    # -- simulation -----------------------------------------------------------------------------
    @property
    def lockstep(self) -> bool:
        """True when the plant advances only when the link cycles (in-process simulation)."""
        return False

    @property
    def plant_step_s(self) -> float | None:
        """Simulated time a lock-step plant advances per cycle (s): its `cycle_s`; None for a
        link whose plant runs on its own clock (real hardware)."""
        return getattr(self, "cycle_s", None) if self.lockstep else None


def url_option(q: dict, key: str, default, kind: type, lo, hi, url: str, unit: str = ""):
    """Pop `key` from a parsed URL query, parse it as `kind` and check lo <= value <= hi (and
    finite): one-line LinkError naming the option otherwise. Every link bounds its options so."""
    text = q.pop(key, None)
    if text is None:
        return default
    try:
        value = kind(text)
    except ValueError:
        value = None
    if value is None and kind is int:  # 0x10, 0o17 as well (CANopen node ids are often written in hex)
        try:
            value = int(text, 0)
        except ValueError:
            pass
    if value is None:
        what = "an integer" if kind is int else "a number"
        raise LinkError(f"link {url!r}: {key}={text!r} is not {what}") from None
    if not (math.isfinite(value) and lo <= value <= hi):
        raise LinkError(f"link {url!r}: {key}={text} is outside {lo:g}..{hi:g}{unit}")
    return value


# Built-in links: scheme -> module that defines it (imported only when its scheme is opened).
# Adding a link is one file and one line here (or an entry point in the shovel_hil.links group).
LINKS: dict[str, str] = {
    "modbus-tcp": "plc_interface.modbus_link",
    "modbus-rtu": "plc_interface.modbus_link",
    "canopen": "plc_interface.canopen_link",
    "fmu": "plc_interface.fmu_link",
    "opcua": "plc_interface.opcua_link",
}

_REGISTRY: dict[str, type[Link]] = {}  # filled by @register_link as modules are imported


def register_link(scheme: str):
    """Class decorator: make `scheme://...` URLs open this link class."""

    def deco(cls):
        cls.scheme = scheme
        _REGISTRY[scheme] = cls
        return cls

    return deco


def _entry_points() -> dict[str, importlib_metadata.EntryPoint]:
    return {ep.name: ep for ep in importlib_metadata.entry_points(group=ENTRY_POINT_GROUP)}


def link_schemes() -> list[str]:
    """Every scheme that can be opened (built in, installed, registered), importing none."""
    return sorted(set(LINKS) | set(_entry_points()) | set(_REGISTRY))


def link_class(scheme: str, url: str = "") -> type[Link]:
    """The class of `scheme`, importing its module (and only it) on first use."""
    cls = _REGISTRY.get(scheme)
    if cls is not None:
        return cls
    where = url or f"{scheme}:"
    if scheme in LINKS:
        module = LINKS[scheme]
        try:
            importlib.import_module(module)
        except ModuleNotFoundError as exc:
            raise LinkError(f"link {where!r}: needs the Python package {exc.name!r} ({module}); install it") from None
        cls = _REGISTRY.get(scheme)
    else:
        ep = _entry_points().get(scheme)
        if ep is not None:
            try:
                cls = ep.load()
            except (ImportError, AttributeError) as exc:
                raise LinkError(f"link {where!r}: the installed link {ep.value!r} cannot be loaded: {exc}") from None
            if not (isinstance(cls, type) and issubclass(cls, Link)):
                raise LinkError(f"link {where!r}: entry point {ep.value!r} is not a Link class")
            cls.scheme = cls.scheme or scheme
            _REGISTRY[scheme] = cls
    if cls is None:
        raise LinkError(f"link {where!r}: unknown scheme {scheme!r}; known: {', '.join(link_schemes())}")
    return cls


def _legacy_signature(cls: type[Link]) -> bool:
    # Links written against `from_url(url, rig, **kw)` (before LinkContext) keep working.
    params = list(inspect.signature(cls.from_url).parameters)
    return len(params) > 1 and params[1] == "rig"


def open_link(url: str, rig: Rig | LinkContext, **kwargs) -> Link:
    """Build (not yet open) the link for `url`. `rig` is the rig (keyword arguments fill the
    LinkContext: surface=, start_yz_m=, boulders=, cycle_s=, fmu_path=, plant_factory=) or a LinkContext.
    Unknown schemes raise LinkError listing the known ones."""
    ctx = rig if isinstance(rig, LinkContext) else LinkContext.make(rig, **kwargs)
    scheme = url.split(":", 1)[0]  # not urlsplit: a malformed rest is the link's to report
    cls = link_class(scheme, url)
    if _legacy_signature(cls):
        return cls.from_url(url, ctx.rig, **ctx.plant_kwargs())
    return cls.from_url(url, ctx)
