"""OPC UA link: `opcua://[USER@]host:4840[/path]?mode=poll&security=SignAndEncrypt&timeout=0.5`.

A thin adapter over asyncua's client (asyncua stays behind this file). The node map, the cycle
mode, security and login come from the rig's `[opcua]` section; URL options override them.

Per cycle (`cycle()`, what the runner calls), in the `poll` mode: one Write of setpoints,
control word and heartbeat and one Read of every feedback node (the PLC answers with one
consistent snapshot), sent back to back on the secure channel with one wait for both answers.
The server serves them in order, so the Read sees the Write applied, as when the link waited
between them. In the `subscribe` mode a cycle sends the Write only and returns the latest values
the server's data-change notifications brought (the server publishes at
`publishing_interval_s`): one request, at the price of feedback up to one publishing interval
old. `write()` and `read()` alone are one request each.

asyncua is asynchronous; the link runs its client on a private event loop in a thread of its own
(which also keeps the session keep-alive and the subscription's notifications running between
cycles). The cycle's requests are built once at open; a cycle fills in the values, hands the
requests to the loop thread in one callback that sends them without awaiting, and waits on a lock
the last answer releases: one hand-over and one wake-up per cycle. benchmarks/bench_opcua.py
measures this against the slower ways (docs/opcua.md, "The cycle").

At open the link connects, looks up the namespace index of `namespace_uri`, resolves browse
paths (one request), reads every node's data type (one request) and reads the feedback once. A
node that does not exist, is of a non-numeric type, or a namespace the server does not have,
raises one LinkError naming the rig key and the node. The optional extra feedback nodes are
probed then: absent ones are said once and left out.

Errors: unreachable at open -> LinkUnreachable; no answer in time -> LinkTimeout; the session
gone (server stopped, connection reset) -> LinkLost (no reconnect: the PLC's watchdog stops the
drives, the run stops); a login refused -> LoginRefused; a write the server refuses (out of
range, not writable, wrong type) -> NodeWriteRefused naming the node and the status.
"""

from __future__ import annotations

import asyncio
import logging
import math
import os
import socket
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any
from urllib.parse import parse_qsl, unquote, urlsplit

from asyncua import Client, ua
from asyncua.crypto import security_policies
from asyncua.ua.ua_binary import nodeid_from_binary, struct_from_binary

from plc_interface.emulated_opcua import mA_to_setpoint, quiet_asyncua
from plc_interface.link import (
    Feedback,
    Link,
    LinkContext,
    LinkError,
    LinkLost,
    LinkTimeout,
    Setpoints,
    register_link,
)
from plc_interface.opcua_map import READ_MEASURED, READ_NODES, READ_WORDS, WRITE_NODES, OpcUaMap
from plc_interface.regmap import RegisterCodec

if TYPE_CHECKING:
    from hil.rig import Rig

log = logging.getLogger(__name__)
quiet_asyncua()

DEFAULT_PORT = 4840  # IANA port of OPC UA over TCP

# Built-in numeric data types (their node ids in namespace 0 equal the variant type numbers).
NUMERIC_TYPES = {
    ua.VariantType.Boolean, ua.VariantType.SByte, ua.VariantType.Byte, ua.VariantType.Int16,
    ua.VariantType.UInt16, ua.VariantType.Int32, ua.VariantType.UInt32, ua.VariantType.Int64,
    ua.VariantType.UInt64, ua.VariantType.Float, ua.VariantType.Double,
}
INT_RANGE = {
    ua.VariantType.SByte: (-(2**7), 2**7 - 1), ua.VariantType.Byte: (0, 2**8 - 1),
    ua.VariantType.Int16: (-(2**15), 2**15 - 1), ua.VariantType.UInt16: (0, 2**16 - 1),
    ua.VariantType.Int32: (-(2**31), 2**31 - 1), ua.VariantType.UInt32: (0, 2**32 - 1),
    ua.VariantType.Int64: (-(2**63), 2**63 - 1), ua.VariantType.UInt64: (0, 2**64 - 1),
}
LOGIN_REFUSED = {
    ua.StatusCodes.BadUserAccessDenied, ua.StatusCodes.BadIdentityTokenInvalid,
    ua.StatusCodes.BadIdentityTokenRejected, ua.StatusCodes.BadUserSignatureInvalid,
}
SESSION_GONE = {
    ua.StatusCodes.BadSessionClosed, ua.StatusCodes.BadSessionIdInvalid, ua.StatusCodes.BadSecureChannelClosed,
    ua.StatusCodes.BadConnectionClosed, ua.StatusCodes.BadServerNotConnected, ua.StatusCodes.BadCommunicationError,
}
_SERVICE_FAULT = ua.FourByteNodeId(ua.ObjectIds.ServiceFault_Encoding_DefaultBinary)
URL_OPTIONS = {  # URL option -> rig key it overrides
    "mode": "mode", "security": "security_mode", "policy": "security_policy", "cert": "certificate",
    "key": "private_key", "server_cert": "server_certificate", "namespace": "namespace_uri",
    "application_uri": "application_uri",
}


class LinkUnreachable(LinkLost):
    """The OPC UA server could not be reached when the link opened."""


class LoginRefused(LinkError):
    """The server refused the user name and password (or anonymous access)."""


class NodeWriteRefused(LinkError):
    """The server refused a write of one node (out of range, not writable, wrong type)."""


@dataclass(frozen=True)
class _Node:
    key: str  # the rig key (opcua.<key>) or the extra feedback name
    ref: str  # as written in the rig
    nodeid: ua.NodeId
    vtype: ua.VariantType


def _status_name(code) -> str:
    return ua.StatusCode(code).name


def _client_cert_dir() -> Path:
    base = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(base) / "shovel-hil" / "opcua"


@register_link("opcua")
class OpcUaLink(Link):
    """OPC UA client link; the node map is the rig's [opcua] section."""

    def __init__(self, url: str, rig: Rig, *, endpoint: str, opcua: OpcUaMap, username: str,
                 password: str | None, timeout_s: float):
        super().__init__(rig)
        self.url = url
        self.map = opcua
        self.endpoint = endpoint
        self.username = username
        self._password = password
        self.timeout_s = timeout_s
        self.codec = RegisterCodec.from_rig(rig)  # the one setpoint range check
        self.client: Client | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._write: list[_Node] = []
        self._read: list[_Node] = []
        self._read_ids: list[ua.NodeId] = []
        self._latest: dict[ua.NodeId, Any] = {}
        self._subscription = None
        self._lost: str | None = None
        self._wrote_since_heartbeat = False
        self._cycle_lock = threading.Lock()  # one exchange at a time: the requests are reused
        self._answered_s: list[float] = []
        self._cert_path = ""
        self.publishing_interval_ms: float | None = None  # subscribe mode: as the server revised it
        self.absent_extras: list[str] = []

    @property
    def device(self) -> str:
        return self.endpoint

    # -- URL ------------------------------------------------------------------------------------
    @classmethod
    def from_url(cls, url: str, ctx: LinkContext) -> OpcUaLink:
        # The context's plant fields (surface, start pose) are for in-process plants; a PLC has its own.
        rig = ctx.rig
        try:
            parts = urlsplit(url)
            port = parts.port or DEFAULT_PORT
        except ValueError as exc:  # a port that is not a number, an unclosed "[" of an IPv6 host
            raise LinkError(f"link {url!r}: not a valid URL ({exc})") from None
        if not parts.hostname:
            raise LinkError(f"link {url!r}: no host (opcua://HOST:4840)")
        if parts.password is not None:
            raise LinkError(f"link {url!r}: no password in the URL (it is recorded with the run); "
                            f"put it in the environment variable ${rig.opcua.password_env}")
        q = dict(parse_qsl(parts.query, keep_blank_values=True))
        timeout_text = q.pop("timeout", rig.plc.timeout_s)
        try:
            timeout_s = float(timeout_text)
        except ValueError:
            raise LinkError(f"link {url!r}: timeout={timeout_text!r} is not a number") from None
        if not timeout_s > 0:
            raise LinkError(f"link {url!r}: timeout must be > 0 s")
        updates = {}
        for option in list(q):
            if option not in URL_OPTIONS:
                known = ", ".join(sorted([*URL_OPTIONS, "timeout"]))
                raise LinkError(f"link {url!r}: unknown option {option!r}; known: {known}")
            updates[URL_OPTIONS[option]] = q.pop(option)
        try:
            opcua = OpcUaMap.model_validate({**rig.opcua.model_dump(), **updates})
        except ValueError as exc:  # pydantic's ValidationError: name the option, one line
            first = exc.errors()[0] if hasattr(exc, "errors") else {"loc": ("?",), "msg": str(exc)}
            key = ".".join(str(p) for p in first["loc"]) or "?"
            option = next((o for o, k in URL_OPTIONS.items() if k == key), key)
            raise LinkError(f"link {url!r}: {option}: {first['msg']}") from None
        username = unquote(parts.username) if parts.username else opcua.username
        password = os.environ.get(opcua.password_env) if username else None
        if username and password is None:
            raise LinkError(f"link {url!r}: login as {username!r} needs the password in the environment "
                            f"variable ${opcua.password_env} (opcua.password_env)")
        path = parts.path or "/"
        host = f"[{parts.hostname}]" if ":" in parts.hostname else parts.hostname  # IPv6 literal
        endpoint = f"opc.tcp://{host}:{port}{path}"
        return cls(url, rig, endpoint=endpoint, opcua=opcua, username=username, password=password,
                   timeout_s=timeout_s)

    # -- the private event loop ---------------------------------------------------------------
    def _run(self, coro, what: str, timeout_s: float | None = None):
        """Run `coro` on the link's loop thread and wait for it; asyncua's errors become
        LinkErrors. Per-cycle requests carry asyncua's own request timeout (the link timeout);
        `timeout_s` bounds longer steps (connect, resolve) as a whole."""
        if self._loop is None:
            coro.close()
            raise LinkLost(f"{self.device}: link is not open")
        if self._lost:
            coro.close()
            raise LinkLost(f"{self.device}: {what}: {self._lost}")
        limit = timeout_s if timeout_s is not None else self.timeout_s
        fut = asyncio.run_coroutine_threadsafe(coro, self._loop)
        try:
            return fut.result(limit + 0.5)  # asyncua's own timeout answers first
        except TimeoutError:  # concurrent.futures' is the same class
            fut.cancel()
            raise LinkTimeout(f"{self.device}: {what}: no answer within {limit:g} s") from None
        except (ConnectionError, OSError, ua.UaError) as exc:
            raise self._link_error(exc, what) from None

    def _link_error(self, exc: BaseException, what: str) -> LinkError:
        """asyncua's error as the link's: a session or connection gone -> LinkLost (and every
        later request says so), a status code -> LinkError naming it."""
        if isinstance(exc, LinkError):
            return exc
        if isinstance(exc, TimeoutError):
            return LinkTimeout(f"{self.device}: {what}: no answer within {self.timeout_s:g} s")
        if isinstance(exc, ua.UaStatusCodeError):
            if exc.code in SESSION_GONE:
                self._lost = f"session lost ({_status_name(exc.code)})"
                return LinkLost(f"{self.device}: {what}: {self._lost}")
            return LinkError(f"{self.device}: {what}: {_status_name(exc.code)}")
        if isinstance(exc, (ConnectionError, OSError, ua.UaError)):
            self._lost = f"connection lost ({exc or type(exc).__name__})"
            return LinkLost(f"{self.device}: {what}: {self._lost}")
        return LinkError(f"{self.device}: {what}: {type(exc).__name__}: {exc}")

    def _start_loop(self) -> None:
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, name="opcua-link", daemon=True)
        self._thread.start()

    def _close_loop(self) -> None:
        loop, self._loop = self._loop, None
        if loop is None:
            return

        async def cancel_rest():  # asyncua's keep-alive and channel-renewal tasks of a lost session
            rest = [t for t in asyncio.all_tasks() if t is not asyncio.current_task()]
            for task in rest:
                task.cancel()
            await asyncio.gather(*rest, return_exceptions=True)

        try:
            asyncio.run_coroutine_threadsafe(cancel_rest(), loop).result(2.0)
        except Exception:  # noqa: BLE001 - best effort on the way out
            pass
        loop.call_soon_threadsafe(loop.stop)
        self._thread.join(5)
        self._thread = None
        loop.close()

    # -- lifecycle ------------------------------------------------------------------------------
    def open(self) -> None:
        """Connect, resolve the node map, read every node's type and the feedback once."""
        if self.client is not None:
            return
        self._start_loop()
        self._lost = None
        self.notices, self.absent_extras = [], []  # what this open finds
        try:
            self._run(self._connect(), "connecting", timeout_s=self.timeout_s + 10.0)
            self._run(self._resolve(), "resolving the node map", timeout_s=self.timeout_s + 5.0)
            if self.map.mode == "subscribe":
                self._run(self._subscribe(), "subscribing to the feedback nodes", timeout_s=self.timeout_s + 5.0)
            self.read()
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        if self.client is not None and self._loop is not None:
            client, self.client = self.client, None
            fut = asyncio.run_coroutine_threadsafe(client.disconnect(), self._loop)
            try:
                fut.result(self.timeout_s + 1.0)
            except Exception:  # noqa: BLE001 - closing a link whose server is gone must not fail
                fut.cancel()
        self.client = None
        self._subscription = None
        self._close_loop()

    async def _connect(self) -> None:
        m = self.map
        client = Client(self.endpoint, timeout=self.timeout_s)
        client.application_uri = m.application_uri
        if self.username:
            client.set_user(self.username)
            client.set_password(self._password or "")
        if m.security_mode != "None":
            await self._set_security(client)
        try:
            await client.connect()
        except OSError as exc:  # refused, no route, unknown host; TimeoutError is one too
            await _quiet_disconnect(client)
            if isinstance(exc, TimeoutError):
                raise LinkTimeout(f"{self.device}: cannot connect: no answer within {self.timeout_s} s "
                                  "(host down or port filtered?)") from None
            raise LinkUnreachable(f"{self.device}: cannot connect: {exc.strerror or exc} "
                                  "(is the PLC's OPC UA server on, and are host and port right?)") from None
        except ua.UaStatusCodeError as exc:
            await _quiet_disconnect(client)
            if exc.code in LOGIN_REFUSED:
                who = f"user {self.username!r}" if self.username else "anonymous login"
                hint = f"check opcua.username and ${self.map.password_env}" if self.username else \
                    "the server wants a user name (opcua://USER@host or opcua.username)"
                raise LoginRefused(f"{self.device}: {who} refused ({_status_name(exc.code)}); {hint}") from None
            if exc.code == ua.StatusCodes.BadCertificateUntrusted:
                raise LinkError(f"{self.device}: the server does not trust the bench's certificate "
                                f"(BadCertificateUntrusted): trust {self._cert_path} on the PLC") from None
            raise LinkError(f"{self.device}: cannot connect: {_status_name(exc.code)}") from None
        except ua.UaError as exc:
            await _quiet_disconnect(client)
            if "No matching endpoints" in str(exc):
                sec = "None" if m.security_mode == "None" else f"{m.security_mode} {m.security_policy}"
                raise LinkError(f"{self.device}: the server offers no endpoint with security {sec}; "
                                "set ?security= or opcua.security_mode") from None
            raise LinkError(f"{self.device}: cannot connect: {exc}") from None
        self.client = client

    async def _set_security(self, client: Client) -> None:
        """Sign or SignAndEncrypt with the rig's certificate, or one made once for this bench."""
        from asyncua.crypto.cert_gen import setup_self_signed_certificate
        from cryptography.x509.oid import ExtendedKeyUsageOID

        m = self.map
        cert, key = m.certificate, m.private_key
        if not cert:
            folder = _client_cert_dir()
            folder.mkdir(parents=True, exist_ok=True)
            key_p, cert_p = folder / "client_key.pem", folder / "client_cert.der"
            await setup_self_signed_certificate(key_p, cert_p, m.application_uri, socket.gethostname(),
                                                [ExtendedKeyUsageOID.CLIENT_AUTH],
                                                {"commonName": "shovel-hil bench"})
            log.info("OPC UA client certificate %s (trust it on the PLC)", cert_p)
            cert, key = str(cert_p), str(key_p)
        self._cert_path = cert
        for option, path in (("certificate", cert), ("private_key", key), ("server_certificate", m.server_certificate)):
            if path and not Path(path).is_file():
                raise LinkError(f"{self.device}: opcua.{option} {path}: no such file")
        policy = getattr(security_policies, f"SecurityPolicy{m.security_policy}")
        mode = getattr(ua.MessageSecurityMode, m.security_mode)
        try:
            await client.set_security(policy, cert, key, server_certificate=m.server_certificate or None, mode=mode)
        except (ConnectionRefusedError, OSError) as exc:
            raise LinkUnreachable(f"{self.device}: cannot connect: {exc.strerror or exc}") from None
        except ua.UaError as exc:
            if "No matching endpoints" in str(exc):
                raise LinkError(f"{self.device}: the server offers no endpoint with security {m.security_mode} "
                                f"{m.security_policy}; set ?security=/?policy= or opcua.security_mode/_policy") from None
            raise LinkError(f"{self.device}: security {m.security_mode} {m.security_policy}: {exc}") from None
        except ValueError as exc:  # certificate/URI mismatch, unreadable key
            raise LinkError(f"{self.device}: security {m.security_mode} {m.security_policy}: {exc}") from None

    # -- node map -------------------------------------------------------------------------------
    async def _resolve(self) -> None:
        m = self.map
        try:
            idx = await self.client.get_namespace_index(m.namespace_uri)
        except ValueError:
            spaces = await self.client.get_namespace_array()
            raise LinkError(f"{self.device}: opcua.namespace_uri {m.namespace_uri!r} is not served; the server "
                            f"has: {', '.join(spaces[1:]) or 'none'}") from None
        wanted = m.write_refs() + m.read_refs() + [(n, m.extra_node(n)) for n in m.extra_feedback]
        ids = await self._node_ids(wanted, idx)
        types = await self.client.uaclient.read_attributes([ids[k] for k, _r in wanted], ua.AttributeIds.DataType)
        nodes: dict[str, _Node] = {}
        for (key, ref), dv in zip(wanted, types):
            nodeid = ids[key]
            optional = key in m.extra_feedback
            if not dv.StatusCode.is_good():
                if optional:
                    self.absent_extras.append(key)
                    continue
                raise LinkError(f"{self.device}: opcua.{key}: node {ref!r} ({nodeid.to_string()}): "
                                f"{_status_name(dv.StatusCode.value)}")
            dtype = dv.Value.Value
            vtype = ua.VariantType(dtype.Identifier) if dtype.NamespaceIndex == 0 and isinstance(dtype.Identifier, int) \
                and dtype.Identifier in {t.value for t in NUMERIC_TYPES} else None
            if vtype is None:
                if optional:
                    self.absent_extras.append(key)
                    continue
                raise LinkError(f"{self.device}: opcua.{key}: node {ref!r} has data type {dtype.to_string()}, "
                                "not a number (Boolean, integer, Float or Double)")
            nodes[key] = _Node(key, ref, nodeid, vtype)
        if self.absent_extras:
            self.notices.append(f"{self.device}: extra feedback {', '.join(self.absent_extras)} not served "
                                "(opcua.extra_feedback); reading the core nodes only")
            log.warning("%s", self.notices[-1])
        self._write = [nodes[k] for k in WRITE_NODES]
        self._read = [nodes[k] for k in READ_NODES] + [nodes[k] for k in m.extra_feedback if k in nodes]
        self._read_ids = [n.nodeid for n in self._read]
        self._build_requests()

    async def _node_ids(self, wanted: list[tuple[str, str]], idx: int) -> dict[str, ua.NodeId]:
        """Node ids of the map: parsed, or resolved from browse paths in one request."""
        ids: dict[str, ua.NodeId] = {}
        paths: list[tuple[str, str, str]] = []
        for key, ref in wanted:
            if ref.startswith("/"):
                parts = [p if ":" in p else f"{idx}:{p}" for p in ref[1:].split("/")]
                paths.append((key, ref, "/" + "/".join(parts)))
                continue
            text = ref if ref.startswith(("ns=", "nsu=")) else f"ns={idx};{ref}"
            try:
                nodeid = ua.NodeId.from_string(text)
            except (ValueError, ua.UaError) as exc:
                raise LinkError(f"{self.device}: opcua.{key}: {ref!r} is not a node id ({exc})") from None
            if getattr(nodeid, "NamespaceUri", None):
                nsu = nodeid.NamespaceUri
                try:
                    nodeid = ua.NodeId(nodeid.Identifier, await self.client.get_namespace_index(nsu))
                except ValueError:
                    raise LinkError(f"{self.device}: opcua.{key}: namespace {nsu!r} is not served") from None
            ids[key] = nodeid
        if paths:
            results = await self.client.translate_browsepaths(self.client.nodes.objects.nodeid,
                                                              [p for _k, _r, p in paths])
            for (key, ref, _p), res in zip(paths, results):
                if not res.StatusCode.is_good() or not res.Targets:
                    raise LinkError(f"{self.device}: opcua.{key}: browse path {ref!r} from Objects: "
                                    f"{_status_name(res.StatusCode.value)}")
                ids[key] = ua.NodeId.from_string(res.Targets[0].TargetId.to_string())
        return ids

    async def _subscribe(self) -> None:
        link = self

        class Handler:
            def datachange_notification(self, node, val, data):
                link._latest[node.nodeid] = val

            def status_change_notification(self, status):
                code = getattr(status, "Status", status)
                if isinstance(code, ua.StatusCode) and not code.is_good():
                    link._lost = f"subscription ended ({code.name})"

        interval_ms = self.map.publishing_interval_s * 1000.0
        self._subscription = await self.client.create_subscription(interval_ms, Handler())
        revised_ms = float(self._subscription.parameters.RequestedPublishingInterval)  # the server's answer
        if revised_ms > interval_ms * 1.01:
            log.warning("%s: the server publishes every %g ms, not the %g ms asked for "
                        "(opcua.publishing_interval_s): feedback is up to that old", self.device, revised_ms, interval_ms)
        self.publishing_interval_ms = revised_ms
        nodes = [self.client.get_node(n) for n in self._read_ids]
        handles = await self._subscription.subscribe_data_change(nodes, queuesize=1, sampling_interval=interval_ms)
        for node, h in zip(self._read, handles if isinstance(handles, list) else [handles]):
            if isinstance(h, ua.StatusCode) and not h.is_good():
                raise LinkError(f"{self.device}: opcua.{node.key}: node {node.ref!r}: cannot subscribe ({h.name})")
        end = time.monotonic() + max(1.0, self.timeout_s)
        while len(self._latest) < len(self._read_ids):  # the server sends every value once at start
            if time.monotonic() > end:
                missing = [n.key for n in self._read if n.nodeid not in self._latest]
                raise LinkTimeout(f"{self.device}: no first notification of {', '.join(missing)} "
                                  f"within {max(1.0, self.timeout_s)} s")
            await asyncio.sleep(0.002)

    # -- per cycle ------------------------------------------------------------------------------
    def _build_requests(self) -> None:
        """The cycle's requests, built once at open: each cycle only puts the new values into
        the write's variants (no node, request or data value built per call)."""
        self._write_req = ua.WriteRequest()
        self._write_variants = []
        for node in self._write:
            variant = ua.Variant(_coerce(node.vtype, 0), node.vtype)
            self._write_variants.append(variant)
            self._write_req.Parameters.NodesToWrite.append(
                ua.WriteValue(NodeId=node.nodeid, AttributeId=ua.AttributeIds.Value, Value=ua.DataValue(variant)))
        hb = self._write[WRITE_NODES.index("heartbeat")]
        self._heartbeat_variant = ua.Variant(_coerce(hb.vtype, 0), hb.vtype)
        self._heartbeat_req = ua.WriteRequest()
        self._heartbeat_req.Parameters.NodesToWrite.append(
            ua.WriteValue(NodeId=hb.nodeid, AttributeId=ua.AttributeIds.Value, Value=ua.DataValue(self._heartbeat_variant)))
        self._read_req = ua.ReadRequest()
        # No timestamps: the bench does not use them, and they are a third of the answer's bytes.
        self._read_req.Parameters.TimestampsToReturn = ua.TimestampsToReturn.Neither
        self._read_req.Parameters.NodesToRead = [ua.ReadValueId(NodeId=i, AttributeId=ua.AttributeIds.Value)
                                                 for i in self._read_ids]

    def _exchange(self, requests: list, what: str) -> list:
        """Send `requests` back to back on the one secure channel and wait for every answer:
        one hand-over to the loop thread and one wake-up of the caller, however many requests.
        Returns the answers' bodies in order, with the time each arrived in `self._answered_s`.

        The requests go out in one callback on the loop (asyncua's `_send_request` writes the
        message and returns the answer's future without awaiting it); the caller waits on a lock
        the last answer releases. asyncua's coroutine API would cost a task, a `wait_for` and a
        `run_coroutine_threadsafe` future per request."""
        if self.client is None or self._loop is None:
            raise LinkLost(f"{self.device}: link is not open")
        if self._lost:
            raise LinkLost(f"{self.device}: {what}: {self._lost}")
        ex = _Exchange(len(requests))

        def send():  # on the loop thread
            try:
                protocol = self.client.uaclient.protocol if self.client is not None else None
                if protocol is None:
                    raise ConnectionError("the connection is closed")
                for i, request in enumerate(requests):
                    fut = protocol._send_request(request, self.timeout_s)
                    ex.futures.append(fut)
                    fut.add_done_callback(lambda f, i=i: ex.answered(i, f))
                # The timeout counts from the sending, as asyncua's own request timeout does.
                ex.timer = self._loop.call_later(self.timeout_s, ex.fail, TimeoutError())
            except BaseException as exc:  # noqa: BLE001 - handed to the caller's thread
                ex.fail(exc)

        with self._cycle_lock:
            self._loop.call_soon_threadsafe(send)
            if not ex.done.acquire(timeout=self.timeout_s + 5.0):  # the loop thread itself is stuck
                self._loop.call_soon_threadsafe(ex.fail, TimeoutError())
                raise LinkTimeout(f"{self.device}: {what}: no answer within {self.timeout_s:g} s")
        self._answered_s = ex.arrived_s
        for answer in ex.answers:
            if isinstance(answer, BaseException):
                raise self._link_error(answer, what)
        return ex.answers

    def _answer(self, body, response_type, what: str):
        """Decode one answer; a ServiceFault or a bad service result becomes a LinkError."""
        try:
            if nodeid_from_binary(body.copy()) == _SERVICE_FAULT:  # the server refused the whole request
                response_type = ua.ServiceFault
            response = struct_from_binary(response_type, body)
            response.ResponseHeader.ServiceResult.check()
        except Exception as exc:  # noqa: BLE001 - mapped to the link's errors
            raise self._link_error(exc, what) from None
        return response.Results

    def _values(self, setpoints: Setpoints) -> list[float]:
        unit, signal = self.map.setpoint_unit, self.rig.signal
        return [mA_to_setpoint(setpoints.hoist_setpoint_mA, unit, signal),
                mA_to_setpoint(setpoints.crowd_setpoint_mA, unit, signal),
                int(setpoints.control_word) & 0xFFFF, self._heartbeat & 0xFFFF]

    def _fill_write(self, setpoints: Setpoints) -> None:
        self.codec.check_setpoints(setpoints)
        for node, variant, value in zip(self._write, self._write_variants, self._values(setpoints)):
            variant.Value = _coerce(node.vtype, value)
        self._wrote_since_heartbeat = True

    def _check_written(self, statuses, nodes: list[_Node]) -> None:
        for node, status in zip(nodes, statuses):
            if not status.is_good():
                raise NodeWriteRefused(f"{self.device}: writing opcua.{node.key} ({node.ref}): {status.name}"
                                       + _WRITE_HINTS.get(status.value, ""))

    def write(self, setpoints: Setpoints) -> None:
        self._fill_write(setpoints)
        what = "writing " + ", ".join(n.key for n in self._write)
        t0 = time.perf_counter()
        (body,) = self._exchange([self._write_req], what)
        self.last_write_rtt_s = self._answered_s[0] - t0
        self._check_written(self._answer(body, ua.WriteResponse, what), self._write)

    def _send_heartbeat(self, value: int) -> None:
        # The heartbeat rides in the next write (one request per cycle), as over Modbus.
        if not self._wrote_since_heartbeat:
            node = self._write[WRITE_NODES.index("heartbeat")]
            self._heartbeat_variant.Value = _coerce(node.vtype, value)
            (body,) = self._exchange([self._heartbeat_req], "writing heartbeat")
            self._check_written(self._answer(body, ua.WriteResponse, "writing heartbeat"), [node])
        self._wrote_since_heartbeat = False

    def cycle(self, setpoints: Setpoints) -> tuple[int, Feedback]:
        """Write, heartbeat and read as one exchange. Poll: the Write and the Read go out back to
        back on the secure channel and the link waits once for both answers (one round trip
        instead of two). Subscribe: the Write alone; the feedback is the latest notified.

        What the Read sees is what it saw when it waited for the Write: asyncua's server (so the
        emulated PLC) serves one connection's requests one after the other in the order sent,
        so the Read is served after the Write is applied. Either way the feedback nodes hold the
        outputs of the PLC's latest scan, and a setpoint written this cycle acts at the PLC's
        next scan, as over Modbus (docs/opcua.md, "The cycle")."""
        self._fill_write(setpoints)
        hb = self.heartbeat()  # advances the counter; it rides in the next cycle's write, as over Modbus
        if self._subscription is not None:
            what = "writing " + ", ".join(n.key for n in self._write)
            t0 = time.perf_counter()
            (wbody,) = self._exchange([self._write_req], what)
            self.last_write_rtt_s = self._answered_s[0] - t0
            self._check_written(self._answer(wbody, ua.WriteResponse, what), self._write)
            return hb, self._latest_feedback()
        what = "writing the setpoints and reading the feedback"
        t0 = time.perf_counter()
        wbody, rbody = self._exchange([self._write_req, self._read_req], what)
        self.last_write_rtt_s = self._answered_s[0] - t0
        self.last_read_rtt_s = self._answered_s[1] - t0
        self._check_written(self._answer(wbody, ua.WriteResponse, what), self._write)
        return hb, self._feedback(self._read_values(self._answer(rbody, ua.ReadResponse, what)))

    def read(self) -> Feedback:
        if self.client is None:
            raise LinkLost(f"{self.device}: link is not open")
        if self._subscription is not None:
            return self._latest_feedback()
        t0 = time.perf_counter()
        (body,) = self._exchange([self._read_req], "reading the feedback nodes")
        self.last_read_rtt_s = self._answered_s[0] - t0
        return self._feedback(self._read_values(self._answer(body, ua.ReadResponse, "reading the feedback nodes")))

    def _read_values(self, dvs) -> list:
        values = []
        for node, dv in zip(self._read, dvs):
            if not dv.StatusCode.is_good():
                raise LinkError(f"{self.device}: reading opcua.{node.key} ({node.ref}): {dv.StatusCode.name}")
            values.append(dv.Value.Value)
        return values

    def _latest_feedback(self) -> Feedback:
        if self._lost:
            raise LinkLost(f"{self.device}: reading the feedback: {self._lost}")
        t0 = time.perf_counter()
        latest = self._latest  # filled by the loop thread as notifications arrive
        values = [latest.get(i) for i in self._read_ids]
        self.last_read_rtt_s = time.perf_counter() - t0
        return self._feedback(values)

    def _feedback(self, values: list) -> Feedback:
        by_key = {n.key: v for n, v in zip(self._read, values)}

        def num(key: str) -> float:
            v = by_key.get(key)
            v = float(v) if v is not None else math.nan
            return v

        measured = {k: num(k) for k in READ_MEASURED}
        words = {k: int(num(k)) if math.isfinite(num(k)) else 0 for k in READ_WORDS}
        extra = {n.key: num(n.key) for n in self._read[len(READ_NODES):]}
        return Feedback(**measured, **words, extra=extra)


class _Exchange:
    """The answers to one exchange's requests, filled on the loop thread; `done` is released
    once: when the last answer has arrived, or on the first failure (sending, timeout)."""

    def __init__(self, n: int):
        self.done = threading.Lock()
        self.done.acquire()
        self.answers: list = [None] * n
        self.arrived_s = [0.0] * n
        self.futures: list = []
        self.timer: asyncio.TimerHandle | None = None
        self._left = n

    def answered(self, i: int, fut) -> None:
        if self._left <= 0:  # failed or timed out: released already
            return
        self.arrived_s[i] = time.perf_counter()
        if fut.cancelled():
            self.answers[i] = ConnectionError("request cancelled")
        else:
            self.answers[i] = fut.exception() or fut.result()
        self._left -= 1
        if self._left == 0:
            if self.timer is not None:
                self.timer.cancel()
            self.done.release()

    def fail(self, exc: BaseException) -> None:
        if self._left <= 0:
            return
        self._left = -1  # answers arriving later release nothing
        self.answers = [exc] * len(self.answers)
        if self.timer is not None:
            self.timer.cancel()
        for fut in self.futures:  # asyncua drops an answer that comes for a cancelled request
            fut.cancel()
        self.done.release()


def _coerce(vtype: ua.VariantType, value: float):
    """A value as the node's data type takes it: integers rounded and saturated, Boolean, float."""
    if vtype in INT_RANGE:
        lo, hi = INT_RANGE[vtype]
        return max(lo, min(hi, int(round(value))))
    if vtype == ua.VariantType.Boolean:
        return bool(value)
    return float(value)


_WRITE_HINTS = {
    ua.StatusCodes.BadOutOfRange: " (the PLC refused the value: out of its range)",
    ua.StatusCodes.BadUserAccessDenied: " (the node is not writable for this user: check its access level)",
    ua.StatusCodes.BadNotWritable: " (the node is not writable: check its access level in the PLC project)",
    ua.StatusCodes.BadTypeMismatch: " (the node's data type changed since the link opened?)",
}


async def _quiet_disconnect(client: Client) -> None:
    try:
        await client.disconnect()
    except Exception:  # noqa: BLE001 - best effort after a failed connect
        pass
