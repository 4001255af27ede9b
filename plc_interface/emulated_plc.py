"""The emulated PLC: the register map served over Modbus TCP (and optionally RTU on a serial
port or pty) in front of plc_logic and a plant, with a fixed scan cycle.

Layers as pymodbus has them: the pymodbus server owns the wire; a `SimDevice` holds the register
image (holding and input registers in separate blocks, like a PLC's %MW/%IW areas); its write
action refuses out-of-range setpoints with exception 3; a scan task on the server's event loop
reads the holding registers, runs `PlcLogic.scan()` and writes the input registers every
`plc.cycle_s`. The scan and the request handlers share one event loop, so a client never reads
half of a scan's outputs (a float32's two words always belong together).

Requests for any other unit id get exception 11 (gateway target device failed to respond), as a
Modbus TCP gateway answers for an absent unit.

Every function code that writes a holding register (6, 16, 22 mask write, 23 read/write) goes
through the same range check. Modbus has no authentication, so the server guards itself as a
careful PLC does (docs/security.md): it binds 127.0.0.1 unless told otherwise, and binding any
other address needs an allow-list of client networks; one client controls at a time (the first
that writes; the others get exception 6 "server busy" on a write until it disconnects or stops
writing for longer than the watchdog); a connection limit and an idle timeout close what a
forgotten or hostile client leaves open.

    plc = EmulatedPLC(rig, plant_factory)
    plc.start()            # serves on 127.0.0.1, a free port unless one is given
    print(plc.url)         # modbus-tcp://127.0.0.1:PORT?unit=1
    plc.stop()
"""

from __future__ import annotations

import asyncio
import contextlib
import contextvars
import ipaddress
import logging
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from pymodbus.constants import ExcCodes
from pymodbus.framer import FramerType
from pymodbus.server import ModbusSerialServer, ModbusTcpServer
from pymodbus.server.requesthandler import ServerRequestHandler
from pymodbus.simulator import DataType, SimData, SimDevice

from planner.errors import UserError
from plc_interface.modbus_link import quiet_pymodbus
from plc_interface.plc_logic import PlcLogic, ScanResult
from plc_interface.regmap import RegisterCodec
from plc_interface.write_check import FC_READ_HOLDING, WRITE_FCS, feedback_fc, refusal

if TYPE_CHECKING:
    from hil.rig import Rig

log = logging.getLogger(__name__)
quiet_pymodbus()

MAX_CONNECTIONS = 4
IDLE_TIMEOUT_S = 60.0

# The connection whose request is being served (set per request task by _ClientHandler), so the
# write hook knows who writes. None for the RTU port and the scan's own image updates.
_CLIENT: contextvars.ContextVar = contextvars.ContextVar("modbus_client", default=None)


class EmulatedPlcError(UserError, RuntimeError):
    """The emulated PLC cannot start (port in use, serial port missing, plant failed)."""


def is_loopback(host: str) -> bool:
    """True for an address only this machine can reach (127.0.0.0/8, ::1, localhost)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name: it may resolve to anything


def parse_allow(entries) -> tuple:
    """Client networks from strings ("10.0.3.7", "10.0.3.0/24", "::1"); EmulatedPlcError names a
    bad entry."""
    out = []
    for entry in entries:
        try:
            out.append(ipaddress.ip_network(str(entry).strip(), strict=False))
        except ValueError:
            raise EmulatedPlcError(f"allow-list entry {entry!r} is not an IP address or network "
                                   "(e.g. 10.0.3.7 or 10.0.3.0/24)") from None
    return tuple(out)


class _ClientHandler(ServerRequestHandler):
    """One client connection: checked against the allow-list and the connection limit when it
    connects, its last request time kept for the idle timeout, and itself made known to the
    write hook while its request is served."""

    def __init__(self, plc: EmulatedPLC, owner, *args):
        super().__init__(owner, *args)
        self.plc = plc
        self.peer: tuple = ("?", 0)
        self.last_rx_s = time.monotonic()

    def connection_made(self, transport) -> None:
        super().connection_made(transport)
        self.peer = transport.get_extra_info("peername") or ("?", 0)
        self.last_rx_s = time.monotonic()
        refusal = self.plc._refusal(self)
        if refusal:
            self.plc.refused += 1
            log.warning("refused Modbus client %s:%s: %s", self.peer[0], self.peer[1], refusal)
            self.close()
        else:
            self.plc._clients.add(self)

    def callback_data(self, data: bytes, addr=None) -> int:
        self.last_rx_s = time.monotonic()
        return super().callback_data(data, addr)

    async def handle_request(self):
        token = _CLIENT.set(self)
        try:
            await super().handle_request()
        finally:
            _CLIENT.reset(token)

    @property
    def open(self) -> bool:
        return self.transport is not None and not self.is_closing


class _GuardedTcpServer(ModbusTcpServer):
    def __init__(self, plc: EmulatedPLC, *args, **kwargs):
        self._plc = plc
        super().__init__(*args, **kwargs)

    def callback_new_connection(self):
        return _ClientHandler(self._plc, self, self.trace_packet, self.trace_pdu, self.trace_connect)


class ServerThread:
    """The lifecycle both emulated PLCs share: an asyncio loop in a background thread that sets
    `_ready` once serving (or `_error` if it could not start), and stops when `_stop_event` is
    set. Subclasses provide `_main` (the coroutine), `_plant_factory` and these attributes."""

    _thread: threading.Thread | None
    _ready: threading.Event
    _error: BaseException | None
    _loop: asyncio.AbstractEventLoop | None
    _stop_event: asyncio.Event | None

    _what = "emulated PLC"  # how the log names it
    _log = log

    def _thread_main(self) -> None:
        try:
            asyncio.run(self._main())
        except BaseException as exc:  # reported to start() or logged
            if not self._ready.is_set():
                self._error = exc
                self._ready.set()
            else:
                self._log.error("%s stopped on an error: %s", self._what, exc)

    @contextlib.contextmanager
    def _plant(self):
        """The plant from `_plant_factory()`, in this (the server's) thread; a plant that is a
        context manager is entered here and exited when the server stops."""
        try:
            plant_obj = self._plant_factory()
        except UserError:
            raise
        except Exception as exc:
            raise EmulatedPlcError(f"the plant did not start: {exc}") from exc
        entered = hasattr(plant_obj, "__enter__")
        plant = plant_obj.__enter__() if entered else plant_obj
        try:
            yield plant
        finally:
            if entered:
                plant_obj.__exit__(None, None, None)

    def _start_thread(self, thread_name: str, what: str, timeout_s: float):
        if self._thread is not None:
            raise EmulatedPlcError(f"{what} is already started")
        self._thread = threading.Thread(target=self._thread_main, name=thread_name, daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise EmulatedPlcError(f"{what} did not start within {timeout_s} s")
        if self._error is not None:
            self._thread.join(5)
            self._thread = None
            err = self._error
            if isinstance(err, UserError):
                raise err
            raise EmulatedPlcError(f"{what} did not start: {err}") from err
        return self

    def _stop_thread(self, timeout_s: float) -> bool:
        """Ask the loop to stop and join the thread; False if it was not running."""
        if self._thread is None:
            return False
        if self._loop is not None and self._stop_event is not None and not self._loop.is_closed():
            try:
                self._loop.call_soon_threadsafe(self._stop_event.set)
            except RuntimeError:
                pass  # loop already closed
        self._thread.join(timeout_s)
        self._thread = None
        return True


class EmulatedPLC(ServerThread):
    """A Modbus TCP (+ optional RTU) server around PlcLogic and a plant, scanning every cycle_s.

    plant_factory() is called in the server's thread and returns the plant (or a context manager
    yielding it: it is entered there and exited on stop), so an FMU instance lives in one thread.

    allow: client addresses or networks that may connect (None: whoever reaches the port, only
    accepted on a loopback host). shared_control: let every client write (a bench with two
    masters on purpose); otherwise one controls at a time.
    """

    def __init__(
        self,
        rig: Rig,
        plant_factory: Callable[[], Any],
        host: str = "127.0.0.1",
        port: int = 0,
        *,
        rtu_port: str | None = None,
        rtu_baudrate: int = 19200,
        rtu_parity: str = "N",
        cycle_s: float | None = None,
        plant_fault_mask: int = 0,
        clock: Callable[[], float] = time.monotonic,
        allow=None,
        max_connections: int = MAX_CONNECTIONS,
        idle_timeout_s: float = IDLE_TIMEOUT_S,
        shared_control: bool = False,
    ):
        if allow is None and not is_loopback(host):
            raise EmulatedPlcError(
                f"binding {host} exposes an unauthenticated Modbus server to the network: give the "
                "clients allowed to connect (--allow ADDRESS[/BITS]) or bind 127.0.0.1")
        if not max_connections >= 1:
            raise EmulatedPlcError(f"max_connections must be at least 1, got {max_connections}")
        if not idle_timeout_s > 0:
            raise EmulatedPlcError(f"idle_timeout_s must be positive, got {idle_timeout_s}")
        self.allow = None if allow is None else parse_allow(allow)
        self.max_connections = int(max_connections)
        self.idle_timeout_s = float(idle_timeout_s)
        self.shared_control = bool(shared_control)
        if not is_loopback(host):
            log.warning("the emulated PLC binds %s: anyone on that network who is on the allow-list (%s) "
                        "can move the plant; Modbus has no authentication (docs/security.md)",
                        host, ", ".join(map(str, self.allow)))
        self._controller: _ClientHandler | None = None
        self._clients: set[_ClientHandler] = set()
        self._control_s = 0.0
        self.refused = 0  # connections refused (allow-list, limit)
        self.refused_writes = 0  # writes refused to a client that does not control
        self.rig = rig
        self.codec = RegisterCodec.from_rig(rig)
        self.unit_id = rig.plc.unit_id
        self.cycle_s = cycle_s if cycle_s is not None else rig.plc.cycle_s
        self._plant_factory = plant_factory
        self._host = host
        self._port = port
        self._rtu = (rtu_port, rtu_baudrate, rtu_parity)
        self._clock = clock
        self._fault_mask = plant_fault_mask
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._ready = threading.Event()
        self._stop_event: asyncio.Event | None = None
        self._error: BaseException | None = None
        self.address: tuple[str, int] | None = None
        self.logic: PlcLogic | None = None
        self.last_scan: ScanResult | None = None
        self.scans = 0
        self.overruns = 0
        self.max_scan_s = 0.0

    # -- public ---------------------------------------------------------------------------------
    @property
    def url(self) -> str:
        if self.address is None:
            raise EmulatedPlcError("the emulated PLC is not started")
        host, port = self.address
        return f"modbus-tcp://{host}:{port}?unit={self.unit_id}"

    @property
    def running(self) -> bool:
        """True while the server thread serves and scans."""
        return self._thread is not None and self._thread.is_alive()

    def start(self, timeout_s: float = 20.0) -> EmulatedPLC:
        """Start serving in a background thread; returns once the port listens."""
        return self._start_thread("emulated-plc", "the emulated PLC", timeout_s)

    def stop(self, timeout_s: float = 10.0) -> None:
        """Stop scanning, close the servers and the plant. Safe to call twice."""
        self._stop_thread(timeout_s)

    def wait(self) -> None:
        """Block until the server stops (after stop() from another thread or a failure)."""
        if self._thread is not None:
            while self._thread.is_alive():
                self._thread.join(0.2)

    def __enter__(self) -> EmulatedPLC:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # -- register image ---------------------------------------------------------------------------
    def _device(self) -> SimDevice:
        r = self.codec.registers
        feedback = [SimData(a, count=w, values=0, datatype=DataType.REGISTERS) for _n, a, w in r.input_layout()]
        holding = [SimData(a, count=w, values=0, datatype=DataType.REGISTERS) for _n, a, w in r.holding_layout()]
        if r.feedback_table == "holding":  # one block both ways, as an S7 MB_SERVER data block
            # pymodbus needs an input block: a placeholder the access hook refuses (exception 2).
            holding = sorted(holding + feedback, key=lambda d: d.address)
            inputs = [SimData(0, values=0, datatype=DataType.REGISTERS)]
        else:
            inputs = feedback
        coils = [SimData(0, values=0, datatype=DataType.BITS)]  # pymodbus needs one; the hook refuses it
        return SimDevice(
            id=self.unit_id,
            simdata=(coils, list(coils), holding, inputs),
            action=self._on_access,
        )

    @staticmethod
    def _absent_unit() -> SimDevice:
        async def refuse(*_args) -> ExcCodes:
            return ExcCodes.GATEWAY_NO_RESPONSE

        # id 0 catches every unit id not defined; it covers the whole address range so the
        # refusal does not depend on the address asked for.
        return SimDevice(id=0, simdata=[SimData(0, count=65535, values=0, datatype=DataType.REGISTERS)], action=refuse)

    async def _on_access(self, function_code, start_address, address, count, registers, set_values):
        """Access hook: what plc_interface/write_check.py refuses (exception 2 for coils and
        discrete inputs, exception 3 for a setpoint above plc.setpoint_max_mA through any write
        function code), then a write from a client that does not control (exception 6)."""
        code = refusal(self.codec, function_code, address, set_values)
        if code is not None:
            return ExcCodes(code)
        if function_code not in WRITE_FCS or not set_values:
            return None
        client = _CLIENT.get()
        if client is not None and not self._may_write(client):
            self.refused_writes += 1
            return ExcCodes.DEVICE_BUSY
        return None

    # -- who may connect, who may write -----------------------------------------------------------
    def _refusal(self, client: _ClientHandler) -> str:
        """Why a new connection is refused ("" if it is accepted)."""
        if self.allow is not None:
            try:
                ip = ipaddress.ip_address(str(client.peer[0]).split("%")[0])
            except ValueError:
                return f"address {client.peer[0]!r} not understood"
            mapped = getattr(ip, "ipv4_mapped", None)
            if not any(ip in net or (mapped is not None and mapped in net) for net in self.allow):
                return "not on the allow-list"
        # Counted here, not from the server's table: asyncio creates the protocols of a burst of
        # connections before it tells the first one it is connected.
        self._clients = {c for c in self._clients if c.open}
        if len(self._clients) >= self.max_connections:
            return f"connection limit {self.max_connections} reached"
        return ""

    def _may_write(self, client: _ClientHandler) -> bool:
        """One controlling client: the first that writes; control passes when it disconnects or
        has not written for longer than the watchdog (the PLC has then stopped the drives)."""
        if self.shared_control:
            return True
        now = time.monotonic()
        ctl = self._controller
        if ctl is client:
            self._control_s = now
            return True
        if ctl is None or not ctl.open or now - self._control_s > self.rig.plc.watchdog_s:
            if ctl is not None:
                log.info("Modbus client %s:%s takes control from %s:%s", *client.peer[:2], *ctl.peer[:2])
            self._controller, self._control_s = client, now
            return True
        log.warning("refused a write from %s:%s: %s:%s controls the PLC (exception 6)", *client.peer[:2], *ctl.peer[:2])
        return False

    async def _idle_loop(self) -> None:
        """Close connections that sent nothing for idle_timeout_s."""
        period = min(1.0, self.idle_timeout_s / 4)
        while True:
            await asyncio.sleep(period)
            now = time.monotonic()
            for conn in list(self._clients):
                if conn.open and now - conn.last_rx_s > self.idle_timeout_s:
                    log.warning("closed Modbus client %s:%s: idle for more than %g s", *conn.peer[:2],
                                self.idle_timeout_s)
                    conn.close()

    # -- the thread and its loop --------------------------------------------------------------------
    async def _main(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._stop_event = asyncio.Event()
        servers = []
        with self._plant() as plant:
            try:
                self.logic = PlcLogic(self.rig, plant, plant_fault_mask=self._fault_mask)
                devices = [self._device(), self._absent_unit()]
                tcp = _GuardedTcpServer(self, devices, address=(self._host, self._port))
                if not await tcp.listen():
                    raise EmulatedPlcError(f"cannot listen on {self._host}:{self._port} (port in use?)")
                servers.append(tcp)
                sock = tcp.transport.sockets[0]
                self.address = (self._host, sock.getsockname()[1])
                rtu_port, baud, parity = self._rtu
                if rtu_port:
                    rtu = ModbusSerialServer(devices, framer=FramerType.RTU, port=rtu_port, baudrate=baud, parity=parity)
                    rtu.context = tcp.context  # one register image behind both transports
                    if not await rtu.listen():
                        raise EmulatedPlcError(f"cannot open serial port {rtu_port}")
                    servers.append(rtu)
                self._server = tcp
                await self._publish(await self._scan_once())
                self._ready.set()
                log.info("emulated PLC serving %s", self.url)
                idle = asyncio.create_task(self._idle_loop())
                try:
                    await self._scan_loop()
                finally:
                    idle.cancel()
            finally:
                for s in servers:
                    await s.shutdown()

    @property
    def _feedback_fc(self) -> int:
        return feedback_fc(self.codec)

    async def _read_holding(self) -> dict[int, int]:
        image: dict[int, int] = {}
        for start, count in self.codec.holding_runs:
            values = await self._server.async_getValues(self.unit_id, FC_READ_HOLDING, start, count)
            image.update({start + i: int(v) for i, v in enumerate(values)})
        return image

    async def _scan_once(self) -> ScanResult:
        command, heartbeat = self.codec.decode_setpoints(await self._read_holding())
        result = self.logic.scan(command, heartbeat, self._clock())
        self.scans += 1
        return result

    async def _publish(self, result: ScanResult) -> None:
        self.last_scan = result
        image = self.codec.encode_feedback(result.feedback)
        for start, values in self.codec.image_to_blocks(image, self.codec.input_runs):
            await self._server.async_setValues(self.unit_id, self._feedback_fc, start, values)

    async def _scan_loop(self) -> None:
        """Fixed-rate scans on an absolute schedule; a late scan is counted, not made up for."""
        next_s = self._clock() + self.cycle_s
        while not self._stop_event.is_set():
            delay = next_s - self._clock()
            if delay > 0:
                try:
                    await asyncio.wait_for(self._stop_event.wait(), delay)
                    break
                except TimeoutError:
                    pass
            t0 = self._clock()
            await self._publish(await self._scan_once())
            self.max_scan_s = max(self.max_scan_s, self._clock() - t0)
            next_s += self.cycle_s
            if self._clock() > next_s:
                self.overruns += 1
                next_s = self._clock() + self.cycle_s
