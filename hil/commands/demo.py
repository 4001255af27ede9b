"""`hil demo [--out DIR] [--fast]`: the whole rig on one machine, as a bench run would go.

Embedded sample pile -> PTP plan -> an emulated PLC (a separate process serving Modbus TCP on
127.0.0.1, with the FMU plant behind its scan cycle) -> the runner streams the setpoints in real
time at the PLC cycle -> recording -> planned-versus-actual report. `--fast` runs the same plan
through the in-process `fmu:` link (the same PLC logic, lock-step) as fast as possible.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from hil.commands.run import _on_sigterm, add_live_option, live_view, print_session
from hil.scenario import load_scenario
from planner.errors import UserError


class DemoError(UserError, RuntimeError):
    """The demo's emulated PLC could not be started."""


def register(sub) -> None:
    p = sub.add_parser("demo", help="sample pile -> plan -> emulated PLC + FMU over Modbus TCP -> recording -> report")
    p.add_argument("--out", metavar="DIR", default="out/demo", help="output folder (default: out/demo)")
    p.add_argument("--fast", action="store_true", help="as fast as possible through the in-process fmu: link")
    p.add_argument("--rig", metavar="FILE", help="rig file (default: the embedded rig)")
    p.add_argument("--cloud", metavar="FILE", help="point cloud (default: the bundled sample pile)")
    p.add_argument("--method", choices=["ptp", "tvp", "ls"], default="ptp",
                   help="planner: ptp (the optimal six-degree point-to-point dig), tvp (trapezoidal velocity "
                        "profile) or ls (log spiral) baseline (default: %(default)s)")
    add_live_option(p)
    p.set_defaults(func=_demo)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_emulated_plc(out: Path, rig_path, surface, start_yz_m, port: int, timeout_s: float = 20.0,
                       fmu_path: Path | None = None, boulders=(), extra_args: tuple[str, ...] = ()):
    """Start `hil emulate-plc` as its own process (with `fmu_path` as its plant, if given, the
    scan's `boulders`, fmu.boulders, and `extra_args` on its command line); return the Popen once
    the port accepts."""
    from fmu.variables import scan_boulder_yzr

    surface_json = out / "surface.json"
    surface_json.write_text(json.dumps(surface.to_dict()) + "\n")
    cmd = [sys.executable, "-m", "hil", "emulate-plc", "--port", str(port), "--surface", str(surface_json),
           "--start-y", repr(float(start_yz_m[0])), "--start-z", repr(float(start_yz_m[1]))]
    if boulders:
        boulders_json = out / "boulders.json"
        boulders_json.write_text(json.dumps([dict(zip(("y_m", "z_m", "radius_m"), scan_boulder_yzr(b)))
                                             for b in boulders]) + "\n")
        cmd += ["--boulders", str(boulders_json)]
    if rig_path:
        cmd += ["--rig", str(rig_path)]
    if fmu_path:
        cmd += ["--fmu", str(fmu_path)]
    cmd += list(extra_args)
    log_path = out / "emulated_plc.log"
    log_file = log_path.open("w")
    try:
        proc = subprocess.Popen(cmd, stdout=log_file, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    except OSError as exc:
        log_file.close()
        raise DemoError(f"cannot start the emulated PLC ({cmd[0]}): {exc}") from None
    try:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if proc.poll() is not None:
                raise DemoError(f"the emulated PLC exited with status {proc.returncode}: "
                                f"{log_path.read_text().strip()[-800:]}")
            try:
                with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                    return proc, log_file
            except OSError:
                time.sleep(0.05)
        raise DemoError(f"the emulated PLC did not listen on 127.0.0.1:{port} within {timeout_s:g} s "
                        f"(log: {log_path})")
    except BaseException:
        # Not yet handed to the caller, so ours to stop: also on Ctrl-C or SIGTERM while it starts.
        stop_process(proc)
        log_file.close()
        raise


def stop_process(proc: subprocess.Popen, timeout_s: float = 5.0) -> None:
    """Stop our own child by its PID: SIGINT (clean shutdown), then SIGKILL if it hangs."""
    if proc.poll() is not None:
        return
    os.kill(proc.pid, signal.SIGINT)
    try:
        proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout_s)


def _demo(args) -> int:
    from hil.session import make_plan, run_session

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    scenario = load_scenario(None, rig_path=args.rig)
    if args.cloud:
        scenario = _with(scenario, clouds=(Path(args.cloud),))
    scenario = _with(scenario, method=args.method)
    print(f"planning a {args.method.upper()} dig on {args.cloud or 'the bundled sample pile'} ...", flush=True)
    planned = make_plan(scenario, out)
    plan, profile = planned.plan, planned.profile
    print(f"plan: J = {plan.J:.4f}, V = {plan.V_m3:.4f} m3 (fill {plan.fill_factor * 100:.1f} %), "
          f"t_f = {plan.t_f_s:.2f} s, E_per = {plan.E_per_kWh_m3:.4f} kWh/m3, {plan.evaluations} evaluations "
          f"in {plan.solve_time_s:.3f} s", flush=True)
    old = signal.signal(signal.SIGTERM, _on_sigterm)
    proc = log_file = None
    plant_fmu = None
    try:
        if args.fast:
            scenario = _with(scenario, link="fmu:", realtime=False)
        else:
            from fmu.build import ensure_fmu

            plant_fmu = ensure_fmu()  # the PLC's plant: recorded as the run's fmu_sha256
            port = free_port()
            proc, log_file = start_emulated_plc(out, args.rig, plan.surface, plan.start_yz_m, port,
                                                fmu_path=plant_fmu,
                                                boulders=planned.boulders if scenario.rig.plant.boulders_from_scan else ())
            scenario = _with(scenario, link=f"modbus-tcp://127.0.0.1:{port}", realtime=True)
            run_s = scenario.duration_s if scenario.duration_s > 0 else profile.duration_s + scenario.settle_s
            print(f"emulated PLC (pid {proc.pid}) serving Modbus TCP on 127.0.0.1:{port}; running "
                  f"{run_s:.2f} s in real time ({profile.duration_s:.2f} s dig + {run_s - profile.duration_s:.2f} s "
                  "settle) ...", flush=True)
        with live_view(args.live) as live:
            result = run_session(scenario, out, planned=planned, plant_fmu=plant_fmu, live=live)
    finally:
        if proc is not None:
            stop_process(proc)
        if log_file is not None:
            log_file.close()
        signal.signal(signal.SIGTERM, old)
    print_session(result)
    return result.exit_code


def _with(scenario, **changes):
    from dataclasses import replace

    return replace(scenario, **changes)
