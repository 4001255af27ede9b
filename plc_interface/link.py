"""The Link seam: one small interface that hardware and simulation both implement.

A link is opened by URL (`open_link("modbus-tcp://127.0.0.1:5020", rig)`); the scheme picks the
class from a registry, as python-can's `Bus(interface=...)` does. Per cycle the runner calls
`write(setpoints)`, `heartbeat()` and `read()`; `stop()` zeroes the setpoints and disables the
drives. Every link measures its own round trip (`last_write_rtt_s`, `last_read_rtt_s`).
"""

from __future__ import annotations

import abc
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING
from urllib.parse import urlsplit

from planner.errors import UserError

if TYPE_CHECKING:
    from hil.rig import Rig


class LinkError(UserError, RuntimeError):
    """A link that cannot do what was asked; the message names the device, register or node."""


class LinkTimeout(LinkError):
    """The device did not answer in time."""


class LinkLost(LinkError):
    """The connection to the device is gone (refused, reset, closed)."""


# Control-word bits (bench -> PLC) and status-word bits (PLC -> bench), as the register map says.
CTRL_ENABLE = 1 << 0
CTRL_RUN = 1 << 1
CTRL_FAULT_RESET = 1 << 2
CTRL_STOP = 1 << 3

STATUS_READY = 1 << 0
STATUS_RUNNING = 1 << 1
STATUS_FAULT = 1 << 2
STATUS_WATCHDOG = 1 << 3
STATUS_WIRE_BREAK = 1 << 4
STATUS_STOPPED = 1 << 5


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
    """Base of every link. Use as a context manager: `with open_link(url, rig) as link: ...`."""

    scheme: str = ""

    def __init__(self) -> None:
        self.last_write_rtt_s: float = 0.0
        self.last_read_rtt_s: float = 0.0
        self._heartbeat: int = 0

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

    def heartbeat(self) -> int:
        """Advance and send the heartbeat counter; returns the value sent. Links without a
        separate heartbeat register send it with the next write."""
        self._heartbeat = (self._heartbeat + 1) & 0xFFFF
        self._send_heartbeat(self._heartbeat)
        return self._heartbeat

    def _send_heartbeat(self, value: int) -> None:  # noqa: B027 - optional hook
        pass

    def stop(self) -> None:
        """Zero the setpoints and disable the drives."""
        self.write(Setpoints(0.0, 0.0, CTRL_STOP))

    @property
    def lockstep(self) -> bool:
        """True when the plant advances only when the link is written (in-process simulation)."""
        return False


_REGISTRY: dict[str, Callable[..., Link]] = {}


def register_link(scheme: str):
    """Class decorator: make `scheme://...` URLs open this link class."""

    def deco(cls):
        cls.scheme = scheme
        _REGISTRY[scheme] = cls
        return cls

    return deco


def _load_builtin_links(scheme: str | None = None) -> None:
    # Imported lazily so that `import plc_interface.link` needs none of pymodbus, can, fmpy;
    # asyncua (about 1 s to import) only when an opcua: URL is opened or the schemes are listed.
    import importlib

    mods = ["plc_interface.modbus_link", "plc_interface.canopen_link", "plc_interface.fmu_link"]
    if scheme in (None, "opcua"):
        mods.append("plc_interface.opcua_link")
    for mod in mods:
        try:
            importlib.import_module(mod)
        except ModuleNotFoundError as exc:
            if exc.name != mod:
                raise


def link_schemes() -> list[str]:
    _load_builtin_links()
    return sorted(_REGISTRY)


def open_link(url: str, rig: Rig, **kwargs) -> Link:
    """Build (not yet open) the link for `url`. Unknown schemes raise LinkError listing the known ones."""
    scheme = urlsplit(url).scheme if "://" in url else url.split(":", 1)[0]
    _load_builtin_links(scheme)
    cls = _REGISTRY.get(scheme)
    if cls is None:
        _load_builtin_links()  # list every known scheme in the message
        raise LinkError(f"link {url!r}: unknown scheme {scheme!r}; known: {', '.join(sorted(_REGISTRY))}")
    return cls.from_url(url, rig, **kwargs)
