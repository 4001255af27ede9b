"""`hil link check URL [--json] [--rig FILE]`: connect, read status and feedback once, print
them. The first thing a bench engineer runs against a new PLC; it writes nothing to the device.

Exit 0 when the device answered and reports no fault, 1 when it answered with the fault bit set,
2 when it could not be reached or answered with an error (the message says which).
"""

from __future__ import annotations

import json
import math

from hil.rig import load_rig
from plc_interface.link import (
    STATUS_FAULT,
    STATUS_READY,
    STATUS_RUNNING,
    STATUS_STOPPED,
    STATUS_WATCHDOG,
    STATUS_WIRE_BREAK,
    open_link,
)

STATUS_BITS = [
    (STATUS_READY, "ready"),
    (STATUS_RUNNING, "running"),
    (STATUS_FAULT, "fault"),
    (STATUS_WATCHDOG, "watchdog tripped"),
    (STATUS_WIRE_BREAK, "wire break"),
    (STATUS_STOPPED, "stopped"),
]


def register(sub) -> None:
    p = sub.add_parser("link", help="talk to a PLC, drives or the FMU through a link URL")
    ls = p.add_subparsers(dest="link_command", metavar="ACTION", required=True)
    c = ls.add_parser("check", help="connect, read status and feedback once, print them (writes nothing)")
    c.add_argument("url", metavar="URL", help="fmu:, modbus-tcp://host:port?unit=1, modbus-rtu:///dev/ttyX?baud=19200, canopen://..., opcua://host:4840")
    c.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    c.add_argument("--rig", metavar="FILE", help="rig file (register map, unit id, timeout)")
    c.set_defaults(func=_check)


def status_names(word: int) -> list[str]:
    return [name for bit, name in STATUS_BITS if word & bit]


def fault_name(code: int) -> str:
    from plc_interface.plc_logic import FaultCode

    try:
        return FaultCode(code).name.lower()
    except ValueError:
        return "device-specific"


def _json_number(value):
    return None if isinstance(value, float) and not math.isfinite(value) else value


def _check(args) -> int:
    rig = load_rig(args.rig)
    link = open_link(args.url, rig)
    link.open()  # no context manager: a check must not send stop to a PLC that is running
    try:
        fb = link.read()
        rtt_s = link.last_read_rtt_s
    finally:
        link.close()
    report = {
        "url": args.url,
        "link": link.scheme,
        "status_word": fb.status_word,
        "status": status_names(fb.status_word),
        "fault_code": fb.fault_code,
        "fault": fault_name(fb.fault_code) if fb.fault_code else "none",
        "heartbeat_echo": fb.heartbeat_echo,
        "cycle_counter": fb.cycle_counter,
        "hoist_speed_rpm": fb.hoist_speed_rpm,
        "crowd_speed_rpm": fb.crowd_speed_rpm,
        "hoist_force_N": fb.hoist_force_N,
        "crowd_force_N": fb.crowd_force_N,
        "extra": fb.extra,
        "read_rtt_ms": rtt_s * 1e3,
    }
    if args.json:
        # A register that holds no number yet (0xFFFF 0xFFFF is a float32 NaN) is null in JSON.
        report = {k: _json_number(v) for k, v in report.items()}
        report["extra"] = {k: _json_number(v) for k, v in fb.extra.items()}
        print(json.dumps(report, indent=2, allow_nan=False, default=float))
    else:
        print(f"{args.url}: answered in {rtt_s * 1e3:.2f} ms")
        print(f"  status word   0x{fb.status_word:04x}  ({', '.join(report['status']) or 'no bits set'})")
        print(f"  fault code    {fb.fault_code} ({report['fault']})")
        print(f"  heartbeat echo {fb.heartbeat_echo}   PLC cycle counter {fb.cycle_counter}")
        print(f"  hoist  {fb.hoist_speed_rpm:10.2f} rpm  {fb.hoist_force_N:12.1f} N")
        print(f"  crowd  {fb.crowd_speed_rpm:10.2f} rpm  {fb.crowd_force_N:12.1f} N")
        for k, v in sorted(fb.extra.items()):
            print(f"  {k:<16} {v:.6g}")
    return 1 if fb.status_word & STATUS_FAULT else 0
