"""Which boulders the plant had: the `plant_boulders` metadata record of a recording.

One writer (`boulders_metadata`, called by hil.session at link open) and one reader
(`plant_boulders`). Each boulder: centre `y_m`, `z_m` in the dig plane, `radius_m`, `source`
("seeded": the rig's `[plant] boulder_count` buried ones; "scan": where the scan shows a bump,
fmu.boulders, with the bump's `height_m`). `known` says where the list came from (the plant
itself, or only what was sent to a plant behind a link).
"""

from __future__ import annotations

import json

from logs.reader import Recording

RECORD = "plant_boulders"


def boulders_metadata(boulders: list[dict], known: str) -> dict[str, str]:
    """The metadata record for `boulders` (dicts as fmu.plant.ShovelPlant.boulders() gives)."""
    rows = [{k: (round(float(v), 4) if isinstance(v, float) else v) for k, v in b.items()} for b in boulders]
    return {"known": known, "count": str(len(rows)),
            "seeded": str(sum(b.get("source") == "seeded" for b in rows)),
            "scan": str(sum(b.get("source") == "scan" for b in rows)),
            "boulders": json.dumps(rows)}


def plant_boulders(rec: Recording) -> tuple[list[dict], str] | None:
    """(boulders, known) from a recording, or None for one made before boulders were recorded."""
    meta = rec.metadata_records.get(RECORD)
    if not meta:
        return None
    try:
        rows = json.loads(meta.get("boulders", "[]"))
    except ValueError:
        rows = []
    return (rows if isinstance(rows, list) else []), meta.get("known", "")


def boulder_rows(rec: Recording) -> list[list[str]]:
    """Table rows for a report: source, y, z, radius, height (m)."""
    got = plant_boulders(rec)
    if got is None:
        return []

    def f(v):
        return "" if v is None else f"{float(v):.3f}"

    return [[str(b.get("source", "")), f(b.get("y_m")), f(b.get("z_m")), f(b.get("radius_m")), f(b.get("height_m"))]
            for b in got[0]]
