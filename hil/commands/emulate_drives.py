"""`hil emulate-drives [--interface socketcan] [--channel can0] [--rig FILE] [--surface JSON]
[--plan PLAN_JSON] [--start-y Y --start-z Z]`: two emulated CiA 402 drives (hoist, crowd) on a
CAN bus, in front of the FMU plant, for a bench without drives.

The drives answer SDO and NMT, take their RPDOs and step the plant once per SYNC (docs/canopen.md).
Prints the bus and node ids and runs until SIGINT or SIGTERM, then leaves the bus and closes the
plant. python-can's `virtual` interface reaches only its own process: across processes use a real
interface (socketcan, a vcan device, pcan, ...), or run the drives inside the link with
`canopen://virtual/hil0?emulate=1`.
"""

from __future__ import annotations

import logging
import signal
import threading

from hil.commands.emulate_plc import EmulateArgsError, boulder_inputs, plan_inputs
from hil.rig import load_rig
from plc_interface.link import LinkLost

log = logging.getLogger(__name__)


def register(sub) -> None:
    p = sub.add_parser("emulate-drives", help="emulate the hoist and crowd CiA 402 drives on a CAN bus (FMU plant)")
    p.add_argument("--interface", default="socketcan", help="python-can interface (default socketcan)")
    p.add_argument("--channel", default="can0", help="python-can channel (default can0)")
    p.add_argument("--bitrate", type=int, help="bit/s (default: the interface's)")
    p.add_argument("--hoist-node", type=int, default=1, help="hoist drive node id (default 1)")
    p.add_argument("--crowd-node", type=int, default=2, help="crowd drive node id (default 2)")
    p.add_argument("--rig", metavar="FILE", help="rig file (default: the embedded rig)")
    p.add_argument("--surface", metavar="JSON", help="pile surface (Surface.to_dict JSON) the plant digs")
    p.add_argument("--plan", metavar="PLAN_JSON", help="take surface, start pose and the scan's boulders from a plan.json")
    p.add_argument("--boulders", metavar="JSON", help="the boulders the scan shows: a list of {y_m, z_m, radius_m} (fmu.boulders)")
    p.add_argument("--start-y", type=float, help="start pose of the teeth, y (m)")
    p.add_argument("--start-z", type=float, help="start pose of the teeth, z (m)")
    p.add_argument("--fmu", metavar="FMU", help="plant FMU (default: the project's, built if needed)")
    p.set_defaults(func=_run)


def _run(args) -> int:
    import can

    from fmu.plant import ShovelPlant, ensure_fmu
    from plc_interface.cia402_drive import EmulatedDrives

    for opt, node in (("--hoist-node", args.hoist_node), ("--crowd-node", args.crowd_node)):
        if not 1 <= node <= 127:
            raise EmulateArgsError(f"{opt} {node} is not a CANopen node id (1-127)")
    if args.hoist_node == args.crowd_node:
        raise EmulateArgsError(f"--hoist-node and --crowd-node must differ (both {args.hoist_node})")
    rig = load_rig(args.rig)
    surface, start = plan_inputs(args)
    boulders = boulder_inputs(args, rig)
    if args.interface == "virtual":
        log.warning("the virtual interface reaches only this process: no link elsewhere will see these drives")
    done = threading.Event()

    def on_signal(signum, _frame):
        done.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        with ShovelPlant(args.fmu or ensure_fmu(), rig, surface=surface, start_yz_m=start,
                         step_s=rig.plc.cycle_s, boulders_yz=boulders) as plant:
            drives = EmulatedDrives(rig, plant, channel=args.channel, interface=args.interface,
                                    hoist_node=args.hoist_node, crowd_node=args.crowd_node,
                                    bitrate=args.bitrate)
            try:
                drives.start()
            except (can.CanError, OSError, ValueError, ImportError) as exc:
                raise LinkLost(f"cannot open CAN interface {args.interface}/{args.channel}: {exc}") from exc
            try:
                print(f"emulated CiA 402 drives on {args.interface}/{args.channel}: hoist node "
                      f"{args.hoist_node}, crowd node {args.crowd_node}; one plant step of "
                      f"{rig.plc.cycle_s * 1e3:g} ms per SYNC; SIGINT/SIGTERM stops", flush=True)
                while not done.is_set():
                    done.wait(0.2)
            finally:
                drives.stop()
            print(f"emulated drives stopped after {drives.hoist.sync_count} SYNCs "
                  f"(hoist {drives.hoist.state.value}, crowd {drives.crowd.state.value})", flush=True)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    return 0
