"""Boulders from the scan (`fmu.boulders`): how often the detector finds the boulders the pile
generator planted, and how often it reports one that is not there.

Piles the detector was not tuned on (seeds from 1000): the generator's own draws without
boulders (dust 0-2 %, ground tilt +-2 deg, toe curvature in plan, 6-25 % of the rays kept),
harder ones (5 % dust; 6 % of the rays; a 72 deg face with the strongest curvature and the
sharpest toe), one boulder planted near the dig plane (0.10-0.30 m high, radius 0.12-0.30 m,
20-85 % up the face), and the generator's own draws with their boulders anywhere on the pile.
A planted boulder *matters* when its bump is at least 0.10 m high inside the band the dipper
cuts; it is *found* when a reported boulder lies within 0.15 m of it along y. A report with no
planted bump of 0.03 m or more within 0.15 m is *false*. Beside it, the method it replaced (a
parabola in y over the window, returns 5 cm above it grouped along y) on the same piles.
"""

from __future__ import annotations

import math
import os
import time

import numpy as np

SEED0 = 1000
MATTERS_M = 0.10
LOW_M = 0.03
MATCH_M = 0.15


def previous_method(points, rig) -> list[float]:
    """The detector before this one (y of each reported boulder): returns above a parabola in
    y fitted over `boulder_scan_window_m`, more than 5 cm above it, grouped along y (a gap wider
    than a boulder radius splits), groups of 8 or more. It has no term across the band and no
    kink, so the toe, the crest, the face's change across the band and noise tails stood out."""
    pts = points[np.abs(points[:, 0] - rig.dig.plane_x_m) <= 0.5 * rig.material.dipper_width_m]
    pts = pts[np.argsort(pts[:, 1])]
    y, z = pts[:, 1], pts[:, 2]
    half = 0.5 * rig.plant.boulder_scan_window_m
    lo, hi = np.searchsorted(y, y - half), np.searchsorted(y, y + half)
    med = np.array([np.median(z[a:b]) for a, b in zip(lo, hi)])
    keep = z - med < 0.4
    y, z = y[keep], z[keep]
    lo, hi = np.searchsorted(y, y - half), np.searchsorted(y, y + half)
    ref = np.array([np.polyval(np.polyfit(y[a:b], z[a:b], 2), yi) if b - a > 3 else zi
                    for a, b, yi, zi in zip(lo, hi, y, z)])
    hit = np.flatnonzero(z - ref > 0.05)
    groups = np.split(hit, np.flatnonzero(np.diff(y[hit]) > rig.plant.boulder_radius_m) + 1)
    return [float(y[g[np.argmax(z[g] - ref[g])]]) for g in groups if len(g) >= 8]


def planted(scan, rig) -> list[tuple[float, float, float]]:
    """(y in the dig plane, bump height inside the band, drawn height) of each planted boulder."""
    s, half_w = scan.spec, 0.5 * rig.material.dipper_width_m
    out = []
    for bx, bs, h, r in s.boulders:
        d = max(0.0, abs(bx - s.dig_x_m) - half_w)
        x = float(np.clip(bx, s.dig_x_m - half_w, s.dig_x_m + half_w))
        out.append((s.toe_y_m + s.toe_curve_per_m * (x - s.dig_x_m) ** 2 + bs, h / (1 + (d / r) ** 2) ** 2, h))
    return out


def corpus(quick: bool):
    from planner.pile_gen import pile_spec

    n = 4 if quick else 14
    seed = SEED0
    for kind, over in (("none", {}), ("none, 5 % dust", {"dust_fraction": 0.05}),
                       ("none, 6 % of rays", {"keep_fraction": 0.06}),
                       ("none, 72 deg curved", {"face_deg": 72.0, "toe_curve_per_m": 0.12, "r_toe_m": 0.05})):
        for _ in range(n if kind == "none" else max(2, n // 3)):
            yield kind, pile_spec(seed, boulders=(), **over)
            seed += 1
    for _ in range(n + 4):
        s = pile_spec(seed)
        rng = np.random.default_rng([0xB0, seed])
        run = s.crest_h_m / math.tan(math.radians(s.face_deg))
        b = (s.dig_x_m + rng.uniform(-0.15, 0.15), rng.uniform(0.2, 0.85) * run, rng.uniform(0.1, 0.3),
             rng.uniform(0.12, 0.3))
        yield "one planted", pile_spec(seed, boulders=(b,))
        seed += 1
    for _ in range(max(2, n // 2)):
        yield "generator's own", pile_spec(seed)
        seed += 1


def run(quick: bool) -> str:
    from fmu.boulders import boulders_from_scan
    from hil.rig import load_rig
    from planner.pile_gen import generate_scan

    rig = load_rig()
    rows: dict[str, dict] = {}
    errors, big_errors, times = [], [], []
    for kind, spec in corpus(quick):
        scan = generate_scan(spec)
        t0 = time.perf_counter()
        found = boulders_from_scan(scan.points, rig)
        times.append(time.perf_counter() - t0)
        old = previous_method(scan.points, rig)
        truth = planted(scan, rig)
        r = rows.setdefault(kind, dict(piles=0, matter=0, found=0, found15=0, matter15=0, false=0, false_piles=0,
                                       old_false=0, old_false_piles=0, old_found=0))
        r["piles"] += 1

        def false(ys, truth=truth):
            return sum(not any(abs(y - yb) <= MATCH_M and hb >= LOW_M for yb, hb, _h in truth) for y in ys)

        f_new, f_old = false([b.y_m for b in found]), false(old)
        r["false"] += f_new
        r["false_piles"] += f_new > 0
        r["old_false"] += f_old
        r["old_false_piles"] += f_old > 0
        for yb, hb, _h in truth:
            if hb < MATTERS_M:
                continue
            r["matter"] += 1
            r["matter15"] += hb >= 0.15
            d = [abs(b.y_m - yb) for b in found if abs(b.y_m - yb) <= MATCH_M]
            if d:
                r["found"] += 1
                r["found15"] += hb >= 0.15
                errors.append(min(d))
                if hb >= 0.15:
                    big_errors.append(min(d))
            r["old_found"] += any(abs(y - yb) <= MATCH_M for y in old)
    load = os.getloadavg()[0]
    out = ["## Boulders from the scan (`fmu.boulders`)", "",
           f"{sum(r['piles'] for r in rows.values())} generated piles (seeds from {SEED0}, not the ones the "
           "detector was tuned on); a boulder *matters* at 0.10 m or more above the pile inside the dipper's band, "
           "is *found* within 0.15 m along y; a *false* report has no planted bump of 0.03 m within 0.15 m. "
           f"Load average {load:.1f} while it ran.", "",
           "| piles | n | boulders that matter | found | of them >= 0.15 m: found | false reports (piles) | previous method: found, false (piles) |",
           "|---|---:|---:|---:|---:|---:|---:|"]
    for kind, r in rows.items():
        out.append(f"| {kind} | {r['piles']} | {r['matter']} | {r['found']} | {r['found15']} / {r['matter15']} | "
                   f"{r['false']} ({r['false_piles']}) | {r['old_found']}, {r['old_false']} ({r['old_false_piles']}) |")
    nones = [r for k, r in rows.items() if k.startswith("none")]
    tot = {k: sum(r[k] for r in rows.values()) for k in ("matter", "found", "matter15", "found15", "false", "old_false")}
    out += ["",
            f"Piles without boulders: {sum(r['false_piles'] for r in nones)} of {sum(r['piles'] for r in nones)} with a "
            f"false report (the previous method: {sum(r['old_false_piles'] for r in nones)}). Boulders that matter: "
            f"{tot['found']} of {tot['matter']} found ({100 * tot['found'] / max(tot['matter'], 1):.0f} %), "
            f"{tot['found15']} of {tot['matter15']} of those 0.15 m or higher; false reports on every pile: "
            f"{tot['false']} (previous method {tot['old_false']}).",
            f"Position along y of the found ones: median error {np.median(errors) * 1000:.0f} mm, max "
            f"{max(errors) * 1000:.0f} mm" + (f" ({max(big_errors) * 1000:.0f} mm for 0.15 m and higher)" if big_errors else "")
            + f". Detection {np.median(times) * 1000:.0f} ms median per scan (load {load:.1f})."]
    return "\n".join(out) + "\n"
