"""Campaigns: piles × planners × plant parameters × seeds × rig fragments × faults as one command, on Dask.

    hil campaign CAMPAIGN.toml --out DIR [--scheduler tcp://host:8786] [--workers N]

A campaign file names the axes; the cases are their product (plus any explicit `[[case]]`):

    [campaign]
    name = "site acceptance, bench 2"
    clouds = ["scans/*.ply", "extra/pile7.las"]   # files or globs, relative to this file; "sample" = the bundled pile
    methods = ["ptp", "tvp", "ls"]
    seeds = [1, 2, 3]                             # material and noise seeds of the plant
    link = "fmu:"

    rigs = ["base", "rigs/*.toml"]                # rig fragments over the campaign's rig: one more axis
    faults = ["none", "builtin"]                  # fault suites: each fault of each suite is one case value

    [[vary]]                                      # a rig key over a list of values
    key = "material.K1_Pa"
    values = [30000.0, 40000.0, 60000.0]

One case = plan + closed-loop run + recording + comparison, exactly what `hil run` does, in its
own folder `DIR/cases/KEY/` (rig.toml and scenario.toml written there first, so any case can be
rerun by hand with `hil run DIR/cases/KEY/scenario.toml`). KEY is a hash of the case's inputs:
the cloud's content, the effective rig (seeds and varied keys applied), the method, the link and
limits, the project version and the FMU's source digest. A case that finished (PASS, FAIL or no
feasible plan) leaves `result.json` there; rerunning the campaign skips those and reruns the
ones that errored or never ran.

Scheduling is Dask's: by default a `dask.distributed.LocalCluster` with one process worker per
core (`--workers N`), or a running cluster (`--scheduler ADDRESS`), unchanged. The FMU is built
once by the caller and handed to each worker once (a worker plugin writes it to the worker's
temporary folder). Each worker runs its cases in one child process of its own, kept between
cases (the libraries are imported once): a case that segfaults the plant or hangs past
`timeout_s` kills only that child; the case is recorded as an error and the next one gets a new
child. Results come back to the caller as the cases finish, which writes each `result.json`; at
the end (also after Ctrl-C, for the cases done so far) `results.parquet`, `summary.html` and
`junit.xml` are written from every finished case of the campaign.
"""

from __future__ import annotations

import dataclasses
import glob
import hashlib
import itertools
import json
import logging
import math
import multiprocessing
import os
import sys
import time
import tomllib
import traceback
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, ValidationError

from hil.rig import Rig, RigError, _format_errors, dump_toml, load_rig, parse_rig
from planner.errors import UserError
from planner.params import Section

log = logging.getLogger(__name__)

METHODS = ("ptp", "tvp", "ls")
SAMPLE = "sample"  # the bundled sample pile, as a cloud entry
BASE_RIG = "base"  # the campaign's own rig, as a `rigs` entry
NO_FAULT = "none"  # a run without faults, as a `faults` entry
BUILTIN_SUITE = "builtin"  # the built-in fault suite (hil/fault_suite.toml), as a `faults` entry
EMULATED = "emulated-plc"  # the link: an emulated PLC per case with the FMU behind it (hil.faults.EMULATED)
# Rig keys a case's seed goes to (those the rig has): the material field and the sensor noise.
SEED_KEYS = ("material.resistance_field_seed", "fmu.noise_seed")


class CampaignError(UserError, ValueError):
    """A campaign file that cannot be used (the message names the file and the key)."""


# -- the campaign file ---------------------------------------------------------------------------
class GenerateBody(Section):
    seeds: tuple[int, ...] = Field(min_length=1)
    overrides: dict[str, float | int | bool] = {}
    suffix: Literal["ply", "npy", "xyz", "las", "pcd"] = "ply"


class CampaignBody(Section):
    name: str = "campaign"
    clouds: tuple[str, ...] = ()
    generate: GenerateBody | None = None
    methods: tuple[Literal["ptp", "tvp", "ls"], ...] = Field(default=("ptp",), min_length=1)
    seeds: tuple[int, ...] = Field(default=(1,), min_length=1)
    link: str = "fmu:"
    rig: str = ""
    rigs: tuple[str, ...] = ()  # rig fragments (files, globs, "base"), each over `rig`: an axis
    faults: tuple[str, ...] = ()  # fault suites (files, globs, "builtin", "none"): each fault is a value of an axis
    settle_s: float = Field(default=1.0, ge=0.0, le=60.0)
    timeout_s: float = Field(default=300.0, gt=0.0, le=86400.0)
    infeasible: Literal["fail", "skip"] = "fail"


class VaryBody(Section):
    key: str
    values: tuple[float | int | bool | str, ...] = Field(min_length=1)


class CaseBody(Section):
    cloud: str = SAMPLE
    method: Literal["ptp", "tvp", "ls"] = "ptp"
    seed: int = 1
    set: dict[str, float | int | bool | str] = {}
    rig: str = ""  # a rig fragment over the campaign's rig
    timeout_s: float | None = Field(default=None, gt=0.0, le=86400.0)  # this case's own (default: the campaign's)


class CampaignFile(Section):
    campaign: CampaignBody
    vary: tuple[VaryBody, ...] = ()
    case: tuple[CaseBody, ...] = ()
    limits: dict[str, float] = {}


@dataclasses.dataclass(frozen=True)
class Case:
    """One case: what it runs and where its folder is."""

    key: str
    cloud: str  # "" for the bundled sample pile, else an absolute path
    cloud_label: str
    cloud_sha256: str
    method: str
    seed: int
    params: dict[str, Any]  # the varied rig keys of this case
    rig_overrides: dict[str, Any]  # params + seed keys, applied over the base rig
    timeout_s: float | None = None  # None: the campaign's
    rig_label: str = ""  # the rig fragment's name ("" = the campaign's rig)
    fault_label: str = ""  # "SUITE: FAULT" ("" = no fault)
    fault: dict | None = None  # the fault's table, as its suite has it

    @property
    def label(self) -> str:
        extra = "".join(f" {k.rsplit('.', 1)[-1]}={v}" for k, v in self.params.items())
        rig = f" rig={self.rig_label}" if self.rig_label else ""
        fault = f" fault={self.fault_label}" if self.fault_label else ""
        return f"{self.cloud_label} {self.method} seed {self.seed}{extra}{rig}{fault}"


@dataclasses.dataclass(frozen=True)
class Campaign:
    name: str
    source: str
    base_dir: Path
    rig: Rig
    cases: list[Case]
    link: str
    settle_s: float
    timeout_s: float
    infeasible: str
    limits: dict[str, float]
    vary_keys: list[str]
    rigs: dict[str, Rig] = dataclasses.field(default_factory=dict)  # fragment name -> the rig it makes

    def rig_of(self, case: Case) -> Rig:
        return self.rigs[case.rig_label] if case.rig_label else self.rig


def _set_key(data: dict, dotted: str, value, label: str) -> None:
    parts = dotted.split(".")
    d = data
    for p in parts[:-1]:
        if not isinstance(d.get(p), dict):
            raise CampaignError(f"{label}: {dotted}: no such rig key")
        d = d[p]
    if parts[-1] not in d or isinstance(d[parts[-1]], dict):
        raise CampaignError(f"{label}: {dotted}: no such rig key")
    d[parts[-1]] = value


def apply_overrides(rig: Rig, overrides: dict[str, Any], label: str) -> Rig:
    """`rig` with dotted keys (`material.K1_Pa`) set; a value the rig refuses is a CampaignError
    naming the key, as `hil rig check` would."""
    data = rig.toml_dict()
    for k, v in overrides.items():
        _set_key(data, k, v, label)
    try:
        return parse_rig(dump_toml(data), label, merge_default=False)
    except RigError as exc:
        raise CampaignError(str(exc)) from None


def check_override(rig: Rig, dotted: str, value, label: str) -> None:
    """Validate one dotted key's value against the rig section that holds it."""
    parts = dotted.split(".")
    obj: Any = rig
    for part in parts[:-1]:
        obj = getattr(obj, part, None)
        if not hasattr(obj, "model_dump"):
            raise CampaignError(f"{label}: {dotted}: no such rig key")
    if parts[-1] not in type(obj).model_fields:
        raise CampaignError(f"{label}: {dotted}: no such rig key")
    try:
        type(obj).model_validate({**obj.model_dump(), parts[-1]: value})
    except ValidationError as exc:
        raise CampaignError(_format_errors(f"{label}: {'.'.join(parts[:-1])}", exc)) from None


def _sha256_file(path: Path, cache: dict[str, str]) -> str:
    key = str(path)
    if key not in cache:
        h = hashlib.sha256()
        with path.open("rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
        cache[key] = h.hexdigest()
    return cache[key]


def _version_stamp() -> str:
    from fmu.build import source_digest
    from hil.session import project_version

    return f"{project_version()}+fmu.{source_digest()[:16]}"


def _generated_clouds(body: GenerateBody, out_dir: Path) -> list[Path]:
    """Piles from the project's pile generator (planner.pile_gen), written once into
    out_dir/piles (reused when they are there)."""
    try:
        from planner import pile_gen
    except ImportError:
        raise CampaignError("campaign.generate: this version of the rig has no pile generator (planner.pile_gen)") from None
    piles = out_dir / "piles"
    piles.mkdir(parents=True, exist_ok=True)
    paths = []
    for seed in body.seeds:
        p = piles / f"pile-{seed}.{body.suffix}"
        if not p.exists():
            tmp = p.with_name(f".{p.stem}.partial{p.suffix}")  # the writer picks the format by suffix
            pile_gen.write_scan(pile_gen.generate_scan(pile_gen.pile_spec(seed, **body.overrides)), tmp)
            tmp.replace(p)
        paths.append(p)
    return paths


def _files(entries, base: Path, label: str, key: str, specials: tuple[str, ...]) -> list[tuple[str, str]]:
    """(path or special, name) for each entry of a list of files or globs relative to `base`."""
    out = []
    for entry in entries:
        if entry in specials:
            out.append((entry, entry))
            continue
        pattern = entry if Path(entry).is_absolute() else str(base / entry)
        hits = sorted(glob.glob(pattern)) if glob.has_magic(entry) else ([pattern] if Path(pattern).exists() else [])
        if not hits:
            raise CampaignError(f"{label}: campaign.{key}: {entry!r} matches no file (relative to {base})")
        out += [(str(Path(h).resolve()), Path(h).stem) for h in hits]
    return out


def _fragment_rig(base_rig: Rig, path: str, where: str) -> Rig:
    """`base_rig` with the rig fragment at `path` over it (keys it does not set stay the base's)."""
    from hil.rig import _merge, read_toml

    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise CampaignError(f"{where}: cannot read the rig fragment: {exc}") from None
    try:
        data = _merge(base_rig.toml_dict(), read_toml(text, path), "", path)
        return parse_rig(dump_toml(data), path, merge_default=False)
    except RigError as exc:
        raise CampaignError(f"{where}: {exc}") from None


# Which links can carry which fault kinds (bus faults need the Modbus proxy in front of a PLC,
# a PLC stop another Modbus client, plant faults the plant in the case's process; signal faults
# and a lost heartbeat are the runner's and go anywhere).
def _fault_fits_link(kind: str, link: str) -> str:
    from hil.faults import BUS_KINDS, PLANT_KINDS

    if kind in BUS_KINDS and not (link == EMULATED or link.startswith("modbus-tcp://")):
        return f"a bus fault needs a Modbus TCP PLC (link = \"{EMULATED}\" or modbus-tcp://...)"
    if kind == "plc_stop" and not (link == EMULATED or link.startswith("modbus-tcp://")):
        return f"plc_stop needs a Modbus TCP PLC: another client writes its control word (link = \"{EMULATED}\")"
    if kind in PLANT_KINDS and not (link == EMULATED or link.startswith("fmu")):
        return f"a plant fault needs the plant in the case's process (link = \"{EMULATED}\" or fmu:)"
    return ""


def _suite_faults(entries, base: Path, label: str, link: str) -> list[tuple[str, dict | None]]:
    """(label, fault table) for each fault of each suite; ("", None) for "none"."""
    from hil.faults import FaultError, builtin_suite_path, parse_faults
    from hil.rig import read_toml

    out: list[tuple[str, dict | None]] = []
    for path, name in _files(entries, base, label, "faults", (NO_FAULT, BUILTIN_SUITE)):
        if path == NO_FAULT:
            out.append(("", None))
            continue
        p = builtin_suite_path() if path == BUILTIN_SUITE else Path(path)
        try:
            items = read_toml(p.read_text(encoding="utf-8"), str(p), CampaignError).get("faults", [])
        except (OSError, UnicodeDecodeError) as exc:
            raise CampaignError(f"{label}: campaign.faults: {p}: {exc}") from None
        try:
            faults = parse_faults(items, str(p))
        except FaultError as exc:
            raise CampaignError(f"{label}: campaign.faults: {exc}") from None
        if not faults:
            raise CampaignError(f"{label}: campaign.faults: {p}: no [[faults]] in it")
        for i, (fault, item) in enumerate(zip(faults, items, strict=True), start=1):
            why = _fault_fits_link(fault.kind, link)
            if why:
                raise CampaignError(f"{label}: campaign.faults: {p}: faults[{i}] ({fault.label}): {why}; "
                                    f"the campaign's link is {link}")
            out.append((f"{name}: {fault.label}", dict(item)))
    return out


def load_campaign(path: str | Path, out_dir: str | Path | None = None) -> Campaign:
    """Read a campaign file and expand it into its cases (nothing runs yet)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise CampaignError(f"{p}: campaign file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise CampaignError(f"{p}: cannot read the campaign file: {exc}") from None
    label, base = str(p), p.resolve().parent
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise CampaignError(f"{label}: not valid TOML: {exc}") from None
    except RecursionError:
        raise CampaignError(f"{label}: nested too deeply to be a campaign file") from None
    try:
        cf = CampaignFile.model_validate(data)
    except ValidationError as exc:
        raise CampaignError(_format_errors(label, exc)) from None
    body = cf.campaign
    rig_path = (base / body.rig) if body.rig and not Path(body.rig).is_absolute() else (Path(body.rig) if body.rig else None)
    try:
        rig = load_rig(rig_path)
    except RigError as exc:
        raise CampaignError(f"{label}: campaign.rig: {exc}") from None
    from logs.limits import Comparison

    try:
        Comparison.model_validate({**rig.comparison.model_dump(), **cf.limits})
    except ValidationError as exc:
        raise CampaignError(_format_errors(f"{label}: limits", exc)) from None

    clouds = [("" if c == SAMPLE else c, n) for c, n in _files(body.clouds, base, label, "clouds", (SAMPLE,))]
    if body.generate is not None:
        gen_dir = Path(out_dir) if out_dir is not None else base
        clouds += [(str(q.resolve()), q.stem) for q in _generated_clouds(body.generate, gen_dir)]
    if not clouds and not cf.case:
        clouds = [("", SAMPLE)]

    # Each varied value checked against the rig (errors name the key and the value): the first
    # of each key against the whole rig, the others against their own section (fast for long
    # value lists; a case whose combination the whole rig refuses errs alone).
    for v in cf.vary:
        apply_overrides(rig, {v.key: v.values[0]}, f"{label}: vary {v.key} = {v.values[0]!r}")
        for value in v.values[1:]:
            check_override(rig, v.key, value, f"{label}: vary {v.key} = {value!r}")
    # Rig fragments: each a rig of its own (the campaign's rig under it), checked now.
    rigs: dict[str, Rig] = {}
    rig_axis: list[str] = []
    for fpath, name in _files(body.rigs, base, label, "rigs", (BASE_RIG,)):
        if fpath == BASE_RIG:
            rig_axis.append("")
            continue
        if name in rigs:
            raise CampaignError(f"{label}: campaign.rigs: two fragments named {name!r}: give them different file names")
        rigs[name] = _fragment_rig(rig, fpath, f"{label}: campaign.rigs: {fpath}")
        rig_axis.append(name)
    fault_axis = _suite_faults(body.faults, base, label, body.link)
    seed_keys = [k for k in SEED_KEYS if _has_key(rig, k)]
    stamp = _version_stamp()
    common = {"link": body.link, "settle_s": body.settle_s, "limits": cf.limits, "version": stamp}
    sha_cache: dict[str, str] = {}
    rig_texts = {"": rig.to_toml(), **{n: r.to_toml() for n, r in rigs.items()}}
    base_values = {"": rig.toml_dict(), **{n: r.toml_dict() for n, r in rigs.items()}}

    def case(cloud: str, cloud_label: str, method: str, seed: int, params: dict,
             timeout_s: float | None = None, rig_label: str = "", fault: tuple[str, dict | None] = ("", None)) -> Case:
        sha = _sha256_file(Path(cloud), sha_cache) if cloud else "sample"
        overrides = {**{k: seed for k in seed_keys}, **params}
        # The key follows the effective rig: a value equal to the base rig's changes nothing.
        changed = {k: v for k, v in overrides.items() if _lookup(base_values[rig_label], k) != v}
        ident = {**common, "rig": rig_texts[rig_label], "cloud": sha, "method": method, "overrides": changed}
        if fault[1] is not None:
            ident["fault"] = fault[1]
        key = hashlib.sha256(json.dumps(ident, sort_keys=True, default=str).encode()).hexdigest()[:16]
        return Case(key, cloud, cloud_label, sha, method, seed, dict(params), overrides, timeout_s,
                    rig_label, fault[0], fault[1])

    cases = []
    vary_keys = [v.key for v in cf.vary]
    grids = [[(v.key, x) for x in v.values] for v in cf.vary]
    for (cloud, clabel), method, seed, rig_label, fault, combo in itertools.product(
            clouds, body.methods, body.seeds, rig_axis or [""], fault_axis or [("", None)], itertools.product(*grids)):
        cases.append(case(cloud, clabel, method, seed, dict(combo), rig_label=rig_label, fault=fault))
    for i, c in enumerate(cf.case):
        where = f"{label}: case[{i}]"
        if c.cloud == SAMPLE:
            cloud, clabel = "", SAMPLE
        else:
            q = Path(c.cloud) if Path(c.cloud).is_absolute() else base / c.cloud
            if not q.exists():
                raise CampaignError(f"{where}.cloud: {q} does not exist")
            cloud, clabel = str(q.resolve()), q.stem
        rig_label = ""
        if c.rig:
            q = Path(c.rig) if Path(c.rig).is_absolute() else base / c.rig
            if not q.exists():
                raise CampaignError(f"{where}.rig: {q} does not exist")
            rig_label = q.stem
            if rig_label not in rigs:
                rigs[rig_label] = _fragment_rig(rig, str(q), f"{where}.rig: {q}")
                rig_texts[rig_label], base_values[rig_label] = rigs[rig_label].to_toml(), rigs[rig_label].toml_dict()
        apply_overrides(rigs.get(rig_label, rig), dict(c.set), f"{where}.set")
        vary_keys += [k for k in c.set if k not in vary_keys]
        cases.append(case(cloud, clabel, c.method, c.seed, dict(c.set), c.timeout_s, rig_label=rig_label))
    unique = list({c.key: c for c in cases}.values())
    return Campaign(body.name, label, base, rig, unique, body.link, body.settle_s, body.timeout_s, body.infeasible,
                    dict(cf.limits), vary_keys, rigs)


def _lookup(data: dict, dotted: str):
    for part in dotted.split("."):
        if not isinstance(data, dict) or part not in data:
            return None
        data = data[part]
    return data


def _has_key(rig: Rig, dotted: str) -> bool:
    d: Any = rig.toml_dict()
    for part in dotted.split("."):
        if not isinstance(d, dict) or part not in d:
            return False
        d = d[part]
    return True


# -- one case (runs in a worker's child process) ----------------------------------------------
def _scenario_text(campaign_name: str, case: dict, link: str, fmu_path: str | None) -> str:
    if link.startswith("fmu") and fmu_path and link in ("fmu:", "fmu://"):
        link = f"fmu:{fmu_path}"
    realtime = not link.startswith("fmu")
    lines = ["[scenario]", f"name = {json.dumps(campaign_name + ': ' + case['label'])}", 'rig = "rig.toml"',
             f"cloud = {json.dumps(case['cloud'])}", f"method = {json.dumps(case['method'])}",
             f"link = {json.dumps(link)}", f"realtime = {'true' if realtime else 'false'}",
             f"settle_s = {case['settle_s']!r}"]
    fault = case.get("fault")
    if fault is not None:
        # As `hil faults` does: the run ends when the fault's reaction window has closed.
        at_s = float(fault.get("at_s", 0.0))
        lines.append(f"duration_s = {at_s + float(fault.get('within_s', 1.0)) + 0.2!r}")
    lines += ["", "[limits]"]
    lines += [f"{k} = {float(v)!r}" for k, v in case["limits"].items()]
    if fault is not None:
        lines += ["", "[[faults]]"] + [f"{k} = {_toml_scalar(v)}" for k, v in fault.items()]
    return "\n".join(lines) + "\n"


def _toml_scalar(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_scalar(x) for x in v) + "]"
    if isinstance(v, float):
        return repr(v)
    return json.dumps(v)


def execute_case(case: dict, case_dir: str, fmu_path: str | None = None) -> dict:
    """Plan and run one case in `case_dir` as `hil run` would; return its result row."""
    from hil.scenario import load_scenario
    from hil.session import make_plan, run_session
    from planner.plan import PlanError

    t0 = time.perf_counter()
    d = Path(case_dir)
    d.mkdir(parents=True, exist_ok=True)
    (d / "rig.toml").write_text(case["rig_toml"], encoding="utf-8")
    (d / "scenario.toml").write_text(_scenario_text(case["campaign"], case, case["link"], fmu_path), encoding="utf-8")
    row: dict[str, Any] = {"verdict": "ERROR", "plan_feasible": None, "error": ""}
    scenario = load_scenario(d / "scenario.toml")
    try:
        planned = make_plan(scenario, d)
    except PlanError as exc:
        row.update(verdict="INFEASIBLE", plan_feasible=False, error=str(exc), case_wall_s=time.perf_counter() - t0)
        return row
    plan = planned.plan
    row.update(plan_feasible=True, J=plan.J, fill_planned=plan.fill_factor, t_f_s=plan.t_f_s,
               E_per_planned_kWh_m3=plan.E_per_kWh_m3)
    if scenario.faults:
        return _fault_case(scenario, planned, d, row, t0)
    if scenario.link == EMULATED:  # an emulated PLC of the case's own, with the FMU behind it
        from hil.faults import run_with_faults

        result = run_with_faults(scenario, [], d, planned=planned).session
    else:
        shared_js = d.parent.parent / "plotly.min.js"  # one copy for the whole campaign (written by it)
        plotly_js = os.path.relpath(shared_js, d) if shared_js.exists() else "directory"
        result = run_session(scenario, d, planned=planned, progress=False,
                             plant_fmu=Path(fmu_path) if fmu_path else None, plotly_js=plotly_js)
    comp = result.report.get("comparison")
    if comp is not None:
        def val(name):
            m = comp.get(name)
            return None if m is None or m.value is None else float(m.value)

        row.update(fill_actual=val("fill_factor.actual"), hoist_speed_rmse_pct=val("hoist_speed.rmse_pct"),
                   crowd_speed_rmse_pct=val("crowd_speed.rmse_pct"), hoist_force_rmse_pct=val("hoist_force.rmse_pct"),
                   crowd_force_rmse_pct=val("crowd_force.rmse_pct"), energy_planned_J=val("energy.planned_J"),
                   energy_actual_J=val("energy.actual_J"), energy_error_pct=val("energy.error_pct"),
                   failed_metrics=", ".join(m.name for m in comp.failures))
    row["run_outcome"] = result.run.outcome
    if result.passed is None:
        row.update(verdict="ERROR", error=f"run {result.run.outcome}: {result.run.message}")
    else:
        row["verdict"] = "PASS" if result.passed else "FAIL"
    row["report"] = str(result.report.get("html", ""))
    row["case_wall_s"] = time.perf_counter() - t0
    return row


def _fault_case(scenario, planned, d: Path, row: dict, t0: float) -> dict:
    """A case with a fault: the run with the fault injected, as `hil run` runs a scenario with
    [[faults]]; the verdict is the reaction's (the fault is meant to disturb the dig: a stop
    within its window is the pass, not a failure)."""
    from hil.faults import run_with_faults

    run = run_with_faults(scenario, list(scenario.faults), d, planned=planned, report=False)
    v = run.verdicts[0]
    row.update(fault_expect=v.fault.expect, fault_reaction_s=v.reaction_s, fault_message=v.message)
    if run.session is not None:
        row["run_outcome"] = run.session.run.outcome
    if v.passed is None:
        row.update(verdict="ERROR", error=f"fault {v.fault.label}: {v.message}")
    else:
        row["verdict"] = "PASS" if v.passed else "FAIL"
        if not v.passed:
            row["failed_metrics"] = f"fault reaction ({v.fault.expect})"
    row["case_wall_s"] = time.perf_counter() - t0
    return row


DEFAULT_TARGET = "hil.campaign:execute_case"


def resolve_target(target: str):
    """The case function named "module:function" (a team's own case function has
    execute_case's signature and returns a row)."""
    import importlib

    module, _, name = target.partition(":")
    try:
        return getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as exc:
        raise CampaignError(f"case function {target!r} not found: {exc}") from None


def _child_main(conn) -> None:
    """The loop of a worker's case process: one case at a time, until the pipe closes."""
    logging.basicConfig(level=logging.WARNING)
    while True:
        try:
            job = conn.recv()
        except (EOFError, OSError):
            return
        case, case_dir, fmu_path, target = job
        try:
            reply = ("ok", resolve_target(target)(case, case_dir, fmu_path))
        except UserError as exc:
            reply = ("error", str(exc))
        except Exception as exc:  # noqa: BLE001 - a case's failure is data, the loop goes on
            reply = ("error", f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=6)}")
        conn.send(reply)


class CaseProcess:
    """One child process that runs cases one at a time, restarted after a crash or a timeout."""

    def __init__(self):
        self._proc = None
        self._conn = None

    def _start(self) -> None:
        ctx = multiprocessing.get_context("spawn")
        parent, child = ctx.Pipe()
        proc = ctx.Process(target=_child_main, args=(child,), name="hil-campaign-case", daemon=True)
        proc.start()
        child.close()
        self._proc, self._conn = proc, parent

    def _kill(self) -> None:
        if self._proc is not None:
            if self._proc.is_alive():
                self._proc.kill()
            self._proc.join(5)
        if self._conn is not None:
            self._conn.close()
        self._proc = self._conn = None

    def run(self, case: dict, case_dir: str, fmu_path: str | None, timeout_s: float,
            target: str = DEFAULT_TARGET) -> dict:
        if self._proc is None or not self._proc.is_alive():
            self._kill()
            self._start()
        self._conn.send((case, case_dir, fmu_path, target))
        if not self._conn.poll(timeout_s):
            self._kill()
            return {"verdict": "ERROR", "error": f"timed out after {timeout_s:g} s (the case's process was killed)"}
        try:
            status, payload = self._conn.recv()
        except (EOFError, OSError):
            code = None
            if self._proc is not None:
                self._proc.join(10)  # reap it: the exit code says how it died
                code = self._proc.exitcode
            self._kill()
            if code is None:
                code = "?"
            sig = f" (signal {-code})" if isinstance(code, int) and code < 0 else ""
            return {"verdict": "ERROR", "error": f"the case's process died with exit code {code}{sig}"}
        if status == "ok":
            return payload
        return {"verdict": "ERROR", "error": payload}

    def close(self) -> None:
        self._kill()


_PROCESS: CaseProcess | None = None


def _worker_case(case: dict, case_dir: str, timeout_s: float, target: str = DEFAULT_TARGET) -> dict:
    """The Dask task: run `case` in this worker's case process (or in the worker itself when the
    worker may not have children: a daemonic worker, see docs/campaigns.md)."""
    global _PROCESS
    t0 = time.perf_counter()
    fmu_path = None
    try:
        from distributed import get_worker

        fmu_path = getattr(get_worker(), "shovel_hil_fmu", None)
    except (ImportError, ValueError):
        pass
    if multiprocessing.current_process().daemon:
        try:
            row = resolve_target(target)(case, case_dir, fmu_path)
        except Exception as exc:  # noqa: BLE001
            row = {"verdict": "ERROR", "error": f"{type(exc).__name__}: {exc}"}
        row["isolated"] = False
    else:
        if _PROCESS is None:
            _PROCESS = CaseProcess()
        row = _PROCESS.run(case, case_dir, fmu_path, timeout_s, target)
        row["isolated"] = True
    row["wall_s"] = time.perf_counter() - t0
    try:
        from distributed import get_worker

        row["worker"] = get_worker().address
    except (ImportError, ValueError):
        row["worker"] = ""
    return row


def _fmu_plugin(fmu_bytes: bytes, sha: str):
    from distributed.diagnostics.plugin import WorkerPlugin

    class ShovelFmu(WorkerPlugin):
        """Writes the campaign's FMU once per worker (its temporary folder) and says where."""

        name = "shovel-hil-fmu"

        def __init__(self, data: bytes, digest: str):
            self.data, self.digest = data, digest

        def setup(self, worker):
            import tempfile

            d = Path(tempfile.gettempdir()) / f"shovel-hil-fmu-{self.digest[:16]}"
            d.mkdir(parents=True, exist_ok=True)
            path = d / "ShovelDrive.fmu"
            if not path.exists() or hashlib.sha256(path.read_bytes()).hexdigest() != self.digest:
                tmp = d / f".ShovelDrive.fmu.{os.getpid()}"
                tmp.write_bytes(self.data)
                tmp.replace(path)
            worker.shovel_hil_fmu = str(path)

    return ShovelFmu(fmu_bytes, sha)


# -- the campaign ------------------------------------------------------------------------------
@dataclasses.dataclass
class CampaignResult:
    out_dir: Path
    rows: list[dict]
    ran: int
    skipped: int
    interrupted: bool
    wall_s: float
    paths: dict[str, Path]

    @property
    def exit_code(self) -> int:
        if self.interrupted:
            return 130
        return 0 if all(r.get("verdict") in ("PASS", "SKIP") for r in self.rows) else 1


def case_spec(campaign: Campaign, case: Case) -> dict:
    rig = apply_overrides(campaign.rig_of(case), case.rig_overrides, f"{campaign.source}: {case.label}")
    return {"campaign": campaign.name, "key": case.key, "label": case.label, "cloud": case.cloud,
            "method": case.method, "seed": case.seed, "params": case.params, "rig_toml": rig.to_toml(),
            "link": campaign.link, "settle_s": campaign.settle_s, "limits": campaign.limits, "fault": case.fault}


def _row_base(campaign: Campaign, case: Case, out: Path) -> dict:
    return {"campaign": campaign.name, "case": case.key, "label": case.label, "cloud": case.cloud_label,
            "cloud_path": case.cloud, "cloud_sha256": case.cloud_sha256, "method": case.method, "seed": case.seed,
            "rig": case.rig_label or BASE_RIG, "fault": case.fault_label or NO_FAULT,
            **{f"param.{k}": case.params.get(k) for k in campaign.vary_keys},
            "case_dir": str(out / "cases" / case.key)}


def _write_json_atomic(path: Path, doc: dict) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.part")
    tmp.write_text(json.dumps(doc, indent=1, default=str, allow_nan=True))
    tmp.replace(path)


def _finished(path: Path) -> dict | None:
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return doc if doc.get("verdict") in ("PASS", "FAIL", "INFEASIBLE") else None


class _Progress:
    def __init__(self, total: int, enabled: bool):
        self.total, self.enabled = total, enabled and sys.stderr.isatty()
        self.t0 = time.monotonic()
        self.done = self.failed = self.running = 0

    def update(self) -> None:
        if not self.enabled:
            return
        el = time.monotonic() - self.t0
        eta = el / self.done * (self.total - self.done) if self.done else float("nan")
        eta_s = f"{eta:5.0f} s" if math.isfinite(eta) else "    ?"
        sys.stderr.write(f"\rcampaign: {self.done}/{self.total} done, {self.running} running, "
                         f"{self.failed} failed, ETA {eta_s} ")
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")


def run_campaign(campaign: Campaign, out_dir: str | Path, *, scheduler: str | None = None,
                 workers: int | None = None, progress: bool = True, target: str = DEFAULT_TARGET) -> CampaignResult:
    """Run every case of `campaign` not yet finished in `out_dir`, then write the results.
    `target`: the case function ("module:function", importable on the workers)."""
    t0 = time.perf_counter()
    out = Path(out_dir)
    (out / "cases").mkdir(parents=True, exist_ok=True)
    rows: dict[str, dict] = {}
    pending: list[Case] = []
    for case in campaign.cases:
        done = _finished(out / "cases" / case.key / "result.json")
        if done is not None:
            rows[case.key] = done
        else:
            pending.append(case)
    skipped = len(rows)
    interrupted = False
    if pending:
        resolve_target(target)  # a wrong name fails here, not in every case
        interrupted = _run_pending(campaign, pending, out, rows, scheduler, workers, progress, target)
    ordered = [rows[c.key] for c in campaign.cases if c.key in rows]
    from hil.campaign_report import write_campaign_outputs

    paths = write_campaign_outputs(campaign, ordered, out)
    return CampaignResult(out, ordered, len(ordered) - skipped, skipped, interrupted, time.perf_counter() - t0, paths)


def _run_pending(campaign: Campaign, pending: list[Case], out: Path, rows: dict, scheduler: str | None,
                 workers: int | None, progress: bool, target: str) -> bool:
    """Submit the pending cases to Dask and collect their rows as they finish; True if
    interrupted."""
    import dask
    from distributed import Client, LocalCluster, as_completed

    from fmu.build import ensure_fmu
    from logs.interactive import write_plotly_js

    write_plotly_js(out / "plotly.min.js")  # the cases' interactive reports share it
    fmu = ensure_fmu()  # built here, once; each worker gets the file once
    fmu_bytes = fmu.read_bytes()
    # fmu: and the emulated PLC run in the case's own process (an emulated PLC per case on a
    # free port); any other link is one device.
    if not (campaign.link.startswith("fmu") or campaign.link == EMULATED) and (workers or 0) != 1:
        log.warning("campaign link %s is one device: its cases run one at a time", campaign.link)
        workers = 1
    cluster = None
    # The scheduler of a LocalCluster lives in this process: its INFO lines (state, ports, a
    # dashboard URL it does not serve) would bury the progress line.
    for name in ("distributed", "bokeh", "tornado"):
        if logging.getLogger(name).getEffectiveLevel() < logging.WARNING:
            logging.getLogger(name).setLevel(logging.WARNING)
    # Workers may have children (each runs its cases in one child process of its own); a case
    # that crashes its process fails alone, so the scheduler need not retry it elsewhere.
    dask.config.set({"distributed.worker.daemon": False, "distributed.scheduler.allowed-failures": 0,
                     "distributed.admin.tick.limit": "60s"})
    if scheduler:
        client = Client(scheduler, timeout="20s")
    else:
        n = workers or os.cpu_count() or 1
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address=None, worker_dashboard_address="127.0.0.1:0",
                               silence_logs=logging.CRITICAL)
        client = Client(cluster)
    prog = _Progress(len(campaign.cases), progress)
    prog.done = len(rows)
    interrupted = False
    futures = {}
    try:
        client.register_plugin(_fmu_plugin(fmu_bytes, hashlib.sha256(fmu_bytes).hexdigest()))
        for case in pending:
            case_dir = out / "cases" / case.key
            case_dir.mkdir(parents=True, exist_ok=True)
            try:
                spec = case_spec(campaign, case)
            except CampaignError as exc:  # a combination of values the whole rig refuses
                row = {**_row_base(campaign, case, out), "verdict": "ERROR", "error": str(exc)}
                _write_json_atomic(case_dir / "result.json", row)
                rows[case.key] = row
                continue
            _write_json_atomic(case_dir / "case.json", spec)
            fut = client.submit(_worker_case, spec, str(case_dir), case.timeout_s or campaign.timeout_s, target, pure=False,
                                key=f"case-{case.key}")
            futures[fut] = case
        n_workers = len(client.scheduler_info().get("workers", {})) or 1
        remaining = len(futures)
        prog.running = min(n_workers, remaining)
        prog.update()
        for fut in as_completed(list(futures)):
            case = futures[fut]
            try:
                row = fut.result()
            except Exception as exc:  # noqa: BLE001 - a lost worker, a cancelled task: the case errs alone
                row = {"verdict": "ERROR", "error": f"{type(exc).__name__}: {exc}"}
            row = {**_row_base(campaign, case, out), **row}
            _write_json_atomic(out / "cases" / case.key / "result.json", row)
            rows[case.key] = row
            prog.done += 1
            prog.failed += row["verdict"] == "ERROR"
            remaining -= 1
            prog.running = min(n_workers, remaining)
            prog.update()
    except KeyboardInterrupt:
        interrupted = True
        for fut in futures:
            fut.cancel()
    finally:
        prog.close()
        client.close()
        if cluster is not None:
            cluster.close()
    return interrupted
