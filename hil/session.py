"""One run from a scenario: plan (or load a setpoint table), open the link, record, compare.

This is what `hil run` and `hil demo` do; every file a run produces goes to one output folder:
plan.json, setpoints.csv, run.mcap and the report. The recording is finished whatever happens
(the recorder's context manager), and the comparison is made from the recording read back, so
a report always shows what was recorded, not what the runner believed.
"""

from __future__ import annotations

import datetime
import getpass
import hashlib
import logging
import platform
import socket
import subprocess
import time
from dataclasses import dataclass
from importlib import metadata as importlib_metadata
from pathlib import Path

import numpy as np

from hil.runner import FINISHED, Runner, RunResult
from hil.scenario import Scenario, ScenarioError
from planner.profile import ProfileError, SetpointProfile
from plc_interface.link import open_link

log = logging.getLogger(__name__)


@dataclass
class SessionResult:
    run: RunResult
    out_dir: Path
    recording: Path
    plan_json: Path | None
    report: dict
    passed: bool | None  # None when the run did not finish (no comparison)

    @property
    def exit_code(self) -> int:
        if self.run.outcome != FINISHED:
            return self.run.exit_code
        return 0 if self.passed else 1


def git_revision() -> str:
    try:
        root = Path(__file__).resolve().parents[1]
        out = subprocess.run(["git", "-C", str(root), "rev-parse", "--short=12", "HEAD"],
                             capture_output=True, text=True, timeout=5)
        rev = out.stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5).stdout.strip()
        return (rev + ("-dirty" if dirty else "")) if rev else "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def project_version() -> str:
    try:
        return importlib_metadata.version("shovel-hil")
    except importlib_metadata.PackageNotFoundError:
        return "unknown"


def sha256_file(path: Path | None) -> str:
    if path is None or not Path(path).exists():
        return ""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


@dataclass
class Planned:
    """What a run streams: the profile, and the plan it came from (or its plan.json) so that a
    simulated plant digs the same pile from the same start pose."""

    profile: SetpointProfile
    plan: object | None = None  # planner.plan.Plan when planned in this process
    plan_json: Path | None = None
    surface: object | None = None  # planner.surface.Surface
    start_yz_m: tuple[float, float] | None = None
    boulders: tuple = ()  # the boulders the scan shows (fmu.boulders.ScanBoulder or plan.json dicts)

    @property
    def method(self) -> str:
        return self.profile.meta.get("method", "") if self.plan is None else self.plan.method


def _plan_json_context(path: Path):
    """Surface and start pose from a plan.json written by `hil plan` (either shape)."""
    return _plan_file(path)[:2]


def _plan_file(path: Path):
    """Surface, start pose and the scan's boulders from a plan.json (either shape)."""
    from planner.plan_json import PlanFileError, read_plan_json

    try:
        pf = read_plan_json(path)
    except PlanFileError as exc:
        raise ScenarioError(str(exc)) from None
    return pf.surface, pf.start_yz_m, pf.boulders


def scan_document(cloud, dig_warnings, rig) -> dict:
    """plan.json's `scan` entry: the prepared scans (planner.scans), the dig's warnings and the
    boulders the scan shows in the dig plane (fmu.boulders; [] when `[plant] boulders_from_scan`
    is off), which a simulated machine plant adds to its own."""
    from fmu.boulders import boulders_from_scan

    return {**cloud.to_dict(), "dig_warnings": dig_warnings,
            "boulders": [b.to_dict() for b in boulders_from_scan(cloud.points, rig)]}


def make_plan(scenario: Scenario, out_dir: Path) -> Planned:
    """Plan the dig of the scenario, or load its setpoint table (with the plan.json beside it,
    when there is one). Nothing is written when planning fails."""
    if scenario.setpoints is not None:
        profile = SetpointProfile.read_csv(scenario.setpoints)
        pj = scenario.setpoints.with_name("plan.json")
        if pj.exists():
            surface, start, boulders = _plan_file(pj)
            return Planned(profile, None, pj, surface, start, boulders)
        log.warning("%s: no plan.json beside it; a simulated plant digs no pile", scenario.setpoints)
        return Planned(profile)
    from planner.plan import plan_dig
    from planner.plan_json import write_plan_json
    from planner.scans import check_dig, prepare_files

    t0 = time.perf_counter()
    cloud = prepare_files(scenario.clouds, scenario.rig)  # placed, merged, cleaned; errors name the file
    plan = plan_dig(cloud.points, scenario.rig, method=scenario.method, source=cloud.source)
    ty = plan.series["teeth_y_m"]
    dig_warnings = check_dig(cloud, plan.start.y_m, (float(ty.min()), float(ty.max())), scenario.rig)
    for w in (*cloud.warnings, *dig_warnings):
        log.warning("%s", w)
    log.info("planned %s dig in %.3f s", scenario.method, time.perf_counter() - t0)
    out_dir.mkdir(parents=True, exist_ok=True)
    scan = scan_document(cloud, dig_warnings, scenario.rig)
    plan_json = write_plan_json(out_dir / "plan.json", [plan], scan=scan)
    plan.profile.write_csv(out_dir / "setpoints.csv")
    return Planned(plan.profile, plan, plan_json, plan.surface, tuple(plan.start_yz_m), tuple(scan["boulders"]))


def plant_label(link_url: str, plant_set: str) -> str:
    """What the recording says about the plant behind `link_url`."""
    if link_url.startswith("fmu"):
        return f"ShovelDrive FMU, {plant_set} plant set (in process)"
    return f"behind {link_url}: the ShovelDrive FMU's {plant_set} plant set if it is an emulated PLC or drives with this rig"


def plant_boulders_record(link, scan_boulders, plant_fmu, rig, planned: Planned) -> dict[str, str]:
    """The `plant_boulders` metadata record: which boulders the plant had (centre, radius,
    source "seeded" or "scan"). An in-process plant (fmu:, CANopen emulation) says so itself;
    behind an emulated PLC the caller names its FMU (`plant_fmu`, the demo) and the same plant is
    made once here to ask it; otherwise only what was sent is known: the scan's boulders."""
    from logs.boulders import boulders_metadata

    plant = getattr(link, "plant", None) or getattr(getattr(link, "emulation", None), "plant", None)
    if plant is not None and hasattr(plant, "boulders"):
        return boulders_metadata(plant.boulders(), "the plant (in process)")
    if plant_fmu is not None and planned.surface is not None:
        from fmu.plant import PlantError, ShovelPlant

        try:
            with ShovelPlant(plant_fmu, rig, surface=planned.surface, start_yz_m=planned.start_yz_m,
                             boulders_yz=list(scan_boulders)) as p:
                return boulders_metadata(p.boulders(), "the plant behind the link (same rig and FMU, asked before the run)")
        except PlantError as exc:  # the run does not depend on it: record what was sent
            log.warning("could not ask the plant for its boulders: %s", exc)
    from fmu.variables import scan_boulder_yzr

    sent = []
    for b in scan_boulders:
        y, z, r = scan_boulder_yzr(b)
        sent.append({"y_m": y, "z_m": z, "radius_m": r or rig.plant.boulder_radius_m, "source": "scan",
                     **({"height_m": b["height_m"]} if isinstance(b, dict) and "height_m" in b else {})})
    return boulders_metadata(sent, "the scan only (the plant behind the link adds its own seeded ones)")


def run_metadata(scenario: Scenario, link_url: str, planned: Planned, fmu_path: Path | None) -> dict[str, str]:
    plan = planned.plan
    return {
        "project": "shovel-hil",
        "project_version": project_version(),
        "git_revision": git_revision(),
        "scenario": scenario.name,
        "scenario_source": scenario.source,
        "scenario_sha256": hashlib.sha256(scenario.text.encode()).hexdigest(),
        "rig_source": scenario.rig.source,
        "rig_sha256": scenario.rig.sha256,
        "fmu_sha256": sha256_file(fmu_path),
        "link": link_url,
        # which plant ran: the FMU's plant set ("machine" or "ideal") when the far end simulates
        # it (fmu:, or an emulated PLC/drives started with this rig); a real machine has its own
        "plant_set": scenario.rig.plant_set,
        "plant": plant_label(link_url, scenario.rig.plant_set),
        "planner": planned.method or scenario.method,
        "setpoints_source": str(scenario.setpoints) if scenario.setpoints else "planned in this run",
        "cycle_s": repr(scenario.cycle_s),
        "realtime": str(scenario.realtime).lower(),
        "host": socket.gethostname(),
        "user": getpass.getuser(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "started_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        **({"plan_J": repr(plan.J), "plan_V_m3": repr(plan.V_m3), "plan_fill_factor": repr(plan.fill_factor),
            "plan_t_f_s": repr(plan.t_f_s), "plan_E_per_kWh_m3": repr(plan.E_per_kWh_m3)} if plan is not None else {}),
    }


def check_profile(profile: SetpointProfile, rig, source: str) -> None:
    """Refuse a setpoint table the link would refuse row by row, before anything moves.

    Without this a row outside the PLC's range is refused by the link in its cycle: the old
    setpoint stays, the heartbeat is not sent, and three such rows end the run as "link lost".
    Rows are numbered as in the file (row 1 = the first after the header)."""
    lo, hi, why = 0.0, rig.plc.setpoint_max_mA, "plc.setpoint_max_mA"
    if rig.signal.range == "4-20mA":  # outside the NE43 fault band the PLC trips on a wire break/short
        lo, hi = rig.signal.ne43_fault_mA[0], min(hi, rig.signal.ne43_fault_mA[1])
        why = "signal.ne43_fault_mA with 4-20 mA"
    for col in ("hoist_setpoint_mA", "crowd_setpoint_mA"):
        v = profile[col]
        bad = np.flatnonzero(~np.isfinite(v) | (v < lo) | (v > hi))
        if bad.size:
            i = int(bad[0])
            raise ProfileError(f"{source}: row {i + 1} (t = {float(profile.time_s[i]):g} s): column {col}: "
                               f"{float(v[i])!r} mA is outside {lo:g}..{hi:g} mA ({why})"
                               + (f"; {bad.size} rows in all" if bad.size > 1 else "") + "; nothing was sent")


def run_session(scenario: Scenario, out_dir: str | Path, *, link_kwargs: dict | None = None,
                progress: bool = True, planned: Planned | None = None,
                plant_fmu: Path | None = None, live=None, plotly_js: str = "directory", faults=None,
                report: bool = True) -> SessionResult:
    """Run `scenario` and write everything to `out_dir`; `planned` skips planning. `plant_fmu`:
    the FMU behind the link when the caller knows it (the demo's emulated PLC runs it), recorded
    as `fmu_sha256`; an `fmu:` link records the FMU it loads. `live`: a `logs.live.LiveView`
    that streams every recorded message to Foxglove as the run goes. `plotly_js`: where the
    interactive report finds plotly (a campaign shares one copy among its cases). `faults` (a
    hil.faults.Injector) injects faults on the run's timeline; report=False skips the report files
    (figures, HTML), as a fault suite does for each of its runs."""
    from logs.compare import compare_run
    from logs.reader import read_recording
    from logs.recorder import Recorder, profile_csv
    from logs.report import REPORT_FIELDS, write_report

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if planned is None:
        planned = make_plan(scenario, out)
    profile, plan_json = planned.profile, planned.plan_json
    rig = scenario.rig
    check_profile(profile, rig, str(scenario.setpoints) if scenario.setpoints else "planned setpoints")
    kwargs = dict(link_kwargs or {})
    if planned.surface is not None:
        kwargs.setdefault("surface", planned.surface)
    if planned.start_yz_m is not None:
        kwargs.setdefault("start_yz_m", planned.start_yz_m)
    scan_boulders = tuple(planned.boulders) if rig.plant.boulders_from_scan else ()
    if scan_boulders:
        kwargs.setdefault("boulders", scan_boulders)
    kwargs.setdefault("cycle_s", scenario.cycle_s)  # an in-process plant steps at the runner's cycle
    fmu_path = plant_fmu
    if scenario.link.startswith("fmu"):
        from fmu.plant import ensure_fmu

        named = scenario.link.split(":", 1)[1].removeprefix("//")  # fmu:PATH runs that FMU
        fmu_path = Path(named) if named else ensure_fmu()
    link = open_link(scenario.link, rig, **kwargs)
    # A plant behind the link is asked before the link opens: once it is open, the far end's
    # watchdog counts, and making a plant to ask takes a few hundred ms.
    in_process = hasattr(link, "plant") or getattr(link, "emulation", None) is not None
    boulders_record = None if in_process else plant_boulders_record(link, kwargs.get("boulders", ()), plant_fmu, rig, planned)
    recording = out / "run.mcap"
    meta = run_metadata(scenario, scenario.link, planned, fmu_path)
    with Recorder(recording, meta, live=live) as rec:
        rec.attach("rig.toml", rig.to_toml().encode(), "application/toml")
        rec.attach("scenario.toml", scenario.text.encode(), "application/toml")
        if plan_json is not None:
            rec.attach("plan.json", plan_json.read_bytes(), "application/json")
        # Attached now, not with the /plan messages: those are written between the enable and
        # cycle 0, where every millisecond counts against the PLC watchdog.
        rec.attach("setpoints.csv", profile_csv(profile), "text/csv")
        try:
            # Inside the try: a link interrupted half-way through its open is closed as well.
            try:
                link.open()
            except Exception as exc:
                rec.event(time.time_ns(), "link_open_failed", f"{scenario.link}: {exc}", level="error", t_s=0.0)
                raise
            for notice in link.notices:  # said once, at open (a PLC without the extra inputs...)
                rec.event(time.time_ns(), "link_notice", notice, level="warning", t_s=0.0)
            if boulders_record is None:  # an in-process plant exists now
                boulders_record = plant_boulders_record(link, kwargs.get("boulders", ()), plant_fmu, rig, planned)
            rec.add_metadata("plant_boulders", boulders_record)
            runner = Runner(link, profile, cycle_s=scenario.cycle_s, realtime=scenario.realtime,
                            settle_s=scenario.settle_s, duration_s=scenario.duration_s, recorder=rec,
                            watchdog_s=rig.plc.watchdog_s, zero_mA=rig.signal.zero_mA, progress=progress,
                            supervision=rig.supervision, plc_cycle_s=rig.plc.cycle_s, faults=faults,
                            # /plan on the run clock: its t = 0 is the log time of cycle 0.
                            on_run_start=lambda wall0_ns: rec.plan(profile, wall0_ns, attach=False))
            result = runner.run()
        finally:
            link.close()
    # Read as `hil report` reads (columns spilled to disk): a long run reports in bounded memory,
    # and the verdict is the one `hil report` gives for the same file.
    with read_recording(recording, fields=REPORT_FIELDS, spill=True) as recorded:
        comparison = compare_run(recorded, scenario.limits)
        report: dict = dict(write_report(recorded, comparison, out, plotly_js=plotly_js)) if report else {}
    report["comparison"] = comparison
    passed = comparison.passed if result.outcome == FINISHED else None
    return SessionResult(result, out, recording, plan_json, report, passed)
