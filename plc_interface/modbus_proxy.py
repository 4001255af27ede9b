"""A Modbus-aware TCP proxy that injects bus faults between a bench and a PLC.

    proxy = ModbusProxy("192.168.0.10", 502, faults=[BusFault("latency", at_s=2.0, duration_s=5.0,
                                                               delay_s=0.05)])
    proxy.start()            # listens on 127.0.0.1, a free port unless one is given
    print(proxy.url)         # modbus-tcp://127.0.0.1:PORT: point the bench's link here
    proxy.stop()

It reads whole MBAP frames (Modbus Application Protocol v1.1b3 and Modbus Messaging on TCP/IP
v1.0b: 7-byte header = transaction id, protocol id 0, length, unit id; then the PDU), so each
fault can be limited to chosen function codes and registers and answers stay matched to their
requests. Faults, each active from `at_s` for `duration_s` on the run's timeline:

- latency: hold each matching request `delay_s` before forwarding it;
- jitter: hold each matching request a uniform random 0..`delay_s`;
- drop: forward nothing and answer nothing (the client times out);
- exception: answer at once with exception `exception_code` (the PLC never sees the request);
- corrupt: XOR `xor_mask` into the chosen registers of a write request (6, 16) before it is
  forwarded, or of a read answer (3, 4) before it is returned;
- disconnect: close every connection when it starts and refuse new ones while it lasts.

`probability` (default 1) picks a fraction of the matching requests, with a seeded generator;
`count` limits a fault to the first n requests it matches ("one write dropped").
The timeline starts (t = 0) at the first request that writes the control word with the run bit
set: cycle 0 of the bench's run, whether the bench is this project's runner or not. A PLC's
reaction to bus faults can so be tested without touching its program.

Every request is one asyncio task per connection, so a request held back delays only its own
connection, as a slow network would.
"""

from __future__ import annotations

import asyncio
import logging
import random
import struct
import threading
import time
from collections import Counter
from dataclasses import dataclass, field

from planner.errors import UserError
from plc_interface.link import CTRL_RUN

log = logging.getLogger(__name__)

BUS_KINDS = ("latency", "jitter", "drop", "exception", "corrupt", "disconnect")
READ_FCS = (3, 4)
WRITE_FCS = (6, 16)
MAX_PDU = 253  # Modbus PDU limit: a longer frame is not Modbus


class ProxyError(UserError, RuntimeError):
    """The proxy cannot start (port in use, bad fault) or its upstream is unusable."""


@dataclass(frozen=True)
class BusFault:
    """One bus fault on the timeline (seconds from the run's start)."""

    kind: str
    at_s: float
    duration_s: float
    function_codes: tuple[int, ...] = ()  # empty: every function code
    registers: tuple[int, int] | None = None  # first..last register a request must touch; None: any
    delay_s: float = 0.0
    probability: float = 1.0
    exception_code: int = 4
    xor_mask: int = 0xFFFF
    seed: int = 0
    count: int = 0  # act on the first `count` matching requests only (0: all in the window)

    def __post_init__(self):
        if self.kind not in BUS_KINDS:
            raise ProxyError(f"bus fault kind {self.kind!r}: use one of {', '.join(BUS_KINDS)}")
        if not 0.0 <= self.probability <= 1.0:
            raise ProxyError(f"bus fault {self.kind}: probability {self.probability} outside 0..1")
        if not 1 <= self.exception_code <= 255:
            raise ProxyError(f"bus fault {self.kind}: exception_code {self.exception_code} outside 1..255")

    def active(self, t_s: float | None) -> bool:
        return t_s is not None and self.at_s <= t_s < self.at_s + self.duration_s

    def matches(self, fc: int, span: tuple[int, int] | None) -> bool:
        if self.function_codes and fc not in self.function_codes:
            return False
        if self.registers is None:
            return True
        return span is not None and span[0] <= self.registers[1] and self.registers[0] <= span[1]


@dataclass
class _Request:
    header: bytes
    pdu: bytes

    @property
    def fc(self) -> int:
        return self.pdu[0]

    def span(self) -> tuple[int, int] | None:
        """First and last register the request addresses (None when it addresses none)."""
        if self.fc in (3, 4, 16) and len(self.pdu) >= 5:
            start, count = struct.unpack(">HH", self.pdu[1:5])
            return start, start + max(count, 1) - 1
        if self.fc in (6, 22) and len(self.pdu) >= 3:
            (addr,) = struct.unpack(">H", self.pdu[1:3])
            return addr, addr
        if self.fc == 23 and len(self.pdu) >= 9:
            rs, rc, ws, wc = struct.unpack(">HHHH", self.pdu[1:9])
            return min(rs, ws), max(rs + rc, ws + wc) - 1
        return None

    def written(self) -> dict[int, int]:
        """Register -> value of a write request (6 or 16)."""
        if self.fc == 6 and len(self.pdu) >= 5:
            addr, value = struct.unpack(">HH", self.pdu[1:5])
            return {addr: value}
        if self.fc == 16 and len(self.pdu) >= 6:
            start, count = struct.unpack(">HH", self.pdu[1:5])
            data = self.pdu[6:6 + 2 * count]
            return {start + i: struct.unpack(">H", data[2 * i:2 * i + 2])[0] for i in range(len(data) // 2)}
        return {}


def _xor_registers(pdu: bytes, first_reg: int, data_offset: int, span: tuple[int, int], mask: int) -> bytes:
    """XOR `mask` into the registers of `span` in a PDU whose register data starts at `data_offset`
    and whose first register is `first_reg`."""
    out = bytearray(pdu)
    for reg in range(span[0], span[1] + 1):
        i = data_offset + 2 * (reg - first_reg)
        if 0 <= reg - first_reg and i + 2 <= len(out):
            value = struct.unpack(">H", out[i:i + 2])[0] ^ (mask & 0xFFFF)
            out[i:i + 2] = struct.pack(">H", value)
    return bytes(out)


@dataclass
class _State:
    t0: float | None = None
    applied: Counter = field(default_factory=Counter)


class ModbusProxy:
    """Listen on host:port, forward whole Modbus TCP frames to upstream, apply `faults`."""

    def __init__(self, upstream_host: str, upstream_port: int, faults=(), *, host: str = "127.0.0.1", port: int = 0,
                 control_word_register: int = 2, connect_timeout_s: float = 2.0, clock=time.monotonic):
        self.upstream = (upstream_host, int(upstream_port))
        self.faults = list(faults)
        self._host, self._port = host, port
        self.control_word_register = control_word_register
        self.connect_timeout_s = connect_timeout_s
        self.clock = clock
        self.state = _State()
        self._rngs = {i: random.Random(f.seed * 1000 + i) for i, f in enumerate(self.faults)}
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._ready = threading.Event()
        self._stop: asyncio.Event | None = None
        self._error: BaseException | None = None
        self._writers: set[asyncio.StreamWriter] = set()
        self._disconnected: set[int] = set()
        self._acted: Counter = Counter()
        self.address: tuple[str, int] | None = None
        self.connections = 0

    # -- public ---------------------------------------------------------------------------------
    @property
    def url(self) -> str:
        if self.address is None:
            raise ProxyError("the proxy is not started")
        return f"modbus-tcp://{self.address[0]}:{self.address[1]}"

    @property
    def applied(self) -> Counter:
        """How many requests each fault kind acted on (and "disconnect" per connection closed)."""
        return self.state.applied

    def now_s(self) -> float | None:
        """Time on the run's timeline (None before the run started)."""
        return None if self.state.t0 is None else self.clock() - self.state.t0

    def start_timeline(self, t0: float | None = None) -> None:
        """Start the timeline now (or at monotonic time t0) instead of at the first run write."""
        self.state.t0 = self.clock() if t0 is None else t0

    def start(self, timeout_s: float = 10.0) -> ModbusProxy:
        if self._thread is not None:
            raise ProxyError("the proxy is already started")
        self._thread = threading.Thread(target=self._thread_main, name="modbus-proxy", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout_s) or self._error is not None:
            err = self._error
            self.stop()
            raise ProxyError(f"the proxy did not start on {self._host}:{self._port}: {err}")
        return self

    def stop(self, timeout_s: float = 5.0) -> None:
        if self._thread is None:
            return
        if self._loop is not None and self._stop is not None and not self._loop.is_closed():
            try:
                self._loop.call_soon_threadsafe(self._stop.set)
            except RuntimeError:
                pass
        self._thread.join(timeout_s)
        self._thread = None

    def wait(self) -> None:
        if self._thread is not None:
            while self._thread.is_alive():
                self._thread.join(0.2)

    def __enter__(self) -> ModbusProxy:
        return self if self._thread is not None else self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # -- the loop -------------------------------------------------------------------------------
    def _thread_main(self) -> None:
        try:
            asyncio.run(self._main())
        except BaseException as exc:
            if not self._ready.is_set():
                self._error = exc
                self._ready.set()
            else:
                log.error("modbus proxy stopped on an error: %s", exc)

    async def _main(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        try:
            server = await asyncio.start_server(self._serve, self._host, self._port)
        except OSError as exc:
            raise ProxyError(f"cannot listen on {self._host}:{self._port}: {exc.strerror or exc}") from None
        self.address = (self._host, server.sockets[0].getsockname()[1])
        self._ready.set()
        watcher = None
        if any(f.kind == "disconnect" for f in self.faults):
            watcher = asyncio.create_task(self._disconnect_watch())
        try:
            await self._stop.wait()
        finally:
            if watcher is not None:
                watcher.cancel()
            server.close()
            for w in list(self._writers):
                w.close()
            await server.wait_closed()

    def _active(self, fc: int | None = None, span=None, kind: str | None = None):
        """Active faults (matching fc/span when given), each with its index."""
        t = self.now_s()
        for i, f in enumerate(self.faults):
            if not f.active(t) or (kind is not None and f.kind != kind):
                continue
            if fc is not None and not f.matches(fc, span):
                continue
            yield i, f

    def _picked(self, i: int, f: BusFault) -> bool:
        if f.count and self._acted[i] >= f.count:
            return False
        if f.probability < 1.0 and self._rngs[i].random() >= f.probability:
            return False
        self._acted[i] += 1
        return True

    async def _disconnect_watch(self) -> None:
        """Close every connection when a disconnect fault starts (once per fault)."""
        while True:
            t = self.now_s()
            for i, f in enumerate(self.faults):
                if f.kind == "disconnect" and t is not None and t >= f.at_s and i not in self._disconnected:
                    self._disconnected.add(i)
                    self.state.applied["disconnect"] += len(self._writers)
                    for w in list(self._writers):
                        w.close()
            await asyncio.sleep(0.002)

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        if any(True for _ in self._active(kind="disconnect")):
            self.state.applied["disconnect"] += 1
            writer.close()
            return
        try:
            up_reader, up_writer = await asyncio.wait_for(asyncio.open_connection(*self.upstream),
                                                          self.connect_timeout_s)
        except (OSError, TimeoutError) as exc:
            log.warning("proxy: upstream %s:%d unreachable: %s", *self.upstream, exc)
            writer.close()
            return
        self.connections += 1
        self._writers.update((writer, up_writer))
        try:
            while True:
                req = await self._read_frame(reader)
                if req is None:
                    break
                answer = await self._handle(req, up_reader, up_writer)
                if answer is not None:
                    writer.write(answer)
                    await writer.drain()
        except (OSError, asyncio.IncompleteReadError, ConnectionError):
            pass
        finally:
            self._writers.discard(writer)
            self._writers.discard(up_writer)
            writer.close()
            up_writer.close()

    @staticmethod
    async def _read_frame(reader: asyncio.StreamReader) -> _Request | None:
        try:
            header = await reader.readexactly(7)
        except (asyncio.IncompleteReadError, ConnectionError):
            return None
        length = struct.unpack(">H", header[4:6])[0]
        if not 2 <= length <= MAX_PDU + 1:
            return None  # not Modbus TCP: close the connection rather than guess the framing
        pdu = await reader.readexactly(length - 1)
        return _Request(header, pdu)

    def _note_run_start(self, req: _Request) -> None:
        if self.state.t0 is None and req.fc in WRITE_FCS:
            cw = req.written().get(self.control_word_register)
            if cw is not None and cw & CTRL_RUN:
                self.state.t0 = self.clock()
                log.info("proxy: run started (first write of the run bit); fault timeline at t = 0")

    async def _handle(self, req: _Request, up_reader, up_writer) -> bytes | None:
        self._note_run_start(req)
        fc, span = req.fc, req.span()
        pdu = req.pdu
        corrupt_answer = []
        for i, f in list(self._active(fc, span)):
            if f.kind == "disconnect" or not self._picked(i, f):
                continue
            self.state.applied[f.kind] += 1
            if f.kind == "drop":
                return None
            if f.kind == "exception":
                return req.header[:4] + struct.pack(">H", 3) + req.header[6:7] + bytes([fc | 0x80, f.exception_code])
            if f.kind == "latency":
                await asyncio.sleep(f.delay_s)
            elif f.kind == "jitter":
                await asyncio.sleep(self._rngs[i].uniform(0.0, f.delay_s))
            elif f.kind == "corrupt":
                target = f.registers or span
                if fc == 6 and span is not None:
                    pdu = _xor_registers(pdu, span[0], 3, target, f.xor_mask)
                elif fc == 16 and span is not None:
                    pdu = _xor_registers(pdu, span[0], 6, target, f.xor_mask)
                elif fc in READ_FCS:
                    corrupt_answer.append(f)
        up_writer.write(req.header[:4] + struct.pack(">H", len(pdu) + 1) + req.header[6:7] + pdu)
        await up_writer.drain()
        answer = await self._read_frame(up_reader)
        if answer is None:
            raise ConnectionError("upstream closed")
        out = answer.pdu
        if corrupt_answer and span is not None and out and not out[0] & 0x80:
            for f in corrupt_answer:
                out = _xor_registers(out, span[0], 2, f.registers or span, f.xor_mask)
        return answer.header[:4] + struct.pack(">H", len(out) + 1) + answer.header[6:7] + out
