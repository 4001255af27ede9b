"""PRS fit (Eq. 2-5, 26): exact recovery, stability at k = 10, hold-out R^2, the grid-search rule."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from numpy.polynomial import polynomial as P

from planner import prs
from planner.prs import SurfaceError, fit_surface, grid_search
from planner.surface import Surface


def lidar_like(n, seed=0):
    """x, y over the crop box, concentrated near the scanner (density falling with range)."""
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-2.0, 4.0, n), 1.2 + 3.0 * rng.random(n) ** 1.5])


def fan(n, seed=0):
    """x, y of an uncropped scan: a fan that leaves the corners of its bounding box empty."""
    rng = np.random.default_rng(seed)
    r = 1.2 + 3.0 * rng.random(n) ** 2
    a = rng.uniform(-0.9, 1.1, n)
    return np.column_stack([0.5 + r * np.sin(a), 0.3 + r * np.cos(a)])


def pile_z(x, y):
    s = y - 2.0 - 0.03 * (x - 1) ** 2
    return np.clip(1.2 * s, 0, None) - 0.5 * np.clip(1.2 * s - 1.3, 0, None) * 1.6


@pytest.mark.parametrize("method", ["gram", "qr"])
def test_recovers_a_known_polynomial_exactly(method):
    rng = np.random.default_rng(1)
    xy = rng.uniform([-2.0, 1.2], [4.0, 4.2], size=(3000, 2))
    beta_raw = rng.normal(size=(4, 4)) * [[1], [0.3], [0.1], [0.03]]  # z = sum b_ij x^i y^j (Eq. 2)
    z = P.polyval2d(xy[:, 0], xy[:, 1], beta_raw)
    fit = fit_surface(np.column_stack([xy, z]), 4, method=method)
    assert fit.k == 4 and fit.terms == 16 and fit.n_points == 3000 and fit.method == method
    assert fit.r2 == pytest.approx(1.0, abs=1e-12)
    assert fit.holdout_r2 == pytest.approx(1.0, abs=1e-12)
    # QR reads the residual from its factor exactly; the normal equations read it as a difference
    # of squares, whose floor is sqrt(eps) |z| (documented in docs/surface.md)
    assert fit.rmse_m < (1e-9 if method == "qr" else 1e-7 * np.abs(z).max())
    xq, yq = rng.uniform(-2, 4, 500), rng.uniform(1.2, 4.2, 500)  # off the samples
    np.testing.assert_allclose(fit.surface(xq, yq), P.polyval2d(xq, yq, beta_raw), atol=1e-9)
    # and the slope along y, which the planner uses
    np.testing.assert_allclose(fit.surface.dz_dy(xq, yq),
                               P.polyval2d(xq, yq, P.polyder(beta_raw, axis=1)), atol=1e-8)


def test_figures_of_merit_match_a_direct_computation():
    """R^2 (Eq. 26) and RMSE read from the factor equal those from the residuals themselves."""
    xy = lidar_like(20000, seed=2)
    rng = np.random.default_rng(2)
    z = pile_z(xy[:, 0], xy[:, 1]) + 0.015 * rng.standard_normal(len(xy))
    pts = np.column_stack([xy, z])
    for method in ("gram", "qr"):
        fit = fit_surface(pts, 6, method=method)
        res = z - fit.surface(xy[:, 0], xy[:, 1])
        assert fit.rmse_m == pytest.approx(np.sqrt(np.mean(res**2)), rel=1e-9)
        assert fit.r2 == pytest.approx(1 - np.sum(res**2) / np.sum((z - z.mean()) ** 2), rel=1e-12)


def test_same_solution_as_plain_lstsq():
    xy = lidar_like(5000, seed=4)
    z = pile_z(xy[:, 0], xy[:, 1])
    fit = fit_surface(np.column_stack([xy, z]), 6, holdout_fraction=0.0)
    s = fit.surface
    D = prs.tensor_design((xy[:, 0] - s.x_c) / s.x_s, (xy[:, 1] - s.y_c) / s.y_s, 6, basis="monomial")
    beta = np.linalg.lstsq(D, z, rcond=None)[0].reshape(6, 6)
    np.testing.assert_allclose(fit.surface.beta, beta, atol=1e-7)


def test_stable_at_k10_without_warnings():
    xy = lidar_like(60000, seed=5)
    rng = np.random.default_rng(5)
    z = pile_z(xy[:, 0], xy[:, 1]) + 0.02 * rng.standard_normal(len(xy))
    pts = np.column_stack([xy, z])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        g = fit_surface(pts, 10, method="gram")
        q = fit_surface(pts, 10, method="qr")
    assert g.method == "gram" and q.method == "qr"
    assert g.cond < 1e3  # the Legendre basis in scaled coordinates keeps the design well conditioned
    assert np.isfinite(g.surface.beta).all() and np.abs(g.surface.beta).max() < 1e3
    # both solvers agree to far below the noise
    np.testing.assert_allclose(g.surface(xy[:, 0], xy[:, 1]), q.surface(xy[:, 0], xy[:, 1]), atol=1e-8)
    # no wild excursions inside the data's extent
    gx, gy = np.meshgrid(np.linspace(xy[:, 0].min(), xy[:, 0].max(), 60),
                         np.linspace(xy[:, 1].min(), xy[:, 1].max(), 60))
    assert np.abs(g.surface(gx, gy)).max() < 3.0
    assert g.r2 > 0.99


def test_fan_shaped_cloud_is_solved_by_qr():
    """Empty corners leave the high-order terms poorly determined: the safeguard switches to QR."""
    xy = fan(20000, seed=11)
    pts = np.column_stack([xy, pile_z(xy[:, 0], xy[:, 1])])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        f = fit_surface(pts, 10)
    assert f.method == "qr" and f.cond > prs.GRAM_COND_MAX
    assert f.r2 > 0.99 and np.isfinite(f.holdout_r2)
    np.testing.assert_allclose(f.surface(xy[:, 0], xy[:, 1]), pts[:, 2], atol=0.1)


def test_raw_coordinates_would_be_ill_conditioned():
    """Why the fit centres and scales: cond(D) of the raw monomials at k = 10 is beyond float64."""
    xy = lidar_like(5000, seed=6)
    D_raw = prs.tensor_design(xy[:, 0], xy[:, 1], 10, basis="monomial")
    s = prs.scaling(np.column_stack([xy, np.zeros(len(xy))]))
    D_leg = prs.tensor_design((xy[:, 0] - s[0]) / s[1], (xy[:, 1] - s[2]) / s[3], 10)
    assert np.linalg.cond(D_raw) > 1e12 > 1e3 > np.linalg.cond(D_leg)


@pytest.mark.parametrize("k", [1, 2, 5, 10])
def test_gram_from_moments_equals_the_design_gram(k):
    rng = np.random.default_rng(13)
    u, w = rng.uniform(-1, 1, 7000), rng.uniform(-1, 1, 7000) ** 3
    z = np.sin(3 * u) + w
    A = prs.tensor_design(u, w, k, z=z)
    np.testing.assert_allclose(prs._gram_moments(u, w, z, k, block_rows=3000), A.T @ A,
                               rtol=0, atol=1e-12 * np.abs(A.T @ A).max())


def test_gram_falls_back_to_qr_when_unsafe(monkeypatch):
    xy = lidar_like(3000, seed=7)
    pts = np.column_stack([xy, pile_z(xy[:, 0], xy[:, 1])])
    ref = fit_surface(pts, 6, method="gram")
    monkeypatch.setattr(prs, "GRAM_COND_MAX", 1.0)
    fb = fit_surface(pts, 6, method="auto")
    assert ref.method == "gram" and fb.method == "qr"
    np.testing.assert_allclose(fb.surface.beta, ref.surface.beta, atol=1e-8)
    assert fb.holdout_r2 == pytest.approx(ref.holdout_r2, abs=1e-10)


def test_holdout_r2_is_reported_and_exposes_overfitting():
    rng = np.random.default_rng(8)
    xy = rng.uniform([-2, 1.2], [4, 4.2], size=(400, 2))
    z = pile_z(xy[:, 0], xy[:, 1]) + 0.05 * rng.standard_normal(400)
    pts = np.column_stack([xy, z])
    small = fit_surface(pts, 4, holdout_fraction=0.25, seed=1)
    big = fit_surface(pts, 10, holdout_fraction=0.25, seed=1)  # 100 terms on 300 points
    assert small.n_holdout == 100
    assert big.r2 > small.r2  # more terms always fit the training points better ...
    assert big.holdout_r2 < big.r2 - 0.02  # ... but generalise worse
    again = fit_surface(pts, 10, holdout_fraction=0.25, seed=1)
    assert again.holdout_r2 == big.holdout_r2  # seeded split: repeatable
    assert fit_surface(pts, 10, holdout_fraction=0.25, seed=2).holdout_r2 != big.holdout_r2
    none = fit_surface(pts, 4, holdout_fraction=0.0)
    assert np.isnan(none.holdout_r2) and none.n_holdout == 0


def test_grid_search_rule_picks_the_smallest_good_enough_k():
    rng = np.random.default_rng(9)
    xy = rng.uniform([-2, 1.2], [4, 4.2], size=(20000, 2))
    beta_raw = np.zeros((4, 4))
    beta_raw[:, :] = rng.normal(size=(4, 4)) * 0.05
    beta_raw[0, 1], beta_raw[2, 2] = 0.4, 0.05
    z = P.polyval2d(xy[:, 0], xy[:, 1], beta_raw) + 0.01 * rng.standard_normal(len(xy))
    pts = np.column_stack([xy, z])
    g = grid_search(pts, (2, 4, 6, 8, 10), holdout_fraction=0.2, r2_gain_min=0.001)
    assert [f.k for f in g.rows] == [2, 4, 6, 8, 10]
    assert g.chosen_k == 4  # the data is a k = 4 surface: more terms buy nothing on the hold-out
    assert "hold-out R2" in g.rule and "k = 4" in g.rule
    best = max(f.holdout_r2 for f in g.rows)
    assert g.chosen_k == min(f.k for f in g.rows if f.holdout_r2 >= best - 0.001)
    # with no tolerance the rule takes the best hold-out R2
    g0 = grid_search(pts, (2, 4, 6), holdout_fraction=0.2, r2_gain_min=0.0)
    assert g0.chosen.holdout_r2 == max(f.holdout_r2 for f in g0.rows)
    # a large tolerance falls back to the smallest k
    assert grid_search(pts, (2, 4), holdout_fraction=0.2, r2_gain_min=0.5).chosen_k == 2
    d = g.to_dict()
    assert d["chosen_k"] == 4 and len(d["table"]) == 5
    assert Surface.from_dict(d["surface"]).k == 4
    text = g.format_table()
    assert "chosen k = 4" in text and text.count("\n") == 6


def test_rank_deficient_cloud_is_refused():
    rng = np.random.default_rng(10)
    x = rng.choice([-1.0, 0.5, 2.0], size=2000)  # three scan lines: x has only three values
    y = rng.uniform(1.2, 4.2, 2000)
    pts = np.column_stack([x, y, np.sin(y)])
    with pytest.raises(SurfaceError, match=r"scan\.las: the points do not determine a k = 6 surface"):
        fit_surface(pts, 6, source="scan.las")
    assert fit_surface(pts, 3, source="scan.las").r2 > 0.9  # three lines do carry a k = 3 surface


# --- hil surface -------------------------------------------------------------------------------


def test_hil_surface_writes_table_json_and_figures(tmp_path, capsys):
    import json

    from hil.cli import main

    xy = lidar_like(6000, seed=12)
    cloud = tmp_path / "pile.xyz"
    np.savetxt(cloud, np.column_stack([xy, pile_z(xy[:, 0], xy[:, 1])]), fmt="%.4f")
    rig = tmp_path / "rig.toml"
    rig.write_text("[surface]\nk_grid = [2, 4, 6]\n")
    out = tmp_path / "out"
    assert main(["surface", str(cloud), "--rig", str(rig), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "chosen k =" in text and "hold-out R2" in text and str(out / "surface.json") in text
    doc = json.loads((out / "surface.json").read_text())
    assert [r["k"] for r in doc["table"]] == [2, 4, 6] and doc["k_from"] == "rule"
    s = Surface.from_dict(doc["surface"])
    assert s.k == doc["chosen_k"]
    assert np.abs(s(xy[:, 0], xy[:, 1]) - pile_z(xy[:, 0], xy[:, 1])).mean() < 0.1
    for png in ("fig9_surface_residual.png", "fig10_r2_time.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # --k writes that order even when the rule would pick another
    assert main(["surface", str(cloud), "--rig", str(rig), "--k", "3", "--out", str(out), "--no-figures"]) == 0
    doc = json.loads((out / "surface.json").read_text())
    assert doc["k"] == 3 and doc["k_from"] == "--k" and Surface.from_dict(doc["surface"]).k == 3


def test_hil_surface_bad_cloud_exits_2_with_the_reason(tmp_path, capsys):
    from hil.cli import main

    bad = tmp_path / "scan.csv"
    bad.write_text("x,y,z\n1,2,3\n1,nan,3\n")
    assert main(["surface", str(bad), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "scan.csv" in err and "NaN or inf" in err and "Traceback" not in err
