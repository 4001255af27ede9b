"""Modbus TCP and RTU links: `modbus-tcp://host:port?unit=1&timeout=0.5` and
`modbus-rtu:///dev/ttyUSB0?baud=19200&parity=N&unit=1`.

A thin adapter over pymodbus's synchronous clients (pymodbus stays behind this file). Per cycle:
`write()` sends setpoints, control word and heartbeat in one request per contiguous block of
holding registers (one request with the default map); `read()` reads the input registers in one
request per contiguous block (one with the default map). Each measures its own round trip.

Errors, each a LinkError a bench engineer can act on:
- unreachable at open (refused, no route, no such serial port): LinkUnreachable (a LinkLost);
- no answer in time: LinkTimeout (the connection is then dropped, so a late answer cannot be
  taken for the next request's);
- an exception response: ModbusExceptionError naming the code; exceptions 10/11 (gateway) as
  WrongUnitId;
- a setpoint outside 0..plc.setpoint_max_mA: SetpointOutOfRange, before anything is sent.

Reconnect policy: a request that finds the connection gone (reset, closed by the peer) closes
the socket, reconnects once (connect timeout = the link timeout) and repeats the request once;
if that fails too the link raises LinkLost and the runner stops the run. Timeouts are not
repeated beyond `retries` (the PLC cycle decides, not the client); meanwhile the PLC's watchdog
stops the drives if the heartbeat stops.
"""

from __future__ import annotations

import logging
import os
import socket
import time
from typing import TYPE_CHECKING
from urllib.parse import parse_qsl, urlsplit

from pymodbus.client import ModbusSerialClient, ModbusTcpClient
from pymodbus.exceptions import ConnectionException, ModbusException, ModbusIOException
from pymodbus.framer import FramerType

from plc_interface.link import (
    Feedback,
    Link,
    LinkContext,
    LinkError,
    LinkLost,
    LinkTimeout,
    Setpoints,
    register_link,
    url_option,
)
from plc_interface.regmap import RegisterCodec

if TYPE_CHECKING:
    from hil.rig import Rig

log = logging.getLogger(__name__)


def quiet_pymodbus() -> None:
    """pymodbus logs each failed request at ERROR with a frame dump; the links raise one
    LinkError saying the same, so its logger stays quiet unless the user configured it."""
    pm = logging.getLogger("pymodbus.logging")
    if pm.level == logging.NOTSET:
        pm.setLevel(logging.CRITICAL)


quiet_pymodbus()

# Modbus exception codes (Modbus Application Protocol v1.1b3, section 7).
EXCEPTION_NAMES = {
    1: "illegal function",
    2: "illegal data address",
    3: "illegal data value",
    4: "server device failure",
    5: "acknowledge",
    6: "server device busy",
    8: "memory parity error",
    10: "gateway path unavailable",
    11: "gateway target device failed to respond",
}
EXCEPTION_HINTS = {
    2: "the device does not serve these registers: check the [registers] map (or a preset: hil rig presets)",
    3: "the device refused the value: out of its range",
    10: "no such unit behind the gateway: check plc.unit_id or ?unit=",
    11: "no such unit behind the gateway: check plc.unit_id or ?unit=",
}
PARITY = {"n": "N", "none": "N", "e": "E", "even": "E", "o": "O", "odd": "O"}


class LinkUnreachable(LinkLost):
    """The device could not be reached at all when the link opened."""


class ModbusExceptionError(LinkError):
    """The device answered with a Modbus exception response."""

    def __init__(self, message: str, code: int):
        super().__init__(message)
        self.code = code


class WrongUnitId(ModbusExceptionError):
    """The gateway/PLC says the unit id asked for is not there."""


# Bounds of the URL options (the rig's [plc] section has the same ones): a value outside them
# is refused with one line naming the option, before anything is opened.
TIMEOUT_RANGE_S = (0.001, 60.0)
OPEN_TIMEOUT_S = 1.0  # the requests of open() (before the run: no watchdog is counting yet)
RETRIES_RANGE = (0, 10)
BAUD_RANGE = (50, 4_000_000)


def split_url(url: str):
    """urlsplit with its ValueError (an unclosed "[" of an IPv6 host, a bad port) as a LinkError."""
    try:
        parts = urlsplit(url)
        parts.port  # noqa: B018 - parsed lazily; raises on a port that is not a number
    except ValueError as exc:
        raise LinkError(f"link {url!r}: not a valid URL ({exc})") from None
    return parts


class ModbusLink(Link):
    """Shared part of the TCP and RTU links (the client differs, the requests do not)."""

    def __init__(self, url: str, rig: Rig, *, unit_id: int, timeout_s: float, retries: int):
        super().__init__(rig)
        self.url = url
        self.codec = RegisterCodec.from_rig(rig)
        self.unit_id = unit_id
        self.timeout_s = timeout_s
        self.retries = retries
        self.client = None
        self._wrote_since_heartbeat = False
        self.reconnects = 0
        self._request_timeout_s = timeout_s  # what a request waits now (the open allows more)

    # -- to be provided by TCP/RTU --------------------------------------------------------------
    def _make_client(self):  # pragma: no cover - abstract
        raise NotImplementedError

    def _unreachable_reason(self) -> str:  # pragma: no cover - abstract
        return "no connection"

    @property
    def device(self) -> str:
        return f"{self.url.split('?', 1)[0]} unit {self.unit_id}"

    # -- lifecycle ------------------------------------------------------------------------------
    def open(self) -> None:
        """Connect within the timeout, probe the extras once and read the feedback once (proves
        the unit answers and serves the core map)."""
        self.client = self._make_client()
        if not self.client.connect():
            reason = self._unreachable_reason()
            self.close()
            raise LinkUnreachable(f"{self.device}: cannot connect: {reason}")
        # The PLC is not running yet (no watchdog counts), and a first answer is often slow (a
        # PLC setting up the connection, a busy bench): the open's requests may take up to
        # OPEN_TIMEOUT_S; the cycle's requests then have the rig's timeout again.
        self._set_timeout(max(self.timeout_s, OPEN_TIMEOUT_S))
        try:
            self._probe_extras()
            self.read()
        except LinkError:
            self.close()
            raise
        finally:
            if self.client is not None:
                self._set_timeout(self.timeout_s)

    def _set_timeout(self, timeout_s: float) -> None:
        self._request_timeout_s = timeout_s
        self.client.comm_params.timeout_connect = timeout_s  # read per request by the TCP client
        port = getattr(self.client, "socket", None)
        if port is not None and hasattr(port, "write_timeout"):  # a serial port keeps its own
            port.timeout = port.write_timeout = timeout_s

    def _probe_extras(self) -> None:
        """One read of the extras (registers.extra_inputs): exception 2 means this PLC serves the
        core map only; the link then reads the core map and says so once (`notices`)."""
        full = RegisterCodec.from_rig(self.rig)
        self.codec = full
        if not full.extra_runs:
            return
        (start, _), (last, count) = full.extra_runs[0], full.extra_runs[-1]
        try:
            self._read_blocks(f"{self.feedback_kind} (extras)", full.extra_runs, self._feedback_reader())
        except ModbusExceptionError as exc:
            if exc.code != 2:
                raise
            self.codec = full.without_extras()
            names = ", ".join(self.rig.registers.extra_inputs)
            self.notices.append(
                f"{self.device}: {self.feedback_kind} registers {start}..{last + count - 1} (extras: {names}) "
                "not served (exception 2); reading the core map only: fill factor N/A, energy from speeds and forces"
            )
            log.warning("%s", self.notices[-1])

    @property
    def feedback_kind(self) -> str:
        return self.rig.registers.feedback_table

    def _feedback_reader(self):
        """FC4 for feedback in input registers, FC3 when the PLC publishes it in holding registers."""
        if self.feedback_kind == "holding":
            return self._open_client().read_holding_registers
        return self._open_client().read_input_registers

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
            self.client = None

    def _reconnect(self) -> bool:
        self.reconnects += 1
        log.warning("%s: connection lost, reconnecting once", self.device)
        self.client.close()
        return self.client.connect()

    # -- requests -------------------------------------------------------------------------------
    def _exception(self, what: str, rr) -> ModbusExceptionError:
        code = int(rr.exception_code)  # pymodbus's error responses (isError()) always carry one
        name = EXCEPTION_NAMES.get(code, "unknown exception")
        hint = EXCEPTION_HINTS.get(code)
        msg = f"{self.device}: {what}: exception {code} ({name})" + (f"; {hint}" if hint else "")
        cls = WrongUnitId if code in (10, 11) else ModbusExceptionError
        return cls(msg, code)

    def _open_client(self):
        """The client, or LinkLost when the link is not open (never closed or closed since)."""
        if self.client is None:
            raise LinkLost(f"{self.device}: link is not open")
        return self.client

    def _request(self, what: str, fn, *args, **kwargs):
        for attempt in (0, 1):
            try:
                rr = fn(*args, device_id=self.unit_id, **kwargs)
            except ModbusIOException as exc:
                # Drop the connection: a late answer must not be read as the next request's.
                self.client.close()
                if "No response" not in str(exc):  # an answer for another unit or transaction
                    raise LinkError(f"{self.device}: {what}: mismatched answer: {exc}") from None
                hint = " (wrong unit id, baud rate or parity?)" if isinstance(self, ModbusRtuLink) else ""
                raise LinkTimeout(f"{self.device}: {what}: no answer within {self._request_timeout_s} s{hint}") from None
            except (ConnectionException, OSError):  # a reset socket surfaces as a bare OSError
                if attempt == 0 and self._reconnect():
                    continue
                self.client.close()
                raise LinkLost(f"{self.device}: {what}: connection lost and one reconnect failed") from None
            except ModbusException as exc:
                raise LinkError(f"{self.device}: {what}: {exc}") from None
            if rr.isError():
                raise self._exception(what, rr)
            return rr
        raise AssertionError("unreachable")  # pragma: no cover

    def _write_image(self, image: dict[int, int]) -> None:
        for start, values in self.codec.image_to_blocks(image, self.codec.holding_runs):
            self._request(
                f"writing holding registers {start}..{start + len(values) - 1}",
                self._open_client().write_registers,
                start,
                values,
            )

    def write(self, setpoints: Setpoints) -> None:
        image = self.codec.encode_setpoints(setpoints, self._heartbeat)
        t0 = time.perf_counter()
        self._write_image(image)
        self.last_write_rtt_s = time.perf_counter() - t0
        self._wrote_since_heartbeat = True

    def _send_heartbeat(self, value: int) -> None:
        # The heartbeat rides in the next write (one request per cycle); only a heartbeat with
        # no write since the previous one goes out on its own.
        if not self._wrote_since_heartbeat:
            addr = self.codec.registers.heartbeat
            self._request(f"writing heartbeat register {addr}", self._open_client().write_register, addr, value)
        self._wrote_since_heartbeat = False

    def _read_blocks(self, kind: str, runs, fn) -> list[tuple[int, list[int]]]:
        """Read each run of `kind` registers ("input" or "holding"); a short answer is an error."""
        blocks = []
        for start, count in runs:
            rr = self._request(f"reading {kind} registers {start}..{start + count - 1}", fn, start, count=count)
            if len(rr.registers) < count:
                raise LinkError(f"{self.device}: asked for {count} {kind} registers at {start}, got {len(rr.registers)}")
            blocks.append((start, rr.registers[:count]))
        return blocks

    def read(self) -> Feedback:
        t0 = time.perf_counter()
        blocks = self._read_blocks(self.feedback_kind, self.codec.input_runs, self._feedback_reader())
        self.last_read_rtt_s = time.perf_counter() - t0
        return self.codec.decode_feedback(self.codec.blocks_to_image(blocks))

    def read_holding(self) -> tuple[Setpoints, int]:
        """Read back what the PLC holds (setpoints, control word, heartbeat) - for `hil link check`."""
        blocks = self._read_blocks("holding", self.codec.holding_runs, self._open_client().read_holding_registers)
        return self.codec.decode_setpoints(self.codec.blocks_to_image(blocks))

    # -- URL ------------------------------------------------------------------------------------
    @staticmethod
    def _common_query(url: str, rig: Rig) -> tuple[dict, int, float, int]:
        q = dict(parse_qsl(split_url(url).query, keep_blank_values=True))
        unit = url_option(q, "unit", rig.plc.unit_id, int, 0, 255, url)
        retries = url_option(q, "retries", rig.plc.retries, int, *RETRIES_RANGE, url)
        timeout = url_option(q, "timeout", rig.plc.timeout_s, float, *TIMEOUT_RANGE_S, url, " s")
        return q, unit, timeout, retries

    @staticmethod
    def _reject_extra(url: str, q: dict) -> None:
        if q:
            raise LinkError(f"link {url!r}: unknown option(s) {', '.join(sorted(q))}")


@register_link("modbus-tcp")
class ModbusTcpLink(ModbusLink):
    """Modbus TCP client link (default port 502)."""

    def __init__(self, url: str, rig: Rig, *, host: str, port: int, unit_id: int, timeout_s: float, retries: int):
        super().__init__(url, rig, unit_id=unit_id, timeout_s=timeout_s, retries=retries)
        self.host = host
        self.port = port

    @classmethod
    def from_url(cls, url: str, ctx: LinkContext) -> ModbusTcpLink:
        # The context's plant fields (surface, start pose) are for in-process plants; a PLC has its own.
        rig = ctx.rig
        parts = split_url(url)
        q, unit, timeout, retries = cls._common_query(url, rig)
        cls._reject_extra(url, q)
        if not parts.hostname:
            raise LinkError(f"link {url!r}: no host (modbus-tcp://HOST:PORT)")
        port = 502 if parts.port is None else parts.port
        if port < 1:  # urlsplit itself refuses ports above 65535
            raise LinkError(f"link {url!r}: port {port} is outside 1..65535 (none given: 502)")
        return cls(url, rig, host=parts.hostname, port=port, unit_id=unit, timeout_s=timeout, retries=retries)

    def _make_client(self):
        return ModbusTcpClient(self.host, port=self.port, timeout=self.timeout_s, retries=self.retries)

    def _unreachable_reason(self) -> str:
        try:
            with socket.create_connection((self.host, self.port), timeout=self.timeout_s):
                return "connection closed at once"
        except TimeoutError:
            return f"no answer within {self.timeout_s} s (host down or port filtered?)"
        except OSError as exc:
            return f"{exc.strerror or exc} (is the PLC on, and is {self.host}:{self.port} right?)"


@register_link("modbus-rtu")
class ModbusRtuLink(ModbusLink):
    """Modbus RTU client link on a serial port (`modbus-rtu:///dev/ttyUSB0?baud=19200&parity=E`)."""

    def __init__(self, url: str, rig: Rig, *, port: str, baudrate: int, parity: str, stopbits: int,
                 unit_id: int, timeout_s: float, retries: int):
        super().__init__(url, rig, unit_id=unit_id, timeout_s=timeout_s, retries=retries)
        self.port = port
        self.baudrate = baudrate
        self.parity = parity
        self.stopbits = stopbits

    @classmethod
    def from_url(cls, url: str, ctx: LinkContext) -> ModbusRtuLink:
        rig = ctx.rig
        parts = split_url(url)
        q, unit, timeout, retries = cls._common_query(url, rig)
        port = parts.path
        if not port:
            raise LinkError(f"link {url!r}: no serial port (modbus-rtu:///dev/ttyX?baud=...)")
        baud = url_option(q, "baud", 19200, int, *BAUD_RANGE, url, " bit/s")
        stopbits = url_option(q, "stopbits", 1, int, 1, 2, url)
        parity_in = q.pop("parity", "N")
        parity = PARITY.get(parity_in.lower())
        if parity is None:
            raise LinkError(f"link {url!r}: parity {parity_in!r}: use N, E or O")
        cls._reject_extra(url, q)
        return cls(url, rig, port=port, baudrate=baud, parity=parity, stopbits=stopbits,
                   unit_id=unit, timeout_s=timeout, retries=retries)

    @property
    def device(self) -> str:
        return f"{self.port} ({self.baudrate} {self.parity}{self.stopbits}) unit {self.unit_id}"

    def _make_client(self):
        return ModbusSerialClient(self.port, framer=FramerType.RTU, baudrate=self.baudrate, parity=self.parity,
                                  stopbits=self.stopbits, timeout=self.timeout_s, retries=self.retries)

    def _unreachable_reason(self) -> str:
        if not os.path.exists(self.port):
            return "no such serial port"
        if not os.access(self.port, os.R_OK | os.W_OK):
            return "permission denied (is the user in the dialout group?)"
        return "the serial port cannot be opened"
