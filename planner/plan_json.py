"""plan.json: its one writer and its one reader.

Two shapes, both written here and only here:

* one plan (`hil plan --method ptp|tvp|ls`, `hil run`): the plan's entry (`Plan.to_json_dict`) at
  the top level: method, feasible, J ..., surface, start, toe, search_box, multistart,
  infeasible_reasons;
* several plans (`hil plan --method all`): ``{"exported": "ptp", "feasible": ..., "plans": [entry,
  ...]}``, the exported plan (the one whose setpoints were written) named.

An infeasible plan is written in either shape with ``feasible: false`` and its reasons; no setpoint
table goes with it. `read_plan_json` takes either shape and returns the exported plan's surface and
start pose, what the simulated plant needs to dig the same pile (`hil emulate-plc --plan`,
`hil run` with a setpoint table and the plan.json beside it), and the boulders the scan shows
(``scan.boulders``, `fmu.boulders`), which the machine plant adds to its own.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from planner.errors import UserError
from planner.surface import Surface


class PlanFileError(UserError, ValueError):
    """A plan.json that cannot be read or lacks what is asked of it (the message names the file)."""


def plan_document(plans, exported: str | None = None, scan: dict | None = None) -> dict:
    """The plan.json document of one plan or of several (the exported one named). `scan`, the
    scans the plans were made from (planner.scans: poses, outliers, holes; docs/scans.md), goes
    at the top level of either shape."""
    plans = list(plans)
    if len(plans) == 1:
        doc = plans[0].to_json_dict()
    else:
        exported = exported or plans[0].method
        first = next(p for p in plans if p.method == exported)
        doc = {"exported": exported, "feasible": bool(first.feasible),
               "infeasible_reasons": list(first.reasons), "plans": [p.to_json_dict() for p in plans]}
    if scan is not None:
        doc["scan"] = scan
    return doc


def write_plan_json(path, plans, exported: str | None = None, scan: dict | None = None) -> Path:
    """Write plan.json (strict JSON: a non-finite number is null, never NaN)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(plan_document(plans, exported, scan), indent=2, allow_nan=False) + "\n")
    return p


@dataclass(frozen=True)
class PlanFile:
    """What a plan.json says about the exported plan."""

    path: Path
    method: str
    feasible: bool | None  # None: a hand-written file without the key
    surface: Surface
    start_yz_m: tuple[float, float]
    reasons: tuple[str, ...]
    entry: dict  # the exported plan's entry, as written
    document: dict  # the whole file
    boulders: tuple[dict, ...] = ()  # the boulders the scan shows (scan.boulders: y_m, z_m, radius_m, height_m)


def read_plan_json(path) -> PlanFile:
    """Read either shape of plan.json; PlanFileError naming the file and the missing key."""
    p = Path(path)
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise PlanFileError(f"{p}: no such plan file") from None
    except (OSError, ValueError, RecursionError) as exc:  # RecursionError: absurdly nested JSON
        raise PlanFileError(f"{p}: cannot read the plan: {exc}") from None
    if not isinstance(doc, dict):
        raise PlanFileError(f"{p}: not a plan.json (the top level is not an object)")
    entry = doc
    if "plans" in doc:
        plans = doc["plans"]
        if not isinstance(plans, list) or not plans or not all(isinstance(e, dict) for e in plans):
            raise PlanFileError(f"{p}: 'plans' must be a non-empty list of plans")
        exported = doc.get("exported")
        entry = next((e for e in plans if e.get("method") == exported), plans[0])
    try:
        surface = Surface.from_dict(entry["surface"])
        start = (float(entry["start"]["y_m"]), float(entry["start"]["z_m"]))
    except KeyError as exc:
        raise PlanFileError(f"{p}: no surface and start pose in it (missing key {exc}); expected the "
                            "plan.json that `hil plan`/`hil run` write") from None
    except (TypeError, ValueError) as exc:
        raise PlanFileError(f"{p}: no surface and start pose in it ({exc}); expected the plan.json "
                            "that `hil plan`/`hil run` write") from None
    feasible = doc.get("feasible", entry.get("feasible"))
    scan = doc.get("scan")
    boulders = scan.get("boulders", []) if isinstance(scan, dict) else []
    if not isinstance(boulders, list) or not all(
            isinstance(b, dict) and all(isinstance(b.get(k), (int, float)) for k in ("y_m", "z_m")) for b in boulders):
        raise PlanFileError(f"{p}: scan.boulders must be a list of objects with numbers y_m and z_m")
    return PlanFile(p, str(entry.get("method", "")), None if feasible is None else bool(feasible),
                    surface, start, tuple(entry.get("infeasible_reasons", ()) or ()), entry, doc, tuple(boulders))
