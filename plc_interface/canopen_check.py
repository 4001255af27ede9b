"""`hil link canopen-check URL`: is this CAN interface up, at the right bitrate, and are the two
CiA 402 drives on it what the CANopen link needs? Read-only: SDO uploads and listening, no
configuration, no NMT command, no PDO (so it can run beside a bench that is running).

Per step one line, ok / FAIL / warn, with what to do about a failure:
- interface (SocketCAN only, from /sys/class/net and `ip -details -json link show`): present,
  up, its bitrate (against `?bitrate=` when given), its controller state (ERROR-ACTIVE, or
  ERROR-PASSIVE / BUS-OFF: wiring, termination, bitrate);
- the bus opens in python-can;
- per drive (hoist_node, crowd_node): device type 0x1000 is CiA 402, identity 0x1018 (vendor,
  product, revision, serial), supported drive modes 0x6502 offer vl, the statusword 0x6041 and
  its CiA 402 state, the mode shown 0x6061, the heartbeat producer time 0x1017, and a heartbeat
  (0x700 + node id) heard with its NMT state.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import subprocess
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

from plc_interface.link import LinkError, open_link

if TYPE_CHECKING:
    from hil.rig import Rig

NMT_STATES = {0x00: "BOOTUP", 0x04: "STOPPED", 0x05: "OPERATIONAL", 0x7F: "PRE-OPERATIONAL"}
VL_MODE_BIT = 1 << 1  # 0x6502 bit 1: velocity mode (vl)


@dataclass(frozen=True)
class Check:
    name: str
    status: str  # "ok", "FAIL", "warn"
    detail: str


def _socketcan_checks(channel: str, bitrate: int | None) -> list[Check]:
    out: list[Check] = []
    sys_dir = f"/sys/class/net/{channel}"
    if not os.path.isdir(sys_dir):
        out.append(Check("interface", "FAIL", f"no network interface {channel!r}: is the adapter plugged in and its "
                                              "driver loaded (modprobe can_raw; gs_usb, peak_usb, ...)? "
                                              "`ip -details link show` lists what there is"))
        return out
    with open(f"{sys_dir}/operstate") as f:
        oper = f.read().strip()
    info: dict = {}
    if shutil.which("ip"):
        try:
            js = subprocess.run(["ip", "-details", "-json", "link", "show", channel], capture_output=True, text=True,
                                timeout=5)
            info = (json.loads(js.stdout or "[]") or [{}])[0]
        except (OSError, subprocess.SubprocessError, ValueError):
            info = {}
    kind = info.get("linkinfo", {}).get("info_kind", "")
    if kind and kind not in ("can", "vcan"):
        out.append(Check("interface", "FAIL", f"{channel} is a {kind} interface, not CAN"))
        return out
    data = info.get("linkinfo", {}).get("info_data", {})
    up = oper in ("up", "unknown") and "UP" in info.get("flags", ["UP"])
    out.append(Check("interface", "ok" if up else "FAIL",
                     f"{channel} ({kind or 'can'}) is {oper}" + ("" if up else
                     f": sudo ip link set {channel} up type can bitrate {bitrate or 500000}")))
    have = data.get("bittiming", {}).get("bitrate")
    if kind == "vcan":
        out.append(Check("bitrate", "warn", f"{channel} is a virtual CAN (vcan): no bitrate, no drives"))
    elif have is None:
        out.append(Check("bitrate", "warn", "bitrate unknown (no `ip -details` output)"))
    elif bitrate and int(have) != int(bitrate):
        out.append(Check("bitrate", "FAIL", f"{channel} runs at {have} bit/s, the URL says {bitrate}: "
                                            f"sudo ip link set {channel} down; sudo ip link set {channel} type can "
                                            f"bitrate {bitrate}; sudo ip link set {channel} up"))
    else:
        out.append(Check("bitrate", "ok", f"{have} bit/s (every node on the bus must use the same)"))
    state = data.get("state")
    if state:
        good = state == "ERROR-ACTIVE"
        out.append(Check("controller", "ok" if good else "FAIL", f"controller state {state}" + ("" if good else
                         ": check the wiring, the 120 ohm termination at both ends, and the bitrate; "
                         f"`ip link set {channel} type can restart-ms 100` recovers from BUS-OFF")))
    return out


def check_canopen(url: str, rig: Rig, *, listen_s: float | None = None) -> list[Check]:
    """Every check for `url`, in order; stops at the first failure that makes the rest moot."""
    import can
    import canopen
    from canopen.sdo import SdoAbortedError, SdoCommunicationError

    from plc_interface.cia402 import DRIVES, eds_path

    sdo_log = logging.getLogger("canopen.sdo.client")  # each failed upload is one Check line already
    if sdo_log.level == logging.NOTSET:
        sdo_log.setLevel(logging.CRITICAL)
    link = open_link(url, rig)
    if link.scheme != "canopen":
        raise LinkError(f"{url}: canopen-check needs a canopen:// URL")
    if link.emulation is not None:
        raise LinkError(f"{url}: canopen-check looks at a real bus; drop ?emulate=1")
    out: list[Check] = []
    if link.interface == "socketcan":
        out += _socketcan_checks(link.channel, link.bitrate)
        if any(c.status == "FAIL" and c.name == "interface" for c in out):
            return out
    kw: dict = {"interface": link.interface, "channel": link.channel}
    if link.interface == "virtual":
        kw["ignore_config"] = True
    if link.bitrate:
        kw["bitrate"] = link.bitrate
    try:
        bus = can.Bus(**kw)
    except (can.CanError, ValueError, OSError, ImportError) as exc:
        out.append(Check("bus", "FAIL", f"python-can cannot open {link.where}: {exc}"))
        return out
    out.append(Check("bus", "ok", f"python-can opened {link.where}"))
    net = canopen.Network(bus)
    heard: dict[int, int] = {}

    def on_heartbeat(can_id: int, data: bytes, _ts: float) -> None:
        if data:
            heard[can_id - 0x700] = data[0] & 0x7F

    try:
        net.connect()
        for nid in link.node_ids.values():
            net.subscribe(0x700 + nid, on_heartbeat)
        for drive in DRIVES:
            nid = link.node_ids[drive]
            label = f"{drive} (node {nid})"
            node = canopen.RemoteNode(nid, eds_path())
            node.sdo.RESPONSE_TIMEOUT = link.timeout_s
            node.sdo.MAX_RETRIES = 1
            net.add_node(node)

            def read(index: int, sub: int | None = None, node=node):
                var = node.sdo[index] if sub is None else node.sdo[index][sub]
                return var.raw

            try:
                dtype = int(read(0x1000))
            except SdoCommunicationError:
                out.append(Check(label, "FAIL", f"no SDO answer within {link.timeout_s:g} s: is the drive powered, "
                                                f"is {drive}_node={nid} its node id, is the bitrate the drive's?"))
                continue
            except SdoAbortedError as exc:
                out.append(Check(label, "FAIL", f"refused to read the device type 0x1000: {exc}"))
                continue
            profile = dtype & 0xFFFF
            out.append(Check(f"{label} device type", "ok" if profile == 402 else "FAIL",
                             f"0x{dtype:08X} (profile {profile}" + (", CiA 402)" if profile == 402 else
                             "): not a CiA 402 drive")))
            details = []
            for key, (index, sub) in {"vendor": (0x1018, 1), "product": (0x1018, 2), "revision": (0x1018, 3),
                                      "serial": (0x1018, 4)}.items():
                try:
                    details.append(f"{key} 0x{int(read(index, sub)):08X}")
                except (SdoAbortedError, SdoCommunicationError, KeyError):
                    details.append(f"{key} n/a")
            out.append(Check(f"{label} identity", "ok", ", ".join(details)))
            for name, index, judge in (
                ("drive modes 0x6502", 0x6502, lambda v: (bool(v & VL_MODE_BIT), f"0x{v:08X}" + (
                    ", velocity mode (vl) offered" if v & VL_MODE_BIT else ": no velocity mode (vl)"))),
                ("statusword 0x6041", 0x6041, lambda v: (True, f"0x{v:04X} ({_cia402_state(v)})")),
                ("mode shown 0x6061", 0x6061, lambda v: (True, f"{v} ({'vl' if v == 2 else 'not vl yet: the link sets 2'})")),
                ("heartbeat producer 0x1017", 0x1017, lambda v: (True, f"{v} ms" + ("" if v else
                    ": off (the link does not need it; the drive watches the bench's heartbeat)"))),
            ):
                try:
                    ok, text = judge(int(read(index)))
                    out.append(Check(f"{label} {name}", "ok" if ok else "FAIL", text))
                except SdoAbortedError as exc:
                    out.append(Check(f"{label} {name}", "FAIL", f"refused: {exc}"))
                except SdoCommunicationError:
                    out.append(Check(f"{label} {name}", "FAIL", "no answer"))
        wait = listen_s if listen_s is not None else 1.5
        end = time.monotonic() + wait
        while time.monotonic() < end and len(heard) < len(link.node_ids):
            time.sleep(0.02)
        for drive in DRIVES:
            nid = link.node_ids[drive]
            if nid in heard:
                out.append(Check(f"{drive} (node {nid}) NMT", "ok", f"heartbeat heard: {NMT_STATES.get(heard[nid], hex(heard[nid]))}"))
            else:
                out.append(Check(f"{drive} (node {nid}) NMT", "warn", f"no heartbeat within {wait:g} s (0x1017 = 0?)"))
    finally:
        try:
            net.disconnect()
        except (can.CanError, OSError):
            pass
    return out


def _cia402_state(statusword: int) -> str:
    from plc_interface.cia402 import state_of

    try:
        return state_of(statusword).value
    except (ValueError, KeyError):
        return "unknown state"
