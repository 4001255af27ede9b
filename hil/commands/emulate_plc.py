"""`hil emulate-plc [--port 5020] [--rig FILE] [--rtu /dev/ttyX] [--surface surface.json]
[--start-y Y --start-z Z] [--host ADDR --allow NET ...]`: serve the register map on 127.0.0.1 in
front of the FMU plant.
`hil emulate-plc --opcua [--port 4840] [--security None,SignAndEncrypt] [--trust-dir DIR] [--user NAME]`
serves the rig's [opcua] node map over OPC UA instead (the same PLC logic; docs/opcua.md).

Another --host needs --allow (the client addresses or networks that may connect) and prints a
warning: Modbus has no authentication (docs/security.md). One client controls at a time unless
--shared-control; --max-connections and --idle-timeout bound what clients can hold open.

Prints the address it serves and runs until SIGINT or SIGTERM, then stops cleanly (plant
closed, port released). The plan's surface and start pose come from `--surface`/`--start-y/-z`
or `--plan DIR/plan.json`; without them the plant uses the sample pile's defaults. The boulders
the scan shows (fmu.boulders) come from `--boulders FILE.json` or the plan.json.
"""

from __future__ import annotations

import gc
import json
import signal
import sys
import threading
from pathlib import Path

from hil.rig import load_rig
from planner.errors import UserError


class EmulateArgsError(UserError, ValueError):
    """Bad options of `hil emulate-plc` (surface or plan file unreadable, pose incomplete)."""


def register(sub) -> None:
    p = sub.add_parser("emulate-plc", help="serve the register map over Modbus TCP (and RTU) in front of the FMU plant")
    p.add_argument("--port", type=int, help="TCP port on 127.0.0.1 (default 5020, with --opcua 4840; 0 = a free port)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1; any other needs --allow)")
    p.add_argument("--allow", metavar="NET", action="append", default=None,
                   help="client address or network allowed to connect, e.g. 10.0.3.7 or 10.0.3.0/24 "
                        "(repeatable; default: anyone who reaches a loopback port)")
    p.add_argument("--max-connections", type=int, default=4, help="clients connected at once (default 4)")
    p.add_argument("--idle-timeout", type=float, default=60.0, metavar="S",
                   help="close a connection silent for S seconds (default 60)")
    p.add_argument("--shared-control", action="store_true",
                   help="let every client write (default: the first writer controls, others read only)")
    p.add_argument("--rig", metavar="FILE", help="rig file (default: the embedded rig)")
    p.add_argument("--rtu", metavar="TTY", help="also serve Modbus RTU on this serial port or pty")
    p.add_argument("--baud", type=int, default=19200, help="RTU baud rate (default 19200)")
    p.add_argument("--parity", default="N", choices=["N", "E", "O"], help="RTU parity (default N)")
    p.add_argument("--surface", metavar="JSON", help="pile surface (Surface.to_dict JSON) the plant digs")
    p.add_argument("--plan", metavar="PLAN_JSON", help="take surface, start pose and the scan's boulders from a plan.json")
    p.add_argument("--boulders", metavar="JSON", help="the boulders the scan shows: a list of {y_m, z_m, radius_m} "
                   "(fmu.boulders), added to the machine plant's seeded ones (with rig plant.boulders_from_scan)")
    p.add_argument("--start-y", type=float, help="start pose of the teeth, y (m)")
    p.add_argument("--start-z", type=float, help="start pose of the teeth, z (m)")
    p.add_argument("--fmu", metavar="FMU", help="plant FMU (default: the project's, built if needed)")
    p.add_argument("--cycle-ms", type=float, help="scan cycle in ms (default: the rig's plc.cycle_s)")
    p.add_argument("--opcua", action="store_true", help="serve the [opcua] node map over OPC UA instead of Modbus")
    p.add_argument("--security", default="None", metavar="MODES",
                   help="OPC UA endpoints offered, comma-separated: None, Sign, SignAndEncrypt (default None)")
    p.add_argument("--cert-dir", metavar="DIR", help="OPC UA: where the server certificate is kept (made on first use)")
    p.add_argument("--trust-dir", metavar="DIR", help="OPC UA: accept only the client certificates in DIR "
                   "(default: any)")
    p.add_argument("--user", metavar="NAME", help="OPC UA: refuse anonymous sessions; this user's password is "
                   "read from $HIL_OPCUA_PASSWORD (opcua.password_env)")
    p.set_defaults(func=_run)


def _read_json(path: str, what: str) -> dict:
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise EmulateArgsError(f"{what} {path}: not found") from None
    except (OSError, ValueError, RecursionError) as exc:
        raise EmulateArgsError(f"{what} {path}: cannot read: {exc or 'nested too deeply'}") from None


def plan_inputs(args):
    """(surface, start_yz_m) from the options; either may be None (the plant's default)."""
    from planner.plan_json import PlanFileError, read_plan_json
    from planner.surface import Surface

    surface, start = None, None
    if args.plan:
        try:
            pf = read_plan_json(args.plan)  # either shape `hil plan` writes (one plan or --method all)
        except PlanFileError as exc:
            raise EmulateArgsError(f"plan {exc}") from None
        surface, start = pf.surface, pf.start_yz_m
    if args.surface:
        try:
            surface = Surface.from_dict(_read_json(args.surface, "surface"))
        except (KeyError, TypeError, ValueError) as exc:
            raise EmulateArgsError(f"surface {args.surface}: not a Surface.to_dict JSON ({exc})") from None
    if (args.start_y is None) != (args.start_z is None):
        raise EmulateArgsError("give both --start-y and --start-z, or neither")
    if args.start_y is not None:
        start = (args.start_y, args.start_z)
    return surface, start


def boulder_inputs(args, rig) -> list[dict]:
    """The scan's boulders for the plant: `--boulders` JSON, else the plan.json's `scan.boulders`;
    none when the rig's `[plant] boulders_from_scan` is off."""
    from planner.plan_json import PlanFileError, read_plan_json

    if not rig.plant.boulders_from_scan:
        return []
    if getattr(args, "boulders", None):
        rows = _read_json(args.boulders, "boulders")
        if not isinstance(rows, list) or not all(
                isinstance(b, dict) and all(isinstance(b.get(k), (int, float)) for k in ("y_m", "z_m")) for b in rows):
            raise EmulateArgsError(f"boulders {args.boulders}: not a list of objects with numbers y_m and z_m")
        return rows
    if args.plan:
        try:
            return list(read_plan_json(args.plan).boulders)
        except PlanFileError as exc:
            raise EmulateArgsError(f"plan {exc}") from None
    return []


def _opcua_plc(args, rig, factory, cycle_s, fault_mask):
    import os

    from plc_interface.emulated_opcua import EmulatedOpcUaPLC
    from plc_interface.emulated_plc import is_loopback

    if args.rtu:
        raise EmulateArgsError("--rtu is Modbus RTU: it does not go with --opcua")
    if args.allow or args.shared_control:
        raise EmulateArgsError("--allow and --shared-control are Modbus options; OPC UA uses --user and --security")
    users = None
    if args.user:
        password = os.environ.get(rig.opcua.password_env)
        if not password:
            raise EmulateArgsError(f"--user {args.user}: put the password in ${rig.opcua.password_env}")
        users = {args.user: password}
    security = [m.strip() for m in args.security.split(",") if m.strip()]
    if not is_loopback(args.host) and (users is None or "None" in security):
        print(f"WARNING: serving OPC UA on {args.host} with {'no login' if users is None else 'an unencrypted endpoint'}: "
              "anyone who reaches it can move the plant; give --user and --security SignAndEncrypt "
              "(docs/opcua.md, docs/security.md).", file=sys.stderr, flush=True)
    return EmulatedOpcUaPLC(rig, factory, host=args.host, port=4840 if args.port is None else args.port,
                            cycle_s=cycle_s, plant_fault_mask=fault_mask, security=security,
                            cert_dir=args.cert_dir, trust_dir=args.trust_dir, users=users)


def _run(args) -> int:
    from plc_interface.emulated_plc import EmulatedPLC, is_loopback
    from plc_interface.fmu_link import fmu_fault_mask, fmu_plant_factory

    rig = load_rig(args.rig)
    surface, start = plan_inputs(args)
    boulders = boulder_inputs(args, rig)
    cycle_s = args.cycle_ms / 1000.0 if args.cycle_ms else None
    # one plant step per scan
    factory = fmu_plant_factory(rig, args.fmu, surface, start, step_s=cycle_s, boulders=boulders)
    if args.opcua:
        plc = _opcua_plc(args, rig, factory, cycle_s, fmu_fault_mask())
    else:
        plc = EmulatedPLC(rig, factory, host=args.host, port=5020 if args.port is None else args.port,
                          rtu_port=args.rtu, rtu_baudrate=args.baud, rtu_parity=args.parity, cycle_s=cycle_s,
                          plant_fault_mask=fmu_fault_mask(), allow=args.allow,
                          max_connections=args.max_connections, idle_timeout_s=args.idle_timeout,
                          shared_control=args.shared_control)
    if not args.opcua and not is_loopback(args.host):
        print(f"WARNING: serving an unauthenticated Modbus server on {args.host}; clients allowed: "
              f"{', '.join(map(str, plc.allow))}. Anyone who can reach it from those addresses can "
              "move the plant: keep the bench on its own network segment (docs/security.md).",
              file=sys.stderr, flush=True)
    done = threading.Event()

    def on_signal(signum, _frame):
        done.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        plc.start()
        # This process is the PLC: its long-lived objects (asyncua's address space is ~10^5 of
        # them) are frozen out of the garbage collector, whose full passes over them stalled the
        # OPC UA server for 0.5 s on a loaded machine.
        gc.collect()
        gc.freeze()
        rtu = f" and Modbus RTU on {args.rtu} ({args.baud} {args.parity}81)" if args.rtu else ""
        if args.opcua:
            login = f", login as {args.user}" if args.user else ", anonymous"
            rtu = f" (endpoint {plc.endpoint}, security {'/'.join(plc.security)}{login})"
        print(f"emulated PLC serving {plc.url}{rtu}; scan {plc.cycle_s * 1e3:g} ms, "
              f"watchdog {rig.plc.watchdog_s * 1e3:g} ms; {len(boulders)} boulder(s) from the scan; "
              "SIGINT/SIGTERM stops", flush=True)
        while not done.is_set():
            if not plc.running:
                print("emulated PLC stopped on an error (see the log)", file=sys.stderr)
                return 1
            done.wait(0.2)
    finally:
        plc.stop()
        for s, h in old.items():
            signal.signal(s, h)
    print(f"emulated PLC stopped after {plc.scans} scans ({plc.overruns} overruns)", flush=True)
    return 0
