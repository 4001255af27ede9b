"""The emulated PLC over OPC UA: the rig's `[opcua]` node map served by an asyncua server in
front of the same PlcLogic and plant as the Modbus emulated PLC (plc_interface/emulated_plc.py),
with a fixed scan cycle.

The server and the scan share one event loop in a thread of their own: each scan reads the
setpoint nodes from the address space, runs `PlcLogic.scan()` and writes every feedback node,
with no await between the writes, so a client's Read never returns half of a scan's outputs and
a subscription gets one data change per node per scan.

Address space: an object `HIL` under Objects (browse names in the namespace `namespace_uri`)
holds one variable per node of the map, at the node id the map gives (`s=HIL.heartbeat` ->
`ns=<index of namespace_uri>;s=HIL.heartbeat`). Bench -> PLC variables (setpoints, control
word, heartbeat) are writable, the feedback variables are read-only. A setpoint write above
plc.setpoint_max_mA is refused with BadOutOfRange, as the Modbus emulator refuses it with
exception 3.

Security: the endpoints offered are chosen by `security` ("None", "Sign", "SignAndEncrypt";
Basic256Sha256), with a self-signed server certificate made in `cert_dir` on first use. With
`trust_dir` only the client certificates in that folder are accepted (otherwise any). With
`users` given ({name: password}) anonymous sessions are refused and a wrong password gets
BadUserAccessDenied.

    plc = EmulatedOpcUaPLC(rig, plant_factory).start()   # 127.0.0.1, a free port by default
    print(plc.url)                                       # opcua://127.0.0.1:PORT/
    plc.stop()
"""

from __future__ import annotations

import asyncio
import logging
import socket
import tempfile
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from planner import signal as sig
from plc_interface.emulated_plc import EmulatedPlcError, ServerThread
from plc_interface.link import Setpoints
from plc_interface.opcua_map import READ_MEASURED, READ_WORDS, WRITE_NODES, OpcUaMap
from plc_interface.plc_logic import PlcLogic, ScanResult

if TYPE_CHECKING:
    from hil.rig import Rig

log = logging.getLogger(__name__)

SECURITY_MODES = ("None", "Sign", "SignAndEncrypt")


def quiet_asyncua() -> None:
    """asyncua logs every connection and a few harmless warnings (no signing policy, revised
    session timeout); the link and the emulator report what matters in their own words."""
    levels = {"asyncua": logging.ERROR,
              # a refused login, write or certificate is logged at ERROR with a traceback; the emulator
              # says it once in its own words (_PasswordUsers, the write guard)
              "asyncua.server.uaprocessor": logging.CRITICAL, "asyncua.server.internal_session": logging.CRITICAL,
              "asyncuagds.validate": logging.CRITICAL}
    for name, level in levels.items():
        lg = logging.getLogger(name)
        if lg.level == logging.NOTSET:
            lg.setLevel(level)


def setpoint_variant_type(unit: str):
    """Data type the emulator gives the setpoint nodes: mA as Float, microamps as UInt16
    (as in the register map), analog-output counts as Int16 (an S7 INT)."""
    from asyncua import ua

    return {"mA": ua.VariantType.Float, "uA": ua.VariantType.UInt16, "counts": ua.VariantType.Int16}[unit]


def setpoint_to_mA(value: float, unit: str, signal) -> float:
    if unit == "uA":
        return float(sig.uA_to_mA(value))
    if unit == "counts":
        return float(sig.counts_to_mA(value, signal))
    return float(value)


def mA_to_setpoint(current_mA: float, unit: str, signal) -> float | int:
    if unit == "uA":
        return int(sig.mA_to_uA(current_mA))
    if unit == "counts":
        return int(sig.mA_to_counts(current_mA, signal))
    return float(current_mA)


class EmulatedOpcUaPLC(ServerThread):
    """An asyncua server around PlcLogic and a plant, scanning every cycle_s.

    plant_factory() is called in the server's thread and returns the plant (or a context manager
    yielding it), as for EmulatedPLC.
    """

    def __init__(self, rig: Rig, plant_factory: Callable[[], Any], *, host: str = "127.0.0.1", port: int = 0,
                 cycle_s: float | None = None, plant_fault_mask: int = 0,
                 security: Sequence[str] = ("None",), cert_dir: str | Path | None = None,
                 trust_dir: str | Path | None = None, users: Mapping[str, str] | None = None,
                 clock: Callable[[], float] = time.monotonic):
        bad = [m for m in security if m not in SECURITY_MODES]
        if bad or not security:
            raise EmulatedPlcError(f"OPC UA security mode(s) {bad or '(none)'}: use {', '.join(SECURITY_MODES)}")
        self.rig = rig
        self.map: OpcUaMap = rig.opcua
        self.cycle_s = cycle_s if cycle_s is not None else rig.plc.cycle_s
        self.security = tuple(security)
        self.cert_dir = Path(cert_dir) if cert_dir else None
        self.trust_dir = Path(trust_dir) if trust_dir else None
        if self.trust_dir is not None and not self.trust_dir.is_dir():
            raise EmulatedPlcError(f"OPC UA trust folder {self.trust_dir}: not a folder")
        self.users = dict(users or {})
        self._plant_factory = plant_factory
        self._host = host
        self._port = port
        self._clock = clock
        self._fault_mask = plant_fault_mask
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._ready = threading.Event()
        self._stop_event: asyncio.Event | None = None
        self._error: BaseException | None = None
        self._tmp: tempfile.TemporaryDirectory | None = None
        self.address: tuple[str, int] | None = None
        self.server_certificate: Path | None = None
        self.logic: PlcLogic | None = None
        self.last_scan: ScanResult | None = None
        self.scans = 0
        self.overruns = 0
        self.refused_writes = 0
        self.max_scan_s = 0.0

    # -- public ---------------------------------------------------------------------------------
    @property
    def url(self) -> str:
        if self.address is None:
            raise EmulatedPlcError("the emulated OPC UA PLC is not started")
        host, port = self.address
        return f"opcua://{host}:{port}/"

    @property
    def endpoint(self) -> str:
        """The same address as an `opc.tcp://` endpoint URL, for other OPC UA clients."""
        return "opc.tcp" + self.url[len("opcua"):]

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self, timeout_s: float = 30.0) -> EmulatedOpcUaPLC:
        """Start serving in a background thread; returns once the endpoint listens."""
        if self._thread is None and self._port == 0:
            self._port = _free_port(self._host)
        return self._start_thread("emulated-opcua", "the emulated OPC UA PLC", timeout_s)

    def stop(self, timeout_s: float = 10.0) -> None:
        """Stop scanning, close the server and the plant. Safe to call twice."""
        if not self._stop_thread(timeout_s):
            return
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    def wait(self) -> None:
        if self._thread is not None:
            while self._thread.is_alive():
                self._thread.join(0.2)

    def __enter__(self) -> EmulatedOpcUaPLC:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # -- the thread -----------------------------------------------------------------------------
    _what = "emulated OPC UA PLC"
    _log = log

    async def _main(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._stop_event = asyncio.Event()
        with self._plant() as plant:
            self.logic = PlcLogic(self.rig, plant, plant_fault_mask=self._fault_mask)
            server = await self._make_server()
            try:
                await server.start()
            except OSError as exc:
                raise EmulatedPlcError(f"cannot listen on {self._host}:{self._port}: {exc.strerror or exc} "
                                       "(port in use?)") from None
            try:
                self.address = (self._host, self._port)
                await self._publish(self._scan_once())
                self._ready.set()
                log.info("emulated OPC UA PLC serving %s", self.url)
                await self._scan_loop()
            finally:
                await server.stop()

    # -- address space --------------------------------------------------------------------------
    async def _make_server(self):
        from asyncua import Server, ua

        quiet_asyncua()
        server = Server(user_manager=_PasswordUsers(self.users) if self.users else None)
        await server.init()
        server.set_endpoint(f"opc.tcp://{self._host}:{self._port}/")
        server.set_server_name("shovel-hil emulated PLC")
        policies = {
            "None": ua.SecurityPolicyType.NoSecurity,
            "Sign": ua.SecurityPolicyType.Basic256Sha256_Sign,
            "SignAndEncrypt": ua.SecurityPolicyType.Basic256Sha256_SignAndEncrypt,
        }
        server.set_security_policy([policies[m] for m in self.security])
        if self.users:
            server.set_identity_tokens([ua.UserNameIdentityToken])
        if any(m != "None" for m in self.security):
            await self._load_certificate(server)
            if self.trust_dir is not None:
                await self._trust_only(server)
        await self._build_nodes(server)
        return server

    async def _load_certificate(self, server) -> None:
        from asyncua.crypto.cert_gen import setup_self_signed_certificate
        from cryptography.x509.oid import ExtendedKeyUsageOID

        folder = self.cert_dir
        if folder is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="hil-opcua-")
            folder = Path(self._tmp.name)
        folder.mkdir(parents=True, exist_ok=True)
        app_uri = "urn:shovel-hil:emulated-plc:server"
        key, cert = folder / "server_key.pem", folder / "server_cert.der"
        await setup_self_signed_certificate(key, cert, app_uri, socket.gethostname(),
                                            [ExtendedKeyUsageOID.SERVER_AUTH],
                                            {"commonName": "shovel-hil emulated PLC"})
        await server.set_application_uri(app_uri)
        await server.load_certificate(str(cert))
        await server.load_private_key(str(key))
        self.server_certificate = cert

    async def _trust_only(self, server) -> None:
        """Accept only client certificates found in trust_dir (DER or PEM files), as a PLC whose
        certificate manager holds the bench's certificate."""
        from asyncua.crypto.truststore import TrustStore
        from asyncua.crypto.validator import CertificateValidator, CertificateValidatorOptions

        if not any(p.suffix.lower() in (".der", ".pem") for p in self.trust_dir.iterdir()):
            raise EmulatedPlcError(f"OPC UA trust folder {self.trust_dir}: no certificate (.der, .pem) in it; "
                                   "put the bench's certificate there")
        store = TrustStore([self.trust_dir], [])
        await store.load()
        options = CertificateValidatorOptions.TRUSTED_VALIDATION | CertificateValidatorOptions.PEER_CLIENT
        check = CertificateValidator(options, store)

        async def validate(cert, app_description):
            try:
                return await check(cert, app_description)
            except Exception:
                log.warning("refused an OPC UA client certificate (%s): not in %s", cert.subject.rfc4514_string(),
                            self.trust_dir)
                raise

        server.set_certificate_validator(validate)

    async def _build_nodes(self, server) -> None:
        from asyncua import ua

        m = self.map
        idx = await server.register_namespace(m.namespace_uri)
        folder = await server.nodes.objects.add_object(ua.NodeId("HIL", idx), ua.QualifiedName("HIL", idx))
        sp_type = setpoint_variant_type(m.setpoint_unit)
        specs = [(n, sp_type if "setpoint" in n else ua.VariantType.UInt16, True) for n in WRITE_NODES]
        specs += [(n, ua.VariantType.Float, False) for n in READ_MEASURED]
        specs += [(n, ua.VariantType.UInt16, False) for n in READ_WORDS]
        specs += [(n, ua.VariantType.Float, False) for n in m.extra_feedback]
        self._nodes: dict[str, tuple[ua.NodeId, ua.VariantType]] = {}
        for name, vtype, writable in specs:
            ref = m.extra_node(name) if name in m.extra_feedback else getattr(m, name)
            nodeid = await self._served_nodeid(server, ref, idx)
            if "setpoint" in name:  # the range's zero until the bench writes (4 mA with 4-20 mA)
                initial = mA_to_setpoint(self.rig.signal.zero_mA, m.setpoint_unit, self.rig.signal)
            else:
                initial = 0.0 if vtype == ua.VariantType.Float else 0
            var = await folder.add_variable(nodeid, ua.QualifiedName(name, idx), ua.Variant(initial, vtype), varianttype=vtype)
            if writable:
                await var.set_writable()
            self._nodes[name] = (nodeid, vtype)
        self._server = server
        self._guard_setpoint_writes(server)

    @staticmethod
    async def _served_nodeid(server, ref: str, idx: int):
        from asyncua import ua

        if ref.startswith("/"):
            raise EmulatedPlcError(f"opcua node {ref!r}: the emulated PLC serves node ids, not browse paths; "
                                   "give it a node id (s=NAME)")
        if ref.startswith(("ns=", "nsu=")):
            nodeid = ua.NodeId.from_string(ref)
            if ref.startswith("nsu="):
                nodeid = ua.NodeId(nodeid.Identifier, await server.register_namespace(nodeid.NamespaceUri))
            return nodeid
        return ua.NodeId.from_string(f"ns={idx};{ref}")

    def _guard_setpoint_writes(self, server) -> None:
        """Refuse setpoint writes above plc.setpoint_max_mA with BadOutOfRange (the write service
        is wrapped: asyncua's per-node setters cannot return a status)."""
        from asyncua import ua

        service = server.iserver.attribute_service
        plain_write = service.write
        guarded = {self._nodes[n][0] for n in ("hoist_setpoint", "crowd_setpoint")}
        unit, signal, limit_mA = self.map.setpoint_unit, self.rig.signal, self.rig.plc.setpoint_max_mA

        def refused(wv) -> bool:
            if wv.NodeId not in guarded or wv.AttributeId != ua.AttributeIds.Value or wv.Value.Value is None:
                return False
            try:
                mA = setpoint_to_mA(float(wv.Value.Value.Value), unit, signal)
            except (TypeError, ValueError):
                return False  # the type check of the address space answers this one
            return not 0.0 <= mA <= limit_mA

        async def write(params, user=None, **kw):
            bad = [refused(wv) for wv in params.NodesToWrite]
            if not any(bad):
                return await (plain_write(params, user=user, **kw) if user is not None else plain_write(params, **kw))
            self.refused_writes += 1
            log.warning("refused an out-of-range setpoint write (max %g mA)", limit_mA)
            ok = ua.WriteParameters(NodesToWrite=[wv for wv, b in zip(params.NodesToWrite, bad) if not b])
            done = iter(await (plain_write(ok, user=user, **kw) if user is not None else plain_write(ok, **kw)))
            return [ua.StatusCode(ua.StatusCodes.BadOutOfRange) if b else next(done) for b in bad]

        service.write = write

    # -- the scan -------------------------------------------------------------------------------
    def _value(self, name: str):
        return self._server.read_attribute_value(self._nodes[name][0]).Value.Value

    def _scan_once(self) -> ScanResult:
        unit, signal = self.map.setpoint_unit, self.rig.signal
        command = Setpoints(setpoint_to_mA(self._value("hoist_setpoint"), unit, signal),
                            setpoint_to_mA(self._value("crowd_setpoint"), unit, signal),
                            int(self._value("control_word")))
        result = self.logic.scan(command, int(self._value("heartbeat")), self._clock())
        self.scans += 1
        return result

    async def _publish(self, result: ScanResult) -> None:
        from asyncua import ua

        self.last_scan = result
        fb = result.feedback
        values = {n: getattr(fb, n) for n in READ_MEASURED + READ_WORDS}
        values.update({n: fb.extra.get(n, 0.0) for n in self.map.extra_feedback})
        for name, value in values.items():
            nodeid, vtype = self._nodes[name]
            v = float(value) if vtype == ua.VariantType.Float else int(value) & 0xFFFF
            await self._server.write_attribute_value(nodeid, ua.DataValue(ua.Variant(v, vtype)))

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
            await self._publish(self._scan_once())
            self.max_scan_s = max(self.max_scan_s, self._clock() - t0)
            next_s += self.cycle_s
            if self._clock() > next_s:
                self.overruns += 1
                next_s = self._clock() + self.cycle_s


class _PasswordUsers:
    """asyncua user manager: user name and password from a table; anything else is refused."""

    def __init__(self, users: Mapping[str, str]):
        self._users = dict(users)

    def get_user(self, iserver, username=None, password=None, certificate=None):
        from asyncua.crypto.permission_rules import User, UserRole

        if username in self._users and password == self._users[username]:
            return User(role=UserRole.User, name=username)
        log.warning("refused an OPC UA session: %s", f"user {username!r}, wrong password or unknown user"
                    if username else "anonymous")
        return None


def _free_port(host: str) -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]
