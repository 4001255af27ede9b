"""Emulated CiA 402 drives: the hoist and crowd inverters as CANopen slaves on a python-can bus.

For a bench without drives (and for the tests), two `canopen.LocalNode`s built from the project's
EDS (`shovel_drive.eds`) answer SDO, follow NMT, take their RPDO (controlword, vl target velocity,
bench heartbeat counter) and, at every SYNC, run the CiA 402 state machine, send their TPDOs
(statusword, vl velocity actual, torque actual, error code; heartbeat echo and cycle counter) and
advance the plant one step. The plant is the FMU (`fmu.plant.ShovelPlant`): it takes the two
analog references in mA, so each drive turns its velocity demand back into mA with the rig's one
scaling (`planner.signal.rpm_to_mA`, no deadband: the plant's inverter applies its own).

Order at each SYNC (CiA 301 synchronous PDOs): the RPDO received since the last SYNC takes
effect, the state machine moves, the TPDOs carry the state and the actual values sampled at this
SYNC, then the plant advances one step towards the next SYNC. A lock-step master therefore reads
the response to cycle k's setpoint in cycle k + 1, as it would on a real bus.

Heartbeat consumer (0x1016): once the master (the bench, node `producer` in 0x1016:01) has sent
one heartbeat, a gap longer than the consumer time trips both drives: fault, error code 0x8130,
zero speed, until a fault reset. The link writes the rig's `plc.watchdog_s` there at connect.
"""

from __future__ import annotations

import logging
import struct
import threading
import time
from typing import TYPE_CHECKING, Any, Protocol

import can
import canopen
from canopen.sdo import SdoAbortedError

from planner.signal import full_scale_rpm, rpm_to_mA
from plc_interface import cia402
from plc_interface.cia402 import State, eds_path

if TYPE_CHECKING:
    from hil.rig import Rig

log = logging.getLogger(__name__)

ABORT_VALUE_RANGE = 0x06090030
# The plant's geometry-fault bit (fmu.plant.GEOMETRY_FAULT, docs/fmu.md): the motion left the
# modelled envelope and the plant applied the brakes, as a limit switch would trip the drives.
PLANT_GEOMETRY_FAULT = 1 << 10
# A quick stop ends (switch on disabled) once the motor turns slower than this share of rated speed.
STANDSTILL_FRACTION = 0.01


class Plant(Protocol):
    """What the drives need of the plant (`fmu.plant.ShovelPlant` has it)."""

    def set_inputs(self, hoist_setpoint_mA: float, crowd_setpoint_mA: float, enable: bool = True) -> None: ...

    def step(self) -> Any: ...


class Cia402Drive:
    """One emulated drive: its object dictionary, state machine and vl-mode process values."""

    def __init__(self, name: str, node_id: int, rig: Rig, eds: str | None = None):
        self.name = name
        self.drive = getattr(rig.drives, name)
        self.full_scale_rpm = full_scale_rpm(rig.signal, name)
        self.node = canopen.LocalNode(node_id, eds or eds_path())
        self.state = State.NOT_READY_TO_SWITCH_ON
        self.controlword = 0
        self.target_rpm = 0
        self.demand_rpm = 0.0
        self.heartbeat_counter = 0
        self.error_code = cia402.ERR_NONE
        self.mode = 0
        self.speed_rpm = 0.0
        self.torque_Nm = 0.0
        self.sync_count = 0
        self.consumer_node = 0
        self.consumer_time_s = 0.0
        self.last_master_heartbeat: float | None = None
        self._pending_rpdo: dict[int, bytes] = {}
        self._rpdo_layouts: dict[int, tuple[int, str, list[tuple[int, int]]]] = {}
        self._tpdo_layouts: list[tuple[int, str, list[tuple[int, int]]]] = []
        od_set = self.node.sdo.download
        # The drive's own ratings, so that the master reads what the per-mille torque refers to.
        od_set(0x6076, 0, struct.pack("<I", int(round(self.drive.rated_torque_Nm * 1000))))
        od_set(0x6046, 2, struct.pack("<I", int(round(self.drive.rated_speed_rpm))))
        self.node.add_read_callback(self._on_read)
        self.node.add_write_callback(self._on_write)
        self.quick_stop_option = self.node.object_dictionary[0x605A].default

    # -- object dictionary ----------------------------------------------------------------------
    def statusword(self) -> int:
        reached = self.state is State.OPERATION_ENABLED and abs(self.speed_rpm - self.demand_rpm) <= max(
            1.0, STANDSTILL_FRACTION * self.drive.rated_speed_rpm)
        return cia402.statusword(self.state, target_reached=reached)

    def torque_per_mille(self) -> int:
        pm = round(1000.0 * self.torque_Nm / self.drive.rated_torque_Nm)
        return max(-32768, min(32767, int(pm)))

    def value(self, index: int, subindex: int = 0) -> int | None:
        """Live value of a process object (None: not a live object, use the stored value)."""
        if index == 0x6041:
            return self.statusword()
        if index == 0x6044:
            return max(-32768, min(32767, int(round(self.speed_rpm))))
        if index == 0x6043:
            return int(round(self.demand_rpm))
        if index == 0x6077:
            return self.torque_per_mille()
        if index == 0x603F:
            return self.error_code
        if index == 0x1001:
            return 0x01 if self.error_code else 0x00  # generic error bit of the error register
        if index == 0x6061:
            return self.mode
        if index == 0x6060:
            return self.mode
        if index == 0x6040:
            return self.controlword
        if index == 0x6042:
            return self.target_rpm
        if index == 0x2101:
            return self.heartbeat_counter
        if index == 0x2102:
            return self.sync_count & 0xFFFFFFFF
        return None

    def _on_read(self, index: int, subindex: int, od) -> int | None:
        return self.value(index, subindex)

    def _on_write(self, index: int, subindex: int, od, data: bytes) -> None:
        # Runs for SDO downloads (and the link's PDO configuration); a raise becomes an SDO abort.
        if (0x1600 <= index <= 0x17FF or 0x1A00 <= index <= 0x1BFF) and subindex >= 1:
            self._check_mapping_entry(struct.unpack("<I", data)[0], tx=index >= 0x1A00)
        elif index == 0x6060:
            (mode,) = struct.unpack("<b", data)
            if mode != cia402.MODE_VELOCITY:
                raise SdoAbortedError(ABORT_VALUE_RANGE)
            self.mode = mode
        elif index == 0x6040:
            self.apply_controlword(struct.unpack("<H", data)[0])
        elif index == 0x6042:
            self.target_rpm = struct.unpack("<h", data)[0]
        elif index == 0x2100:
            self.heartbeat_counter = struct.unpack("<H", data)[0]
        elif index == 0x1016 and subindex == 1:
            (value,) = struct.unpack("<I", data)
            self.consumer_node = (value >> 16) & 0x7F
            self.consumer_time_s = (value & 0xFFFF) / 1000.0
            self.last_master_heartbeat = None  # monitoring starts with the next heartbeat
        elif index == 0x605A:
            self.quick_stop_option = struct.unpack("<h", data)[0]

    def _check_mapping_entry(self, entry: int, tx: bool) -> None:
        """Refuse a mapping entry as CiA 301 says: unknown object, not mappable, wrong length."""
        if entry == 0:
            return
        idx, sidx, bits = entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF
        od = self.node.object_dictionary
        if idx not in od:
            raise SdoAbortedError(0x06020000)  # object does not exist
        obj = od[idx]
        if not hasattr(obj, "pdo_mappable"):
            if sidx not in obj:
                raise SdoAbortedError(0x06090011)  # subindex does not exist
            obj = obj[sidx]
        readable_for_tx = obj.readable if tx else obj.writable
        if not obj.pdo_mappable or not readable_for_tx or len(obj) != bits:
            raise SdoAbortedError(0x06040041)  # object cannot be mapped to the PDO

    # -- PDO configuration (read back from the object dictionary when NMT starts the node) -------
    def load_pdo_config(self) -> None:
        """Rebuild the PDO layouts from 0x1400/0x1600 and 0x1800/0x1A00 (which a master may
        have rewritten by SDO)."""
        get = self.node.get_data
        od = self.node.object_dictionary

        def layout(com: int, mapping: int):
            cob = struct.unpack("<I", get(com, 1))[0]
            trans = struct.unpack("<B", get(com, 2))[0]
            count = struct.unpack("<B", get(mapping, 0))[0]
            entries, fmt = [], "<"
            for sub in range(1, count + 1):
                m = struct.unpack("<I", get(mapping, sub))[0]
                idx, sidx, bits = m >> 16, (m >> 8) & 0xFF, m & 0xFF
                obj = od[idx] if sidx == 0 else od[idx][sidx]
                fmt += obj.STRUCT_TYPES[obj.data_type].format[-1]
                if bits != len(obj):
                    raise ValueError(f"0x{mapping:04X}:{sub}: {bits} bits mapped for a {len(obj)}-bit object")
                entries.append((idx, sidx))
            return cob, trans, fmt, entries

        self._rpdo_layouts = {}
        self._tpdo_layouts = []
        for n in range(4):
            if 0x1400 + n in od:
                cob, trans, fmt, entries = layout(0x1400 + n, 0x1600 + n)
                if not cob & (1 << 31) and entries:
                    self._rpdo_layouts[cob & 0x7FF] = (trans, fmt, entries)
            if 0x1800 + n in od:
                cob, trans, fmt, entries = layout(0x1800 + n, 0x1A00 + n)
                if not cob & (1 << 31) and entries:
                    self._tpdo_layouts.append((cob & 0x7FF, fmt, entries))

    def rpdo_cob_ids(self) -> list[int]:
        return list(self._rpdo_layouts)

    def on_rpdo(self, can_id: int, data: bytes) -> None:
        trans, _, _ = self._rpdo_layouts[can_id]
        if trans <= 240:
            self._pending_rpdo[can_id] = bytes(data)  # synchronous: acts at the next SYNC
        else:
            self._apply_rpdo(can_id, bytes(data))

    def _apply_rpdo(self, can_id: int, data: bytes) -> None:
        _, fmt, entries = self._rpdo_layouts[can_id]
        try:
            values = struct.unpack(fmt, data[: struct.calcsize(fmt)])
        except struct.error:
            log.warning("%s drive: RPDO 0x%03X of %d bytes is shorter than its mapping", self.name, can_id, len(data))
            return
        for (idx, _), v in zip(entries, values):
            if idx == 0x6040:
                self.apply_controlword(v)
            elif idx == 0x6042:
                self.target_rpm = v
            elif idx == 0x2100:
                self.heartbeat_counter = v

    # -- state machine --------------------------------------------------------------------------
    def apply_controlword(self, cw: int) -> None:
        new = cia402.next_state(self.state, cw, self.controlword, self.quick_stop_option)
        if new is not self.state:
            log.debug("%s drive: %s -> %s (controlword 0x%04X)", self.name, self.state.value, new.value, cw)
            if self.state is State.FAULT:
                self.error_code = cia402.ERR_NONE
                self._emcy(cia402.ERR_NONE)
        self.state = new
        self.controlword = cw

    def trip(self, error_code: int, why: str) -> None:
        """Fault reaction (13) then fault (14): zero speed, the error code latched."""
        if self.state in (State.FAULT, State.FAULT_REACTION_ACTIVE):
            return
        log.warning("%s drive (node %d): fault 0x%04X: %s", self.name, self.node.id, error_code, why)
        self.error_code = error_code
        self.state = State.FAULT  # the reaction (disable the power stage) completes within the SYNC
        self._emcy(error_code)

    def _emcy(self, error_code: int) -> None:
        # The emergency message a CiA 301 device sends on entering (or clearing) a fault.
        if not self.node.has_network():
            return
        try:
            if error_code:
                self.node.emcy.send(error_code, 0x01)  # error register bit 0: generic error
            else:
                self.node.emcy.reset()
        except (can.CanError, RuntimeError) as exc:
            log.warning("%s drive: EMCY not sent: %s", self.name, exc)

    def check_heartbeat(self, now: float) -> None:
        if self.consumer_time_s <= 0 or self.last_master_heartbeat is None:
            return
        gap = now - self.last_master_heartbeat
        if gap > self.consumer_time_s:
            self.trip(cia402.ERR_HEARTBEAT, f"no heartbeat from node {self.consumer_node} for {gap:.3f} s "
                      f"(consumer time {self.consumer_time_s:.3f} s)")
            self.last_master_heartbeat = None  # one trip per loss; monitoring restarts with the next

    def sync(self) -> None:
        """Apply the pending synchronous RPDOs (CiA 301: they act at the SYNC)."""
        for cob, data in self._pending_rpdo.items():
            self._apply_rpdo(cob, data)
        self._pending_rpdo.clear()
        if self.state is State.NOT_READY_TO_SWITCH_ON:
            self.state = State.SWITCH_ON_DISABLED  # 1: self-test done

    def demand_mA(self, signal) -> tuple[float, bool]:
        """The analog reference this drive gives the plant, and whether its power stage is on."""
        if self.state is State.OPERATION_ENABLED and self.mode == cia402.MODE_VELOCITY:
            target = min(max(self.target_rpm, 0), self.vl_max_rpm())  # vl velocity limit (0x6046)
            self.demand_rpm = cia402.vl_demand_rpm(self.controlword, float(target), self.demand_rpm)
            return float(rpm_to_mA(self.demand_rpm, self.full_scale_rpm, signal, deadband=False)), True
        self.demand_rpm = 0.0
        if self.state is State.QUICK_STOP_ACTIVE:
            return float(rpm_to_mA(0.0, self.full_scale_rpm, signal, deadband=False)), True
        return float(rpm_to_mA(0.0, self.full_scale_rpm, signal, deadband=False)), False

    def vl_max_rpm(self) -> int:
        return struct.unpack("<I", self.node.get_data(0x6046, 2))[0]

    def after_step(self) -> None:
        if self.state is State.QUICK_STOP_ACTIVE and cia402.is_quick_stop_finished(self.quick_stop_option):
            if abs(self.speed_rpm) < STANDSTILL_FRACTION * self.drive.rated_speed_rpm:
                self.state = State.SWITCH_ON_DISABLED

    def tpdo_frames(self) -> list[tuple[int, bytes]]:
        frames = []
        for cob, fmt, entries in self._tpdo_layouts:
            vals = []
            for idx, sub in entries:
                v = self.value(idx, sub)
                if v is None:
                    obj = self.node.object_dictionary[idx]
                    v = obj.decode_raw(self.node.get_data(idx, sub))
                vals.append(v)
            frames.append((cob, struct.pack(fmt, *vals)))
        return frames


class EmulatedDrives:
    """The hoist and crowd drives on one python-can bus, stepping `plant` once per SYNC.

    `EmulatedDrives(rig, plant, channel="hil0").start()` joins the in-process virtual bus
    `hil0`; any other python-can `interface` (socketcan, pcan, ...) works the same way.
    """

    def __init__(self, rig: Rig, plant: Plant, *, channel: str = "hil0", interface: str = "virtual",
                 hoist_node: int = 1, crowd_node: int = 2, bitrate: int | None = None,
                 eds: str | None = None):
        if hoist_node == crowd_node:
            raise ValueError(f"hoist and crowd need different node ids (both {hoist_node})")
        self.rig, self.plant = rig, plant
        self.channel, self.interface, self.bitrate = channel, interface, bitrate
        self.drives = {
            "hoist": Cia402Drive("hoist", hoist_node, rig, eds),
            "crowd": Cia402Drive("crowd", crowd_node, rig, eds),
        }
        self.network: canopen.Network | None = None
        self.last_outputs: Any = None
        self.plant_error: str | None = None
        self._lock = threading.Lock()
        self._rpdo_owner: dict[int, Cia402Drive] = {}

    def __enter__(self) -> EmulatedDrives:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def outputs(self):
        """The plant's outputs after the last SYNC's step (waits for a step in progress)."""
        with self._lock:
            return self.last_outputs

    @property
    def hoist(self) -> Cia402Drive:
        return self.drives["hoist"]

    @property
    def crowd(self) -> Cia402Drive:
        return self.drives["crowd"]

    def start(self) -> None:
        """Join the bus, boot both nodes (boot-up message, pre-operational)."""
        if self.network is not None:
            return
        kw: dict[str, Any] = {"interface": self.interface, "channel": self.channel}
        if self.interface == "virtual":
            kw["ignore_config"] = True  # a user's ~/.canrc must not redirect the emulation
        if self.bitrate:
            kw["bitrate"] = self.bitrate
        bus = can.Bus(**kw)
        net = canopen.Network(bus)
        net.NOTIFIER_CYCLE = cia402.NOTIFIER_CYCLE_S
        try:
            for d in self.drives.values():
                net.add_node(d.node)
                d.node.nmt.state = "INITIALISING"  # sends the boot-up message
                d.node.nmt.state = "PRE-OPERATIONAL"
                d.load_pdo_config()
                d.state = State.SWITCH_ON_DISABLED
            net.subscribe(cia402.SYNC_COB_ID, self._on_sync)
            # Every heartbeat COB-ID: the producer to watch (0x1016:01) may be written at any time.
            for node_id in range(1, 128):
                net.subscribe(cia402.HEARTBEAT_COB_BASE + node_id, self._on_heartbeat)
            net.subscribe(0, self._on_nmt)  # after each LocalNode's own NMT handler
            net.connect()
        except BaseException:
            net.disconnect()  # release the bus: stop() does nothing for a drive set never started
            raise
        self.network = net
        self._subscribe_pdos()
        log.info("emulated CiA 402 drives on %s/%s: hoist node %d, crowd node %d", self.interface,
                 self.channel, self.hoist.node.id, self.crowd.node.id)

    def stop(self) -> None:
        """Leave the bus (the plant stays with its owner)."""
        net, self.network = self.network, None
        if net is not None:
            net.disconnect()

    # -- bus callbacks (all in the one notifier thread of this bus) -------------------------------
    def _subscribe_pdos(self) -> None:
        net = self.network
        for cob in list(self._rpdo_owner):
            net.unsubscribe(cob, self._on_rpdo)
        self._rpdo_owner.clear()
        for d in self.drives.values():
            for cob in d.rpdo_cob_ids():
                self._rpdo_owner[cob] = d
                net.subscribe(cob, self._on_rpdo)

    def _on_nmt(self, can_id: int, data: bytes, timestamp: float) -> None:
        cmd, node_id = data[0], data[1]
        if cmd == 0x01 and node_id in (0, self.hoist.node.id, self.crowd.node.id):
            # Start: take the PDO mapping and heartbeat monitoring the master configured.
            for d in self.drives.values():
                if node_id in (0, d.node.id):
                    try:
                        d.load_pdo_config()
                    except (ValueError, KeyError, SdoAbortedError) as exc:
                        log.error("%s drive: bad PDO configuration: %s", d.name, exc)
            self._subscribe_pdos()
        elif cmd in (0x81, 0x82):
            # Reset node / communication: back to the EDS defaults' behaviour (state machine kept).
            for d in self.drives.values():
                if node_id in (0, d.node.id):
                    d.node.nmt.state = "PRE-OPERATIONAL"

    def _on_heartbeat(self, can_id: int, data: bytes, timestamp: float) -> None:
        now = time.monotonic()
        producer = can_id - cia402.HEARTBEAT_COB_BASE
        for d in self.drives.values():
            if d.consumer_node == producer:
                d.last_master_heartbeat = now

    def _on_rpdo(self, can_id: int, data: bytes, timestamp: float) -> None:
        d = self._rpdo_owner.get(can_id)
        if d is not None and d.node.nmt.state == "OPERATIONAL":
            d.on_rpdo(can_id, data)

    def _on_sync(self, can_id: int, data: bytes, timestamp: float) -> None:
        try:
            self._sync()
        except Exception:  # the notifier would only log it; say which drive loop broke
            log.exception("emulated drives: SYNC handling failed")

    def _sync(self) -> None:
        with self._lock:
            now = time.monotonic()
            operational = [d for d in self.drives.values() if d.node.nmt.state == "OPERATIONAL"]
            for d in operational:
                d.sync()
                d.check_heartbeat(now)
            # Sample at the SYNC: the TPDOs carry the state after this SYNC's commands and the
            # actual values the last plant step left.
            for d in operational:
                for cob, payload in d.tpdo_frames():
                    self.network.send_message(cob, payload)
            self._step_plant()

    def _step_plant(self) -> None:
        signal = self.rig.signal
        h_mA, h_on = self.hoist.demand_mA(signal)
        c_mA, c_on = self.crowd.demand_mA(signal)
        try:
            self.plant.set_inputs(h_mA, c_mA, enable=h_on or c_on)
            out = self.plant.step()
        except Exception as exc:
            self.plant_error = f"{type(exc).__name__}: {exc}"
            for d in self.drives.values():
                d.trip(cia402.ERR_SOFTWARE, f"the plant failed to step: {self.plant_error}")
            return
        self.last_outputs = out
        envelope = int(out["status_word"]) & PLANT_GEOMETRY_FAULT
        for d in self.drives.values():
            d.speed_rpm = float(out[f"{d.name}_speed_rpm"])
            d.torque_Nm = float(out[f"{d.name}_torque_Nm"])
            d.sync_count += 1
            if envelope:
                d.trip(cia402.ERR_ENVELOPE, "the plant reports a geometry fault (dipper outside its envelope)")
            d.after_step()


class InProcessDrives:
    """The emulated hoist and crowd drives and their FMU plant in this process: what
    `canopen://virtual/hil0?emulate=1` brings up, so a CANopen bench can be rehearsed with `hil run`
    alone. The link starts it at open and stops it at close; it is not part of the link."""

    def __init__(self, rig: Rig, *, interface: str, channel: str, hoist_node: int = 1, crowd_node: int = 2,
                 bitrate: int | None = None, surface=None, start_yz_m=None, fmu_path=None,
                 step_s: float | None = None, boulders=None):
        self.rig = rig
        self.step_s = step_s or rig.plc.cycle_s  # one plant step per SYNC
        self._bus = dict(interface=interface, channel=channel, hoist_node=hoist_node, crowd_node=crowd_node,
                         bitrate=bitrate)
        self._plant_args = (surface, start_yz_m, fmu_path, boulders)
        self.plant = None
        self.drives: EmulatedDrives | None = None

    def start(self) -> None:
        from fmu.plant import ShovelPlant, ensure_fmu

        surface, start_yz_m, fmu_path, boulders = self._plant_args
        self.plant = ShovelPlant(fmu_path or ensure_fmu(), self.rig, surface=surface, start_yz_m=start_yz_m,
                                 step_s=self.step_s, boulders_yz=boulders)
        self.drives = EmulatedDrives(self.rig, self.plant, **self._bus)
        self.drives.start()

    def stop(self) -> None:
        """Stop the drives and close the plant. Safe to call twice, or after a failed start."""
        drives, self.drives = self.drives, None
        plant, self.plant = self.plant, None
        if drives is not None:
            drives.stop()
        if plant is not None:
            plant.close()
