"""The bundled sample pile: the geometry the planner relies on, its size, its scan look, and that
the script regenerates the identical file."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from hil.rig import load_rig
from planner import sample_pile
from planner.cloud import crop_to_rig, load_sample_pile, sample_pile_path
from planner.prs import fit_surface

TOE_HEIGHT_M = 0.05  # the toe: where the section, going back from the face, is last this low


@pytest.fixture(scope="module")
def rig():
    return load_rig()


@pytest.fixture(scope="module")
def raw():
    return load_sample_pile()


@pytest.fixture(scope="module")
def cropped(raw, rig):
    return crop_to_rig(raw, rig.surface, "sample pile")


@pytest.fixture(scope="module")
def fit6(cropped):
    return fit_surface(cropped, 6)


def section(surface, x0, y):
    return surface(np.full_like(y, x0), y)


def toe_y(surface, x0, y_lo, y_hi):
    """The toe in the plane x = x0: from the steepest point of the face back to the last point
    where the section is at most TOE_HEIGHT_M high."""
    y = np.arange(y_lo, y_hi, 0.001)
    z = section(surface, x0, y)
    steepest = int(np.argmax(np.gradient(z, y)))
    low = np.flatnonzero(z[:steepest] <= TOE_HEIGHT_M)
    assert low.size, "no toe: the section never comes down to the ground before the face"
    return float(y[low[-1]])


def test_size_and_storage(raw, cropped):
    assert 50_000 <= len(raw) <= 200_000
    assert 50_000 <= len(cropped) <= 200_000
    assert sample_pile_path().suffix == ".ply"
    assert sample_pile_path().stat().st_size < 3_000_000


def test_crop_box(raw, cropped, rig):
    sp = rig.surface
    assert sp.crop_x_m == (-2.0, 4.0)  # the paper's crop (Section 5.1)
    for axis, (lo, hi) in enumerate((sp.crop_x_m, sp.crop_y_m, sp.crop_z_m)):
        assert cropped[:, axis].min() >= lo and cropped[:, axis].max() <= hi
    # the scan is wider than the box, as a real one is
    assert raw[:, 0].min() < -2.0 and raw[:, 0].max() > 4.0 and len(cropped) < 0.9 * len(raw)


def test_prs_quality_at_k6(fit6):
    assert fit6.r2 >= 0.98  # the paper's claim for its pile (Section 6)
    assert fit6.holdout_r2 >= 0.98


def test_dig_of_the_paper_is_feasible_at_the_toe(fit6, rig):
    """The planner's premise: from the toe, a straight dig to toe + (1.5, 1.75) m cuts an area
    whose volume b * A lies in the fill band (C4, C5) and ends >= h_e above the pile (C2)."""
    s, lim, b = fit6.surface, rig.limits, rig.material.dipper_width_m
    x0 = rig.dig.plane_x_m
    y0 = toe_y(s, x0, *rig.surface.crop_y_m)
    assert 1.8 <= y0 <= 2.0
    p_y, p_z = 1.5, 1.75
    assert rig.bounds.p_y_tf_m[0] <= p_y <= rig.bounds.p_y_tf_m[1]
    assert rig.bounds.p_z_tf_m[0] <= p_z <= rig.bounds.p_z_tf_m[1]
    y = np.linspace(y0, y0 + p_y, 3001)
    path_z = (y - y0) * p_z / p_y
    area = np.trapezoid(np.clip(section(s, x0, y) - path_z, 0.0, None), y)
    lo, hi = lim.fill_min * lim.V_n_m3 / b, lim.fill_max * lim.V_n_m3 / b  # 0.194 .. 0.267 m^2
    assert lo <= area <= hi, f"cut area {area:.3f} m^2 outside [{lo:.3f}, {hi:.3f}]"
    end_clearance = p_z - float(section(s, x0, np.array([y0 + p_y]))[0])
    assert end_clearance >= lim.h_e_m
    # the face near the toe is steeper than that path (otherwise the path would not cut at all)
    yf = np.linspace(y0, y0 + 0.6, 200)
    assert np.gradient(section(s, x0, yf), yf).max() > p_z / p_y


def test_pile_varies_along_x(fit6, rig):
    s = fit6.surface
    y = np.linspace(*rig.surface.crop_y_m, 2000)

    def steepest(x0):
        return np.gradient(section(s, x0, y), y).max()

    # steepest at the dig plane where it was cut, relaxing towards the angle of repose on a flank
    assert steepest(1.0) > 1.3 * steepest(-1.8)
    assert toe_y(s, -1.8, *rig.surface.crop_y_m) > toe_y(s, 1.0, *rig.surface.crop_y_m) + 0.1


def test_looks_like_a_lidar_scan(raw):
    p = sample_pile.PileParams()
    dz = raw[:, 2] - sample_pile.pile_height(raw[:, 0], raw[:, 1], p)
    assert 0.005 < dz.std() < 0.03  # centimetre noise
    sc = sample_pile.ScanParams().scanners[0]
    r = np.linalg.norm(raw - [sc.x_m, sc.y_m, sc.z_m], axis=1)
    counts = [int(((r >= a) & (r < a + 1)).sum()) for a in (2, 3, 4, 5)]
    assert counts == sorted(counts, reverse=True) and counts[0] > 4 * counts[-1]  # falls with range
    ground = (np.abs(raw[:, 0] - 1.0) < 0.5) & (raw[:, 1] < 1.7)
    assert ground.sum() > 1000 and np.abs(raw[ground, 2]).max() < 0.06  # ground before the toe


def test_script_regenerates_the_identical_file(tmp_path, capsys):
    out = tmp_path / "pile.ply"
    assert sample_pile.main(["--out", str(out)]) == 0
    assert "points" in capsys.readouterr().out
    digest = hashlib.sha256(out.read_bytes()).hexdigest()
    assert digest == hashlib.sha256(sample_pile_path().read_bytes()).hexdigest()
