"""`canopen://interface/channel?hoist_node=1&crowd_node=2&bitrate=500000`: two CiA 402 drives.

The bench is the CANopen master of two frequency converters in velocity mode (vl), hoist and
crowd, over any python-can interface (`canopen://socketcan/can0`, `canopen://pcan/PCAN_USBBUS1`;
`canopen://virtual/hil0` for the in-process virtual bus the emulated drives join).

URL options: `hoist_node` (1) and `crowd_node` (2), the drives' node ids; `master_node` (127),
the bench's own id in its heartbeat; `bitrate` (bit/s, passed to python-can); `timeout` (s, the
rig's `plc.timeout_s`); `lockstep` (1 on the virtual bus, whose emulated drives step the plant
per SYNC, else 0); `emulate=1` starts the emulated drives and their FMU plant in this process
(`cia402_drive.InProcessDrives`; the plan's `surface` and `start_yz_m`, and `fmu_path`, come
from the LinkContext). The link itself is only the master: the emulation is a separate object it
starts at open and stops at close.

Connect (`open`, each step bounded by the timeout): enter pre-operational, read the device type
(0x1000 must be a CiA 402 device), the supported modes (0x6502 must offer vl), set the mode of
operation 0x6060 = 2 and read it back from 0x6061, read the motor rated torque 0x6076 and the vl
velocity limit 0x6046:02 (the rig's full-scale speed must not exceed it), write the PDO mapping
(`cia402.RPDO1`, `TPDO1`, `TPDO2`, all synchronous), arm the heartbeat consumer 0x1016:01 with
the rig's `plc.watchdog_s`, start the nodes (NMT operational) and send the first heartbeat.

Per cycle: `write()` turns the setpoints (mA, as the PLC's analog references) into vl target
velocities with the rig's one scaling (`planner.signal.mA_to_rpm`) and the control word into
the CiA 402 controlword that moves each drive one transition towards what was asked; one RPDO
per drive. `read()` sends SYNC and waits for both drives' TPDOs. Forces come from the torque
actual value through the drive train, F = (T - J dw/dt) i eta / r, with T = 0x6077/1000 * 0x6076,
J, i, eta, r from the rig's `drives.*` and dw/dt from successive velocity actual samples (one
SYNC apart): the rope and rack forces of Eq. 10, which the plant and the planner report. The plain statics T i eta / r (motor inertia included) is in `extra`.

Round trip: `last_write_rtt_s` is the time to queue the RPDOs (CAN has no write confirmation);
`last_read_rtt_s` runs from SYNC to the last TPDO of the cycle.

Reconnect policy: none inside a run. A cycle without both drives' TPDOs raises `LinkTimeout`
naming the silent node; the runner counts missed cycles and stops the run. `close()` then
`open()` reconnects from scratch (new bus, full configuration); a drive that tripped meanwhile
stays in fault until the runner's fault reset.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from typing import TYPE_CHECKING
from urllib.parse import parse_qsl, urlsplit

import can
import canopen
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from planner.signal import full_scale_rpm, mA_to_rpm
from plc_interface import cia402
from plc_interface.cia402 import DRIVES, State, eds_path
from plc_interface.link import (
    Control,
    Feedback,
    Link,
    LinkContext,
    LinkError,
    LinkLost,
    LinkTimeout,
    Setpoints,
    Status,
    register_link,
    url_option,
)

if TYPE_CHECKING:
    from hil.rig import Rig

log = logging.getLogger(__name__)

QUERY_KEYS = ("hoist_node", "crowd_node", "master_node", "bitrate", "timeout", "lockstep", "emulate")
DEFAULT_MASTER_NODE = 127
MAX_STOP_S = 10.0  # stop() waits at most this long for a quick stop to bring the drives to rest


class CanopenRangeError(LinkError, ValueError):
    """A setpoint or a rig value the drives cannot take (names the drive and the value)."""


def _bool(text: str, key: str) -> bool:
    if text.lower() in ("1", "true", "yes", "on"):
        return True
    if text.lower() in ("0", "false", "no", "off"):
        return False
    raise LinkError(f"canopen URL: {key}={text!r} is not a yes/no value (use 1 or 0)")


@register_link("canopen")
class CanopenLink(Link):
    """Master of the hoist and crowd CiA 402 drives (velocity mode) on one CAN bus."""

    def __init__(self, rig: Rig, *, interface: str, channel: str, hoist_node: int = 1, crowd_node: int = 2,
                 master_node: int = DEFAULT_MASTER_NODE, bitrate: int | None = None,
                 timeout_s: float | None = None, lockstep: bool | None = None, emulation=None):
        """emulation: an object with start()/stop() and `step_s` (cia402_drive.InProcessDrives)
        that brings up emulated drives when the link opens; None for real drives."""
        super().__init__(rig)
        # With an in-process emulation the plant steps once per cycle, by the emulation's step
        # (the runner checks `plant_step_s` of a lock-step link against its own cycle).
        self.emulation = emulation
        self.cycle_s = emulation.step_s if emulation is not None else None
        ids = {"hoist_node": hoist_node, "crowd_node": crowd_node, "master_node": master_node}
        for key, value in ids.items():
            if not 1 <= value <= 127:
                raise CanopenRangeError(f"canopen link: {key}={value} is not a CANopen node id (1-127)")
        if len(set(ids.values())) != 3:
            raise LinkError(f"canopen link: hoist, crowd and master need three different node ids, got {ids}")
        if not interface or not channel:
            raise LinkError("canopen link: the URL needs an interface and a channel: canopen://virtual/hil0")
        self.interface, self.channel, self.bitrate = interface, channel, bitrate
        self.node_ids = {"hoist": hoist_node, "crowd": crowd_node}
        self.master_node = master_node
        self.timeout_s = float(timeout_s if timeout_s is not None else rig.plc.timeout_s)
        # On a virtual bus the drives are emulated and step once per SYNC: the plant is lock-step.
        self._lockstep = (interface == "virtual") if lockstep is None else lockstep
        self.where = f"{interface}/{channel}"
        self.network: canopen.Network | None = None
        self.nodes: dict[str, canopen.RemoteNode] = {}
        self.rated_torque_Nm: dict[str, float] = {}
        self._answering: set[str] = set()  # drives that answered lately (close() resets only those)
        self.vl_max_rpm: dict[str, int] = {}
        self.states: dict[str, State] = {d: State.SWITCH_ON_DISABLED for d in DRIVES}
        self.sent_controlword: dict[str, int] = {d: 0 for d in DRIVES}
        self.last_control_word = 0
        self._cobs: dict[int, tuple[str, int]] = {}
        self._rx: dict[int, bytes] = {}
        self._rx_done = threading.Event()
        self._rx_lock = threading.Lock()
        self._rx_last_s = 0.0
        self._hb_period_s = max(rig.plc.watchdog_s / 4.0, 0.001)
        self._hb_sent_s = -math.inf
        self._prev_sample: dict[str, tuple[float, int, float]] = {}
        self._sync_s = 0.0  # perf_counter time of the last SYNC sent
        self.basic: dict[str, bool] = {d: False for d in DRIVES}  # drive lacks 0x2100-0x2102
        self._answered: dict[str, int] = {}

    # -- construction ----------------------------------------------------------------------------
    @classmethod
    def from_url(cls, url: str, ctx: LinkContext) -> CanopenLink:
        rig = ctx.rig
        parts = urlsplit(url)
        interface = parts.netloc
        channel = parts.path[1:] if parts.path.startswith("/") else parts.path
        q = dict(parse_qsl(parts.query, keep_blank_values=True))
        unknown = sorted(set(q) - set(QUERY_KEYS))
        if unknown:
            raise LinkError(f"{url}: unknown option(s) {', '.join(unknown)}; known: {', '.join(QUERY_KEYS)}")
        args: dict = {}
        for key in ("hoist_node", "crowd_node", "master_node"):
            if key in q:
                args[key] = url_option(q, key, None, int, 1, 127, url, ": not a CANopen node id")
        if "bitrate" in q:
            args["bitrate"] = url_option(q, "bitrate", None, int, 10_000, 1_000_000, url, " bit/s")
        if "timeout" in q:
            args["timeout_s"] = url_option(q, "timeout", None, float, 0.001, 60.0, url, " s")
        if "lockstep" in q:
            args["lockstep"] = _bool(q["lockstep"], "lockstep")
        if "emulate" in q and _bool(q["emulate"], "emulate"):
            from plc_interface.cia402_drive import InProcessDrives

            args["emulation"] = InProcessDrives(
                rig, interface=interface, channel=channel, hoist_node=args.get("hoist_node", 1),
                crowd_node=args.get("crowd_node", 2), bitrate=args.get("bitrate"), surface=ctx.surface,
                start_yz_m=ctx.start_yz_m, fmu_path=ctx.fmu_path, step_s=ctx.cycle_s or rig.plc.cycle_s,
                boulders=ctx.boulders)
        return cls(rig, interface=interface, channel=channel, **args)

    @property
    def lockstep(self) -> bool:
        return self._lockstep

    def _label(self, drive: str) -> str:
        return f"CANopen node {self.node_ids[drive]} ({drive}) on {self.where}"

    # -- lifecycle -------------------------------------------------------------------------------
    def open(self) -> None:
        if self.network is not None:
            return
        if self.emulation is not None:
            try:
                self.emulation.start()
            except BaseException:
                self.emulation.stop()
                raise
        kw: dict = {"interface": self.interface, "channel": self.channel}
        if self.interface == "virtual":
            kw["ignore_config"] = True
        if self.bitrate:
            kw["bitrate"] = self.bitrate
        try:
            bus = can.Bus(**kw)
        except (can.CanError, ValueError, OSError, ImportError) as exc:
            self._stop_emulation()
            raise LinkLost(f"canopen link: cannot open CAN interface {self.where}: {exc}") from exc
        net = canopen.Network(bus)
        net.NOTIFIER_CYCLE = cia402.NOTIFIER_CYCLE_S
        self.network = net  # from here on close() releases the bus, whatever fails below
        self._answering = set()
        self._hb_sent_s = -math.inf
        eds = eds_path()
        try:
            for drive in DRIVES:
                node = canopen.RemoteNode(self.node_ids[drive], eds)
                node.sdo.RESPONSE_TIMEOUT = self.timeout_s
                node.sdo.MAX_RETRIES = 1  # canopen counts attempts: one request, no retry
                net.add_node(node)
                node.emcy.add_callback(self._emcy_logger(drive))
                self.nodes[drive] = node
            net.connect()
            for drive in DRIVES:
                self._configure(drive)
                self._answering.add(drive)
            for drive in DRIVES:
                self.nodes[drive].nmt.state = "OPERATIONAL"
            self._subscribe()
            self._send_heartbeat(self._heartbeat)
            for drive in DRIVES:
                self.states[drive] = self._state_of(drive, self._sdo_read(drive, 0x6041))
            self.sent_controlword = {d: 0 for d in DRIVES}
            self._prev_sample = {}
            self._answered = {}
            log.info("canopen link open on %s: hoist node %d, crowd node %d (%s, %s)", self.where,
                     self.node_ids["hoist"], self.node_ids["crowd"], self.states["hoist"].value,
                     self.states["crowd"].value)
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        net, self.network = self.network, None
        if net is not None:
            for drive, node in self.nodes.items():
                if drive not in self._answering:
                    continue  # never configured, or silent in the last cycle: nothing to undo there
                try:
                    # Leave the drives unmonitored and quiet: a clean close is not a lost master.
                    node.sdo[0x1016][1].raw = 0
                    node.nmt.state = "PRE-OPERATIONAL"
                except (SdoCommunicationError, SdoAbortedError, can.CanError, RuntimeError) as exc:
                    log.debug("%s: not reset at close: %s", self._label(drive), exc)
            for cob in list(self._cobs):
                net.unsubscribe(cob, self._on_tpdo)
            try:
                net.disconnect()
            except (can.CanError, OSError) as exc:
                log.warning("canopen link: closing %s: %s", self.where, exc)
        self.nodes = {}
        self._cobs = {}
        self._stop_emulation()

    def _emcy_logger(self, drive: str):
        def on_emcy(err) -> None:
            if err.code:
                log.warning("%s: EMCY 0x%04X (%s), error register 0x%02X", self._label(drive), err.code,
                            err.get_desc(), err.register)
            else:
                log.info("%s: EMCY error reset", self._label(drive))

        return on_emcy

    def _stop_emulation(self) -> None:
        if self.emulation is not None:
            self.emulation.stop()

    # -- configuration by SDO --------------------------------------------------------------------
    def _sdo_read(self, drive: str, index: int, subindex: int | None = None) -> int:
        node = self.nodes[drive]
        var = node.sdo[index] if subindex is None else node.sdo[index][subindex]
        try:
            return var.raw
        except SdoCommunicationError as exc:
            raise LinkTimeout(
                f"{self._label(drive)} did not answer (SDO upload of 0x{index:04X} within {self.timeout_s:g} s): "
                f"is the drive powered and on this bus, is {drive}_node={self.node_ids[drive]} its node id, "
                f"is the bitrate right?"
            ) from exc
        except SdoAbortedError as exc:
            raise LinkError(f"{self._label(drive)} refused to read 0x{index:04X}"
                            f"{'' if subindex is None else f':{subindex}'}: {exc}") from exc

    def _sdo_write(self, drive: str, index: int, subindex: int | None, value: int) -> None:
        node = self.nodes[drive]
        var = node.sdo[index] if subindex is None else node.sdo[index][subindex]
        try:
            var.raw = value
        except SdoCommunicationError as exc:
            raise LinkTimeout(f"{self._label(drive)} did not answer the SDO write of 0x{index:04X} "
                              f"within {self.timeout_s:g} s") from exc
        except SdoAbortedError as exc:
            raise LinkError(f"{self._label(drive)} refused 0x{index:04X}"
                            f"{'' if subindex is None else f':{subindex}'} ({var.od.name}) = {value}: {exc}") from exc

    def _configure(self, drive: str) -> None:
        node = self.nodes[drive]
        label = self._label(drive)
        node.nmt.state = "PRE-OPERATIONAL"  # PDOs are configured with the node out of operation
        device_type = self._sdo_read(drive, 0x1000)
        if device_type & 0xFFFF != cia402.DEVICE_TYPE_PROFILE:
            raise LinkError(f"{label} is not a CiA 402 drive (device type 0x{device_type:08X}; "
                            f"expected profile {cia402.DEVICE_TYPE_PROFILE} in bits 0-15): wrong node id?")
        modes = self._sdo_read(drive, 0x6502)
        if not modes & cia402.SUPPORTED_MODE_VL_BIT:
            raise LinkError(f"{label} does not offer velocity mode vl (supported drive modes 0x{modes:08X})")
        self._sdo_write(drive, 0x6060, None, cia402.MODE_VELOCITY)
        shown = self._sdo_read(drive, 0x6061)
        if shown != cia402.MODE_VELOCITY:
            raise LinkError(f"{label} shows mode of operation {shown} after 0x6060 = {cia402.MODE_VELOCITY} (vl)")
        self.rated_torque_Nm[drive] = self._sdo_read(drive, 0x6076) / 1000.0
        if self.rated_torque_Nm[drive] <= 0:
            raise LinkError(f"{label}: motor rated torque 0x6076 is 0; forces cannot be computed")
        rig_T = getattr(self.rig.drives, drive).rated_torque_Nm
        if abs(self.rated_torque_Nm[drive] - rig_T) > 0.02 * rig_T:
            log.warning("%s: motor rated torque 0x6076 = %.3f N m, the rig says %.3f N m; using the drive's",
                        label, self.rated_torque_Nm[drive], rig_T)
        self.vl_max_rpm[drive] = self._sdo_read(drive, 0x6046, 2)
        fs = full_scale_rpm(self.rig.signal, drive)
        if fs > self.vl_max_rpm[drive] or fs > 32767:
            raise CanopenRangeError(
                f"rig signal.{drive}_full_scale_rpm = {fs:g} rpm exceeds what {label} accepts "
                f"(vl velocity max amount 0x6046:02 = {self.vl_max_rpm[drive]} rpm; 0x6042 is INTEGER16)")
        try:
            self.basic[drive] = False
            try:
                self._write_pdo(node, node.rpdo[cia402.RPDO1.number], cia402.RPDO1)
            except SdoAbortedError as exc:
                # A drive without the bench heartbeat objects: standard objects only, no echo.
                log.warning("%s refuses to map 0x2100 (%s): running without heartbeat echo and drive "
                            "cycle counter (docs/canopen.md, 'Using a real drive')", label, exc)
                self.basic[drive] = True
                self._write_pdo(node, node.rpdo[cia402.RPDO1.number], cia402.RPDO1_BASIC)
            self._write_pdo(node, node.tpdo[cia402.TPDO1.number], cia402.TPDO1)
            if self.basic[drive]:
                tpdo2 = node.tpdo[cia402.TPDO2.number]
                tpdo2.com_record[1].raw = cia402.TPDO2.cob_id(node.id) | (1 << 31)  # not valid
            else:
                self._write_pdo(node, node.tpdo[cia402.TPDO2.number], cia402.TPDO2)
        except SdoCommunicationError as exc:
            raise LinkTimeout(f"{label} stopped answering while its PDOs were configured") from exc
        except SdoAbortedError as exc:
            raise LinkError(f"{label} refused the PDO mapping (see docs/canopen.md): {exc}") from exc
        watchdog_ms = int(round(self.rig.plc.watchdog_s * 1000))
        if watchdog_ms > 0xFFFF:
            raise CanopenRangeError(f"rig plc.watchdog_s = {self.rig.plc.watchdog_s} s does not fit the "
                                    "16-bit heartbeat consumer time (max 65.535 s)")
        self._sdo_write(drive, 0x1016, 1, (self.master_node << 16) | watchdog_ms)

    def _write_pdo(self, node, pdo_map, layout: cia402.PdoLayout) -> None:
        pdo_map.clear()
        for e in layout.entries:
            pdo_map.add_variable(e.index, e.subindex, e.bits)
        pdo_map.cob_id = layout.cob_id(node.id)
        pdo_map.trans_type = cia402.TRANSMISSION_SYNC
        pdo_map.enabled = True
        pdo_map.save()
        # save() subscribes canopen's own PDO handler; the link decodes its frames itself.
        if self.network is not None and pdo_map.cob_id in self.network.subscribers:
            try:
                self.network.unsubscribe(pdo_map.cob_id, pdo_map.on_message)
            except ValueError:
                pass

    def _subscribe(self) -> None:
        self._cobs = {}
        for drive in DRIVES:
            nid = self.node_ids[drive]
            for layout in (cia402.TPDO1,) if self.basic[drive] else (cia402.TPDO1, cia402.TPDO2):
                self._cobs[layout.cob_id(nid)] = (drive, layout.number)
        for cob in self._cobs:
            self.network.subscribe(cob, self._on_tpdo)

    # -- per cycle -------------------------------------------------------------------------------
    def _need_open(self):
        if self.network is None:
            raise LinkLost(f"canopen link {self.where} is not open")
        return self.network

    def _controlword(self, drive: str, control_word: int) -> int:
        """The CiA 402 command that moves `drive` one transition towards `control_word`."""
        state = self.states[drive]
        if control_word & Control.FAULT_RESET and state in (State.FAULT, State.FAULT_REACTION_ACTIVE):
            # Fault reset acts on the rising edge of bit 7: if it was high last cycle, drop it first.
            return 0 if self.sent_controlword[drive] & cia402.CW_FAULT_RESET else cia402.CMD_FAULT_RESET
        if control_word & Control.STOP:
            return cia402.CMD_QUICK_STOP
        if control_word & Control.ENABLE and control_word & Control.RUN:
            walk = {
                State.SWITCH_ON_DISABLED: cia402.CMD_SHUTDOWN,
                State.READY_TO_SWITCH_ON: cia402.CMD_SWITCH_ON,
            }
            return walk.get(state, cia402.CMD_ENABLE_OPERATION_VL)
        if control_word & Control.ENABLE:
            return cia402.CMD_SHUTDOWN if state is State.SWITCH_ON_DISABLED else cia402.CMD_SWITCH_ON
        return cia402.CMD_SHUTDOWN

    def write(self, setpoints: Setpoints) -> None:
        net = self._need_open()
        t0 = time.perf_counter()
        hb = self._heartbeat & 0xFFFF
        frames = []
        for drive in DRIVES:
            mA = getattr(setpoints, f"{drive}_setpoint_mA")
            if not (math.isfinite(mA) and 0.0 <= mA <= 20.0):
                raise CanopenRangeError(f"{drive} setpoint {mA!r} mA is outside 0-20 mA; nothing was sent")
            rpm = int(round(float(mA_to_rpm(mA, full_scale_rpm(self.rig.signal, drive), self.rig.signal))))
            if rpm > self.vl_max_rpm.get(drive, 32767):
                raise CanopenRangeError(f"{drive} target {rpm} rpm exceeds {self._label(drive)}'s vl limit "
                                        f"{self.vl_max_rpm[drive]} rpm")
            cw = self._controlword(drive, setpoints.control_word)
            data = cia402.RPDO1_BASIC.pack(cw, rpm) if self.basic[drive] else cia402.RPDO1.pack(cw, rpm, hb)
            frames.append((drive, cia402.RPDO1.cob_id(self.node_ids[drive]), data, cw))
        try:
            for drive, cob, data, cw in frames:
                net.send_message(cob, data)
                self.sent_controlword[drive] = cw
        except (can.CanError, OSError) as exc:
            raise LinkLost(f"canopen link: sending on {self.where} failed: {exc}") from exc
        self.last_control_word = setpoints.control_word
        self.last_write_rtt_s = time.perf_counter() - t0

    def _send_heartbeat(self, value: int) -> None:
        # The counter rides in the next RPDO; the CANopen heartbeat (what the drives' consumer
        # watches) goes out at a quarter of the watchdog time, however often the runner calls.
        net = self.network
        if net is None:
            return
        now = time.monotonic()
        if now - self._hb_sent_s >= self._hb_period_s:
            try:
                net.send_message(cia402.HEARTBEAT_COB_BASE + self.master_node, bytes([cia402.NMT_STATE_OPERATIONAL]))
            except (can.CanError, OSError) as exc:
                raise LinkLost(f"canopen link: heartbeat on {self.where} failed: {exc}") from exc
            self._hb_sent_s = now

    def _on_tpdo(self, can_id: int, data: bytes, timestamp: float) -> None:
        # Notifier thread: collect this cycle's frames; the last one wakes read().
        with self._rx_lock:
            self._rx[can_id] = bytes(data)
            if len(self._rx) == len(self._cobs):
                self._rx_last_s = time.perf_counter()
                self._rx_done.set()

    def read(self) -> Feedback:
        net = self._need_open()
        with self._rx_lock:
            self._rx.clear()
            self._rx_done.clear()
        t0 = self._sync_s = time.perf_counter()
        try:
            net.send_message(cia402.SYNC_COB_ID, b"")
        except (can.CanError, OSError) as exc:
            raise LinkLost(f"canopen link: SYNC on {self.where} failed: {exc}") from exc
        if not self._rx_done.wait(self.timeout_s):
            with self._rx_lock:
                got = set(self._rx)
            missing = [f"TPDO{num} of {self._label(d)}" for cob, (d, num) in self._cobs.items() if cob not in got]
            self._answering = {d for cob, (d, _) in self._cobs.items() if cob in got}
            raise LinkTimeout(f"no {', '.join(missing)} within {self.timeout_s:g} s of SYNC")
        self.last_read_rtt_s = self._rx_last_s - t0
        self._answering = set(DRIVES)
        with self._rx_lock:
            rx = dict(self._rx)
        return self._feedback(rx)

    def _state_of(self, drive: str, sw: int) -> State:
        try:
            return cia402.state_of(sw)
        except ValueError as exc:
            raise LinkError(f"{self._label(drive)}: {exc}") from exc

    def _acceleration_rad_s2(self, drive: str, speed_rpm: float, count: int) -> float:
        """Motor acceleration from successive velocity actual samples; 0 for the first sample or a
        restarted counter. The samples are one SYNC apart: in lock-step that is one plant step
        per cycle-counter step (the runner's cycle with `?emulate=1`, else the rig's
        `plc.cycle_s`, what `hil emulate-drives` steps); on a real-time bus the drives sample at
        the SYNCs, so the time between the SYNCs sent."""
        prev = self._prev_sample.get(drive)
        self._prev_sample[drive] = (speed_rpm, count, self._sync_s)
        if prev is None or count <= prev[1]:
            return 0.0
        dt = (count - prev[1]) * (self.cycle_s or self.rig.plc.cycle_s) if self._lockstep else self._sync_s - prev[2]
        if dt <= 0:
            return 0.0
        return (speed_rpm - prev[0]) * (2.0 * math.pi / 60.0) / dt

    def _feedback(self, rx: dict[int, bytes]) -> Feedback:
        vals: dict[str, dict[str, float]] = {}
        for drive in DRIVES:
            nid = self.node_ids[drive]
            sw, speed, torque_pm, err = cia402.TPDO1.unpack(rx[cia402.TPDO1.cob_id(nid)])
            if self.basic[drive]:
                # No echo to report; the count of SYNCs this drive answered stands in for its own.
                self._answered[drive] = count_prev = self._answered.get(drive, 0) + 1
                echo, count = 0, count_prev
            else:
                echo, count = cia402.TPDO2.unpack(rx[cia402.TPDO2.cob_id(nid)])
            state = self._state_of(drive, sw)
            self.states[drive] = state
            p = getattr(self.rig.drives, drive)
            torque_Nm = torque_pm / 1000.0 * self.rated_torque_Nm[drive]
            accel = self._acceleration_rad_s2(drive, float(speed), count)
            k = p.gear_ratio * p.efficiency / p.radius_m
            vals[drive] = dict(sw=sw, state=state, speed=float(speed), torque=torque_Nm,
                               statics=torque_Nm * k, force=(torque_Nm - p.inertia_kgm2 * accel) * k,
                               accel=accel, err=err, echo=echo, count=count)
        h, c = vals["hoist"], vals["crowd"]
        states = (h["state"], c["state"])
        faulted = any(s in (State.FAULT, State.FAULT_REACTION_ACTIVE) for s in states)
        status = 0
        if faulted:
            status |= Status.FAULT
        if cia402.ERR_HEARTBEAT in (h["err"], c["err"]):
            status |= Status.WATCHDOG
        if all(s in (State.SWITCHED_ON, State.OPERATION_ENABLED) for s in states):
            status |= Status.READY
        if all(s is State.OPERATION_ENABLED for s in states):
            status |= Status.RUNNING
        if not faulted and not any(s in (State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE) for s in states):
            status |= Status.STOPPED
        extra = {}
        for drive, v in vals.items():
            extra[f"{drive}_torque_Nm"] = v["torque"]
            extra[f"{drive}_force_statics_N"] = v["statics"]  # T i eta / r, motor inertia not removed
            extra[f"{drive}_accel_rad_s2"] = v["accel"]
            # Shaft power T w, as a drive displays it; the comparison integrates it to E_h, E_c.
            extra[f"{drive}_power_W"] = v["torque"] * v["speed"] * (2.0 * math.pi / 60.0)
            extra[f"{drive}_statusword"] = float(v["sw"])
            extra[f"{drive}_error_code"] = float(v["err"])
            extra[f"{drive}_heartbeat_echo"] = float(v["echo"])
        return Feedback(
            hoist_speed_rpm=h["speed"], crowd_speed_rpm=c["speed"],
            hoist_force_N=h["force"], crowd_force_N=c["force"],
            status_word=status,
            fault_code=int(h["err"] or c["err"]),
            heartbeat_echo=int(min([v["echo"] for d, v in vals.items() if not self.basic[d]], default=0)),
            cycle_counter=int(min(h["count"], c["count"])),
            extra=extra,
        )

    def stop(self) -> None:
        """Zero targets and quick stop; wait (cycle by cycle) until both drives are at rest."""
        self._need_open()
        deadline = time.monotonic() + MAX_STOP_S
        while True:
            self.write(Setpoints(self.zero_mA, self.zero_mA, Control.STOP))
            self.heartbeat()
            fb = self.read()
            if fb.status_word & (Status.STOPPED | Status.FAULT):
                return
            if time.monotonic() > deadline:
                raise LinkError(f"canopen link: the drives on {self.where} did not come to rest within "
                                f"{MAX_STOP_S:g} s of a quick stop (states {self.states['hoist'].value}, "
                                f"{self.states['crowd'].value})")
            if not self._lockstep:
                time.sleep(self.rig.plc.cycle_s)

