"""Figures and tables of a plan: Fig. 11 (convergence), Fig. 12 (trajectory and states), Table 5
(methods compared) and the geometry figure of docs/geometry.md. Matplotlib with the Agg backend.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from planner.geometry import Geometry, handle_end_from_joint, joint_from_teeth  # noqa: E402
from planner.kinematics import rope_state  # noqa: E402

COLORS = {"ptp": "tab:red", "tvp": "tab:blue", "ls": "tab:green"}
LABELS = {"ptp": "PTP (6-D poly)", "tvp": "TVP", "ls": "LS"}


def fig11_convergence(plans, path) -> Path:
    """Fig. 11: objective value at each evaluation (and the best feasible so far)."""
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    for p in plans:
        h = np.asarray(p.history)
        ax.plot(np.arange(1, len(h) + 1), h, ".", ms=2.5, alpha=0.5, color=COLORS.get(p.method))
        ok = np.asarray(p.history_violation) <= p.rig.optimizer.constraint_tolerance
        best = np.minimum.accumulate(np.where(ok, h, np.inf))
        ax.plot(np.arange(1, len(h) + 1), best, "-", color=COLORS.get(p.method),
                label=f"{LABELS.get(p.method, p.method)}: J = {p.J:.4f}")
    ax.set_xlabel("evaluation")
    ax.set_ylabel("objective J")
    finite = np.concatenate([np.asarray(p.history)[np.isfinite(p.history)] for p in plans])
    if finite.size:
        ax.set_ylim(max(0.0, float(np.min(finite)) - 0.05), min(float(np.percentile(finite, 90)) + 0.2, 5.0))
    ax.legend(fontsize=8)
    ax.set_title("Convergence (dots: each evaluation; line: best feasible so far)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)


def fig12_states(plan, path) -> Path:
    """Fig. 12: (a) trajectory over the pile, (b) rope and handle lengths, (c) speeds, (d) forces,
    (e) powers."""
    s = plan.series
    t = s["t_s"]
    geo = Geometry.from_structure(plan.rig.structure)
    fig, axs = plt.subplots(3, 2, figsize=(10, 10))
    ax = axs[0, 0]
    from planner.resistance import Section

    crop = plan.rig.surface.crop_y_m
    lo = max(crop[0], geo.O_y_m - 0.3)
    hi = min(crop[1], max(float(s["teeth_y_m"].max()) + 0.8, geo.O_y_m + 3.0))
    yy = np.linspace(lo, max(hi, lo + 1.0), 300)
    sec = Section.of(plan.surface, plan.rig.dig.plane_x_m)
    zz = np.maximum(sec.height_m(yy), 0.0)
    ax.fill_between(yy, 0.0, zz, color="0.8", label="pile (fitted section)")
    ax.plot(s["teeth_y_m"], s["teeth_z_m"], "-", color="tab:red", label="teeth")
    ax.plot(s["teeth_y_m"], s["surface_z_m"], "-", color="gold", label="surface below the teeth")
    ax.plot(*geo.O, "o", color="tab:orange", label="crowd shaft O")
    ax.plot(plan.start.y_m, plan.start.z_m, "k^", label=f"start ({plan.start.source})")
    ax.axhline(0, color="k", lw=0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("y (m)")
    ax.set_ylabel("z (m)")
    ax.set_title(f"(a) {LABELS.get(plan.method, plan.method)} trajectory, fill {plan.fill_factor:.1%}", fontsize=9)
    ax.legend(fontsize=7)
    ax = axs[0, 1]
    ax.plot(t, s["rope_length_m"], label="rope length")
    ax.plot(t, s["r_m"], label="handle extension r")
    ax.set_title("(b) rope and handle lengths (m)", fontsize=9)
    ax.legend(fontsize=8)
    ax = axs[1, 0]
    ax.plot(t, s["rope_speed_m_s"], label="rope speed v_r")
    ax.plot(t, s["handle_speed_m_s"], label="handle speed r_dot")
    ax.axhline(plan.rig.limits.v_ra_m_s, ls=":", color="tab:blue")
    ax.axhline(plan.rig.limits.v_ha_m_s, ls=":", color="tab:orange")
    ax.set_title("(c) hoist and crowd speeds (m/s), limits dotted", fontsize=9)
    ax.legend(fontsize=8)
    ax = axs[1, 1]
    ax.plot(t, s["hoist_force_N"] / 1e3, label="hoist force F_h")
    ax.plot(t, s["crowd_force_N"] / 1e3, label="crowd force F_c")
    ax.set_title("(d) digging forces (kN)", fontsize=9)
    ax.legend(fontsize=8)
    ax = axs[2, 0]
    ax.plot(t, s["hoist_power_W"] / 1e3, label="hoist power")
    ax.plot(t, s["crowd_power_W"] / 1e3, label="crowd power")
    ax.set_title("(e) motor powers (kW)", fontsize=9)
    ax.legend(fontsize=8)
    ax = axs[2, 1]
    ax.plot(t, s["hoist_speed_rpm"], label="hoist motor")
    ax.plot(t, s["crowd_speed_rpm"], label="crowd motor")
    ax.axhline(plan.rig.signal.deadband_rpm, ls=":", color="k", lw=0.8, label="deadband")
    ax.set_title("motor speed references (rpm)", fontsize=9)
    ax.legend(fontsize=8)
    for a in axs.flat[1:]:
        a.set_xlabel("t (s)")
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def table5(plans) -> str:
    """Table 5 style comparison (Markdown)."""
    rows = ["| method | feasible | J | V (m^3) | fill | t_f (s) | E_per (kWh/m^3) | evaluations | solve (s) | violated |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    for p in plans:
        rows.append(f"| {LABELS.get(p.method, p.method)} | {'yes' if p.feasible else 'no'} | {p.J:.4f} | "
                    f"{p.V_m3:.4f} | {p.fill_factor:.1%} | {p.t_f_s:.2f} | {p.E_per_kWh_m3:.4f} | "
                    f"{p.evaluations} | {p.solve_time_s:.3f} | {', '.join(p.violated) or '-'} |")
    return "\n".join(rows) + "\n"


def geometry_figure(rig, path, teeth_yz_m=(2.6, 0.6), surface=None) -> Path:
    """The working device in the rig frame at one teeth pose: boom, O, sheave, handle, dipper,
    rope and the angles (docs/geometry.md)."""
    geo = Geometry.from_structure(rig.structure)
    r, th = joint_from_teeth(teeth_yz_m[0], teeth_yz_m[1], geo)
    r, th = float(r), float(th)
    Ey, Ez = handle_end_from_joint(r, th, geo)
    e_r = np.array([np.sin(th), -np.cos(th)])
    back = np.array(geo.O) + (r - geo.L_h_m) * e_r
    rope = rope_state(np.array([r]), np.array([th]), np.zeros(1), np.zeros(1), geo)
    fig, ax = plt.subplots(figsize=(7, 6))
    if surface is not None:
        from planner.resistance import Section

        yy = np.linspace(*rig.surface.crop_y_m, 300)
        zz = np.clip(Section.of(surface, rig.dig.plane_x_m).height_m(yy), 0.0, None)
        ax.fill_between(yy, 0, zz, color="0.85", label=f"pile (sample, fitted section x = {rig.dig.plane_x_m:g} m)")
    ax.plot([geo.foot_y_m, geo.B_y_m], [geo.foot_z_m, geo.B_z_m], "-", color="0.3", lw=4, label="boom")
    circle = plt.Circle(geo.B, geo.sheave_radius_m, fill=False, color="0.3")
    ax.add_patch(circle)
    ax.plot([back[0], float(Ey)], [back[1], float(Ez)], "-", color="tab:brown", lw=3, label="handle (r - L_h .. r)")
    ax.plot([float(Ey), teeth_yz_m[0]], [float(Ez), teeth_yz_m[1]], "-", color="tab:purple", lw=5, label="dipper (L_d)")
    # rope: from the tangent point T to E
    rh = geo.sheave_radius_m
    d = np.array([float(Ey) - geo.B_y_m, float(Ez) - geo.B_z_m])
    rho = np.hypot(*d)
    phi = np.arctan2(d[1], d[0]) + np.arccos(rh / rho)
    T = np.array(geo.B) + rh * np.array([np.cos(phi), np.sin(phi)])
    ax.plot([T[0], float(Ey)], [T[1], float(Ez)], "-", color="k", lw=1, label="hoist rope")
    arc = np.linspace(phi, geo.rope_entry_angle_rad, 30)
    ax.plot(geo.B_y_m + rh * np.cos(arc), geo.B_z_m + rh * np.sin(arc), "-", color="k", lw=1)
    for (py, pz), name in ((geo.O, "O (crowd shaft)"), (geo.B, "B (sheave)"), ((float(Ey), float(Ez)), "E"),
                           (teeth_yz_m, "D (teeth)"), ((geo.foot_y_m, geo.foot_z_m), "boom foot")):
        ax.plot(py, pz, "o", color="tab:orange", ms=5)
        ax.annotate(name, (py, pz), textcoords="offset points", xytext=(6, -10), fontsize=8)
    ax.plot([geo.O_y_m, geo.O_y_m], [geo.O_z_m, geo.O_z_m - 0.8], ":", color="k", lw=0.8)
    ax.annotate(f"theta = {np.degrees(th):.1f} deg\nr = {r:.2f} m\nvarpi = "
                f"{np.degrees(np.arctan2(rope.sin_varpi[0], rope.cos_varpi[0])):.1f} deg",
                (0.0, 2.6), fontsize=8)
    ax.axhline(0, color="k", lw=0.6)
    ax.set_xlim(-0.1, 4.5)
    ax.set_ylim(-0.2, 3.4)
    ax.set_aspect("equal")
    ax.set_xlabel("y (m), forward")
    ax.set_ylabel("z (m), up")
    ax.set_title("Working device in the rig frame (default rig)", fontsize=10)
    ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def main(argv=None) -> int:
    """`python -m planner.plan_figures --geometry docs/geometry.png`: the docs' geometry figure."""
    import argparse

    from hil.rig import load_rig

    ap = argparse.ArgumentParser(prog="python -m planner.plan_figures", description=main.__doc__)
    ap.add_argument("--geometry", metavar="PNG", required=True)
    ap.add_argument("--rig", metavar="FILE", default=None)
    args = ap.parse_args(argv)
    rig = load_rig(args.rig)
    surface = None
    try:
        from planner.cloud import load_sample_pile
        from planner.plan import fit_points

        surface = fit_points(load_sample_pile(), rig).surface
    except Exception:  # the figure is still useful without the pile
        surface = None
    print(geometry_figure(rig, args.geometry, surface=surface))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
