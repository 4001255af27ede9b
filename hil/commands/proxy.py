"""`hil proxy --listen HOST:PORT --upstream modbus-tcp://PLC:502 [--faults FILE] [--rig FILE]`:
a Modbus TCP proxy in front of a PLC that applies the bus faults of FILE (a scenario's
[[faults]]) on the run's timeline, which starts at the bench's first write of the run bit."""

from __future__ import annotations

import logging
import signal
import sys
import threading
import tomllib
from pathlib import Path
from urllib.parse import urlsplit

from hil.rig import load_rig
from planner.errors import UserError


class ProxyArgsError(UserError, ValueError):
    """Bad options of `hil proxy`."""


def register(sub) -> None:
    p = sub.add_parser("proxy", help="Modbus TCP proxy in front of a PLC that injects bus faults on a timeline")
    p.add_argument("--listen", metavar="HOST:PORT", default="127.0.0.1:5021",
                   help="address to listen on (default 127.0.0.1:5021; port 0 = a free port)")
    p.add_argument("--upstream", metavar="URL", required=True, help="the PLC: modbus-tcp://HOST:PORT")
    p.add_argument("--faults", metavar="FILE", help="a TOML with [[faults]] (the bus kinds are applied)")
    p.add_argument("--rig", metavar="FILE", help="rig file: the control word register that starts the timeline")
    p.set_defaults(func=_run)


def host_port(text: str, what: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise ProxyArgsError(f"{what} {text!r}: expected HOST:PORT")
    try:
        number = int(port)
    except ValueError:
        raise ProxyArgsError(f"{what} {text!r}: port {port!r} is not a number") from None
    if not 0 <= number <= 65535:
        raise ProxyArgsError(f"{what} {text!r}: port {number} outside 0..65535")
    return host.strip("[]"), number


def load_bus_faults(path: str | None) -> list:
    from hil.faults import BUS_KINDS, parse_faults

    if not path:
        return []
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ProxyArgsError(f"{p}: faults file not found") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ProxyArgsError(f"{p}: cannot read faults: {exc}") from None
    faults = parse_faults(data.get("faults", []), str(p))
    others = [f.label for f in faults if f.kind not in BUS_KINDS]
    if others:
        logging.getLogger(__name__).warning("%s: not bus faults, not applied by the proxy: %s", p, ", ".join(others))
    return [f.bus_fault() for f in faults if f.kind in BUS_KINDS]


def _run(args) -> int:
    from plc_interface.modbus_proxy import ModbusProxy

    host, port = host_port(args.listen, "--listen")
    up = urlsplit(args.upstream)
    if up.scheme != "modbus-tcp" or not up.hostname:
        raise ProxyArgsError(f"--upstream {args.upstream!r}: expected modbus-tcp://HOST:PORT")
    try:
        up_port = up.port or 502
    except ValueError:
        raise ProxyArgsError(f"--upstream {args.upstream!r}: bad port") from None
    if host not in ("127.0.0.1", "localhost", "::1"):
        print(f"hil proxy: WARNING: listening on {host}: anyone who reaches this address can drive the PLC "
              "through the proxy (Modbus has no authentication)", file=sys.stderr)
    rig = load_rig(args.rig)
    faults = load_bus_faults(args.faults)
    proxy = ModbusProxy(up.hostname, up_port, faults, host=host, port=port,
                        control_word_register=rig.registers.control_word).start()
    print(f"proxying Modbus TCP {proxy.address[0]}:{proxy.address[1]} -> {up.hostname}:{up_port} with "
          f"{len(faults)} bus fault(s); the timeline starts at the first run write", flush=True)
    stopped = threading.Event()
    old = {s: signal.signal(s, lambda *_: stopped.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        while not stopped.wait(0.2):
            pass
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        proxy.stop()
    print(f"proxy stopped; faults applied: {dict(proxy.applied) or 'none'}")
    return 0
