"""Polynomial response surface (PRS) fit of a pile point cloud (Eq. 2-5, 26) and the grid search
over the order k (Section 5.1, Fig. 10).

The model is the full tensor basis of Eq. 2, z = sum_{i,j<k} beta_ij x^i y^j, but it is fitted in
centred, scaled coordinates u = (x - x_c)/x_s, w = (y - y_c)/y_s in [-1, 1] (what `Surface`
stores), because the raw Vandermonde matrix D of Eq. 3 is numerically hopeless at k = 10: its
condition number grows like the ratio of the largest to the smallest monomial, and Eq. 5 squares
it. The least-squares problem of Eq. 4 is solved in one pass over the points, in blocks, without
ever forming D for all points and without inverting D^T D:

* ``method="gram"``: the design is built in the tensor Legendre basis P_i(u) P_j(w), whose columns
  are close to orthogonal on a cloud spread over [-1, 1]^2, so cond(D) stays small (tens to a few
  thousands, measured in docs/surface.md) and squaring it in the normal equations D^T D loses only
  a few digits of float64. D is never formed: a product P_i P_i2 of Legendre polynomials is a short
  Legendre series (exact linearisation), so D^T D is a fixed linear map of the (2k - 1)^2 moments
  sum_p P_a(u_p) P_b(w_p), which one small matrix product per block of points accumulates. The Gram
  matrix is factorised by Cholesky. A safeguard measures cond(D) from the Cholesky factor; above
  ``GRAM_COND_MAX`` (or if Cholesky fails) the fit is redone by ``qr``.
* ``method="qr"``: blocked Householder QR (TSQR): each block of [D | z] is reduced to its R factor,
  the stacked R factors are reduced again. This is as stable as QR of the whole D (no squaring of
  the condition number), at the cost of more arithmetic than a matrix product.
* ``method="auto"`` (default) is ``gram`` with its safeguard.

Either way the solution comes from the small (k^2 + 1)-square factor of the augmented design
[D | z]: the residual sum of squares for any coefficient vector is read from that factor, so the
fit on the training part, its hold-out R^2, and the fit on all points (train + hold-out factors
combined) all come out of the same single pass over the points. The Legendre coefficients are then
converted exactly to the monomial coefficients in (u, w) that `Surface` evaluates.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.polynomial import legendre as L
from scipy.linalg import LinAlgError, cho_factor, cho_solve, lstsq
from threadpoolctl import threadpool_limits

from planner.errors import UserError
from planner.surface import Surface

log = logging.getLogger(__name__)

BLOCK_ROWS = 4096  # rows per QR block: keeps each block of [D | z] in cache (k = 10: 3.3 MB)
MOMENT_BLOCK_ROWS = 16384  # rows per block of the moment sums (2k - 1 Legendre rows each)
GRAM_COND_MAX = 1e6  # cond(D) above this: 1e12 for D^T D would leave < 4 digits; use QR instead
RANK_RCOND = 1e-12  # singular values below this fraction of the largest count as rank loss


class SurfaceError(UserError, ValueError):
    """A cloud that cannot give a surface (too few points, degenerate extent, rank loss)."""


@dataclass(frozen=True)
class SurfaceFit:
    """One PRS fit: the surface and how well it represents the points (Eq. 26)."""

    surface: Surface
    k: int
    r2: float  # Eq. 26 on all points
    rmse_m: float  # root mean square residual on all points
    holdout_r2: float  # Eq. 26 on the held-out points of a fit to the others (nan without hold-out)
    fit_time_s: float  # wall time of fit_surface (both fits and all figures of merit)
    n_points: int
    n_holdout: int = 0
    cond: float = float("nan")  # condition number of the design in the basis that was solved
    method: str = "gram"  # "gram" or "qr", the solver that produced the coefficients

    @property
    def terms(self) -> int:
        return self.k * self.k

    def row(self) -> dict:
        """The figures of merit as a plain dict (the surface.json table)."""
        return {"k": self.k, "terms": self.terms, "r2": self.r2, "holdout_r2": self.holdout_r2,
                "rmse_m": self.rmse_m, "fit_time_s": self.fit_time_s, "n_points": self.n_points,
                "n_holdout": self.n_holdout, "cond": self.cond, "method": self.method}


@dataclass(frozen=True)
class GridResult:
    """The grid search over k (Fig. 10): one fit per k and the order the choice rule picked."""

    fits: tuple[SurfaceFit, ...]
    chosen_k: int
    rule: str  # the choice rule and why it picked chosen_k, in words
    r2_gain_min: float = 0.0
    metric: str = "holdout_r2"

    @property
    def rows(self) -> tuple[SurfaceFit, ...]:
        return self.fits

    @property
    def chosen(self) -> SurfaceFit:
        return next(f for f in self.fits if f.k == self.chosen_k)

    def fit(self, k: int) -> SurfaceFit:
        for f in self.fits:
            if f.k == k:
                return f
        raise KeyError(k)

    def format_table(self) -> str:
        """The table `hil surface` prints."""
        head = f"{'k':>3} {'terms':>5} {'R2':>9} {'hold-out R2':>11} {'RMSE mm':>8} {'fit ms':>8}  solver"
        lines = [head]
        for f in self.fits:
            mark = "  <- chosen" if f.k == self.chosen_k else ""
            lines.append(f"{f.k:>3} {f.terms:>5} {f.r2:>9.5f} {f.holdout_r2:>11.5f} "
                         f"{1e3 * f.rmse_m:>8.1f} {1e3 * f.fit_time_s:>8.1f}  {f.method}{mark}")
        lines.append(f"chosen k = {self.chosen_k}: {self.rule}")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        return {"chosen_k": self.chosen_k, "rule": self.rule, "r2_gain_min": self.r2_gain_min,
                "metric": self.metric, "table": [f.row() for f in self.fits],
                "surface": self.chosen.surface.to_dict()}


# --- basis -------------------------------------------------------------------------------------


def scaling(points: np.ndarray) -> tuple[float, float, float, float]:
    """Centre and half-extent (x_c, x_s, y_c, y_s) that map the cloud's x and y onto [-1, 1]."""
    # 1-D reductions: numpy's axis-0 min/max over a strided (N, 2) view is 40x slower
    x, y = points[:, 0], points[:, 1]
    x_lo, x_hi, y_lo, y_hi = float(x.min()), float(x.max()), float(y.min()), float(y.max())
    return 0.5 * (x_lo + x_hi), 0.5 * (x_hi - x_lo), 0.5 * (y_lo + y_hi), 0.5 * (y_hi - y_lo)


def legendre_columns(a: np.ndarray, k: int) -> np.ndarray:
    """(m, k) matrix of P_0(a) .. P_{k-1}(a) by the three-term recurrence (Bonnet)."""
    V = np.empty((a.size, k))
    V[:, 0] = 1.0
    if k > 1:
        V[:, 1] = a
    for n in range(1, k - 1):
        V[:, n + 1] = ((2 * n + 1) * a * V[:, n] - n * V[:, n - 1]) / (n + 1)
    return V


def legendre_rows(a: np.ndarray, k: int) -> np.ndarray:
    """(k, m) matrix of P_0(a) .. P_{k-1}(a), each row contiguous (the fast layout for the
    recurrence and for the moment products)."""
    V = np.empty((k, a.size))
    V[0] = 1.0
    if k > 1:
        V[1] = a
    t = np.empty(a.size)
    for n in range(1, k - 1):
        np.multiply(a, V[n], out=t)
        t *= (2 * n + 1) / (n + 1)
        np.multiply(V[n - 1], n / (n + 1), out=V[n + 1])
        np.subtract(t, V[n + 1], out=V[n + 1])
    return V


def monomial_columns(a: np.ndarray, k: int) -> np.ndarray:
    """(m, k) Vandermonde matrix 1, a, .. a^{k-1} by repeated multiplication (no pow)."""
    V = np.empty((a.size, k))
    V[:, 0] = 1.0
    for n in range(1, k):
        np.multiply(V[:, n - 1], a, out=V[:, n])
    return V


def tensor_design(u: np.ndarray, w: np.ndarray, k: int, basis: str = "legendre",
                  z: np.ndarray | None = None) -> np.ndarray:
    """Design matrix of Eq. 3 from its tensor structure: the row-wise outer product of the 1-D
    Vandermonde matrices in u and w; column i*k + j multiplies b_i(u) b_j(w). With z given, z is
    appended as a last column ([D | z], the augmented design)."""
    cols = legendre_columns if basis == "legendre" else monomial_columns
    Vu, Vw = cols(u, k), cols(w, k)
    m, n = u.size, k * k
    A = np.empty((m, n + (z is not None)))
    np.multiply(Vu[:, :, None], Vw[:, None, :], out=A[:, :n].reshape(m, k, k))
    if z is not None:
        A[:, n] = z
    return A


def legendre_to_monomial(c: np.ndarray) -> np.ndarray:
    """Coefficients beta[a, b] of u^a w^b equal to sum_ij c[i, j] P_i(u) P_j(w) (exact change of
    basis, the matrices are the power-series coefficients of the Legendre polynomials)."""
    k = c.shape[0]
    C = np.zeros((k, k))
    for i in range(k):
        e = np.zeros(k)
        e[i] = 1.0
        C[: i + 1, i] = L.leg2poly(e)
    return C @ c @ C.T


# --- accumulation over blocks ------------------------------------------------------------------


def _blocks(u, w, z, k, block_rows):
    for s in range(0, u.size, block_rows):
        e = s + block_rows
        yield tensor_design(u[s:e], w[s:e], k, "legendre", z[s:e])


@lru_cache(maxsize=32)
def _linearisation(k: int) -> np.ndarray:
    """L[i, i2, a] with P_i P_i2 = sum_a L[i, i2, a] P_a for i, i2 < k, a < 2k - 1 (the
    Adams-Neumann linearisation; computed with legmul, the coefficients are O(1))."""
    out = np.zeros((k, k, 2 * k - 1))
    eye = np.eye(k)
    for i in range(k):
        for i2 in range(i, k):
            c = L.legmul(eye[i], eye[i2])
            out[i, i2, : c.size] = out[i2, i, : c.size] = c
    return out


def _gram_moments(u, w, z, k, block_rows=MOMENT_BLOCK_ROWS) -> np.ndarray:
    """[D | z]^T [D | z] of the tensor Legendre design from moments, without forming D.

    A Gram entry is sum_p P_i(u) P_j(w) P_i2(u) P_j2(w); each product P_i P_i2 is a short sum of
    Legendre polynomials of degree < 2k - 1, so the whole Gram matrix is a fixed linear map of the
    (2k - 1)^2 moments m[a, b] = sum_p P_a(u_p) P_b(w_p): one (2k-1) x (2k-1) matrix product over
    the points instead of a k^2 x k^2 one (k = 6: 121 against 666 products per point)."""
    m2 = 2 * k - 1
    M = np.zeros((m2, m2))
    Dz = np.zeros((k, k))
    zz = 0.0
    for s in range(0, u.size, block_rows):
        e = s + block_rows
        Vu = legendre_rows(u[s:e], m2)
        Vw = legendre_rows(w[s:e], m2)
        zb = z[s:e]
        M += Vu @ Vw.T
        Dz += Vu[:k] @ (Vw[:k] * zb).T
        zz += float(zb @ zb)
    Lc = _linearisation(k)
    n = k * k
    G = np.empty((n + 1, n + 1))
    G[:n, :n] = np.einsum("ika,jlb,ab->ijkl", Lc, Lc, M, optimize=True).reshape(n, n)
    G[:n, n] = G[n, :n] = Dz.reshape(n)
    G[n, n] = zz
    return G


def _gram(u, w, z, k, block_rows=BLOCK_ROWS) -> np.ndarray:
    """[D | z]^T [D | z] accumulated block by block from the design itself (the reference for
    `_gram_moments`)."""
    n = k * k + 1
    G = np.zeros((n, n))
    for A in _blocks(u, w, z, k, block_rows):
        G += A.T @ A
    return G


def _tsqr(u, w, z, k, block_rows=BLOCK_ROWS) -> np.ndarray:
    """Upper-triangular R with R^T R = [D | z]^T [D | z], by Householder QR of each block and
    once more of the stacked block factors (tall-skinny QR)."""
    n = k * k + 1
    # numpy returns the (min(m, n), n) factor; scipy's mode="r" returns (m, n), mostly zeros
    Rs = [np.linalg.qr(A, mode="r") for A in _blocks(u, w, z, k, block_rows)]
    if not Rs:
        return np.zeros((n, n))
    R = np.linalg.qr(np.vstack(Rs), mode="r")
    if R.shape[0] < n:  # fewer rows than columns: pad to square (rank is checked by the caller)
        R = np.vstack([R, np.zeros((n - R.shape[0], n))])
    return np.triu(R)


def _rss(F: np.ndarray, c: np.ndarray, gram: bool) -> float:
    """Residual sum of squares |z - D c|^2 from the augmented factor F (a Gram matrix or R)."""
    v = np.append(c, -1.0)
    if gram:
        return max(float(v @ F @ v), 0.0)
    return float(np.sum((F @ v) ** 2))


def _solve_gram(G: np.ndarray) -> tuple[np.ndarray, float] | None:
    """Coefficients from the normal equations by Cholesky, with cond(D); None when unsafe."""
    n = G.shape[0] - 1
    A, b = G[:n, :n], G[:n, n]
    try:
        cf = cho_factor(A, lower=False, check_finite=False)
    except LinAlgError:
        return None
    Rc = np.triu(cf[0])
    sv = np.linalg.svd(Rc, compute_uv=False)  # singular values of R = those of D
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")
    if not cond < GRAM_COND_MAX:
        return None
    return cho_solve(cf, b, check_finite=False), cond


def _solve_r(R: np.ndarray, k: int, label: str) -> tuple[np.ndarray, float]:
    """Coefficients from the triangular factor of [D | z] by SVD least squares (rank-revealing)."""
    n = R.shape[0] - 1
    c, _, rank, sv = lstsq(R[:n, :n], R[:n, n], cond=RANK_RCOND, check_finite=False)
    if rank < n:
        raise SurfaceError(f"{label}: the points do not determine a k = {k} surface (rank {rank} of "
                           f"{n} basis terms); the cloud is too sparse or too narrow in x or y for "
                           f"this order, use a smaller k")
    return c, float(sv[0] / sv[-1])


# --- the fit -----------------------------------------------------------------------------------


def _check(points, k: int, label: str) -> np.ndarray:
    P = np.asarray(points, dtype=float)
    if P.ndim != 2 or P.shape[1] != 3:
        raise SurfaceError(f"{label}: expected an (N, 3) array of x, y, z, got shape {P.shape}")
    if k < 1:
        raise SurfaceError(f"{label}: polynomial order k must be at least 1, got {k}")
    n = k * k
    if P.shape[0] < n:
        raise SurfaceError(f"{label}: {P.shape[0]} points are fewer than the k^2 = {n} basis terms "
                           f"of a k = {k} surface")
    if not np.isfinite(P.sum()) and not np.isfinite(P).all():  # the sum is the cheap first look
        bad = int(np.flatnonzero(~np.isfinite(P).all(axis=1))[0])
        raise SurfaceError(f"{label}: point {bad} is not finite (NaN or inf)")
    if k > 1:
        x_c, x_s, y_c, y_s = scaling(P)
        for name, c, s in (("x", x_c, x_s), ("y", y_c, y_s)):
            if not s > 1e-6 * max(1.0, abs(c)):
                raise SurfaceError(f"{label}: the cloud has no extent in {name} ({name} = {c:.6g} m for "
                                   f"every point); a surface z = f(x, y) needs points spread in x and y")
    return P


def fit_surface(points, k: int, holdout_fraction: float = 0.2, seed: int = 0, method: str = "auto",
                source: str | None = None, block_rows: int = BLOCK_ROWS) -> SurfaceFit:
    """Least-squares PRS fit of order k (Eq. 2-4) to an (N, 3) cloud, with R^2 (Eq. 26) and RMSE
    on all points and the R^2 on a random hold-out of ``holdout_fraction`` of the points (fitted
    on the rest; seeded, so repeatable). Raises `SurfaceError` naming ``source`` (a file name) for
    too few points, a degenerate extent or a rank-deficient design. See the module docstring for
    the solver (``method``: "auto", "gram" or "qr")."""
    # The blocks are narrow (k^2 + 1 <= 101 columns): BLAS threads only add synchronisation, and
    # on a loaded computer (the cycle runner, other processes) spinning OpenBLAS threads made the
    # fit 10-25 times slower in measurements (docs/surface.md). One thread is faster and steadier.
    with threadpool_limits(limits=1, user_api="blas"):
        return _fit(points, k, holdout_fraction, seed, method, source, block_rows)


def _fit(points, k, holdout_fraction, seed, method, source, block_rows) -> SurfaceFit:
    label = source or "point cloud"
    if method not in ("auto", "gram", "qr"):
        raise ValueError(f"method must be 'auto', 'gram' or 'qr', not {method!r}")
    if not 0.0 <= holdout_fraction < 1.0:
        raise SurfaceError(f"{label}: holdout_fraction must be in [0, 1), got {holdout_fraction}")
    t0 = time.perf_counter()
    P = _check(points, k, label)
    N, n = P.shape[0], k * k
    if k == 1:
        x_c, y_c = float(P[:, 0].mean()), float(P[:, 1].mean())
        x_s = y_s = 1.0
    else:
        x_c, x_s, y_c, y_s = scaling(P)
    u = (P[:, 0] - x_c) / x_s
    w = (P[:, 1] - y_c) / y_s
    z_mean = float(P[:, 2].mean())
    z = P[:, 2] - z_mean  # centred heights: the constant term stays small, RSS from the factor exact

    n_hold = int(round(holdout_fraction * N))
    if n_hold and N - n_hold < n:
        raise SurfaceError(f"{label}: after holding out {n_hold} points, {N - n_hold} are left for the "
                           f"fit, fewer than the {n} basis terms of k = {k}")
    if n_hold:
        hold = np.zeros(N, dtype=bool)
        hold[np.random.default_rng(seed).choice(N, n_hold, replace=False)] = True
        uwz = np.stack([u, w, z])  # one gather per part instead of three
        parts = [tuple(uwz[:, ~hold]), tuple(uwz[:, hold])]
    else:
        parts = [(u, w, z)]

    used = "qr"
    if method in ("auto", "gram"):
        Gs = [_gram_moments(*p, k) for p in parts]
        G_all = Gs[0] + Gs[1] if n_hold else Gs[0]
        res = _solve_gram(G_all)
        if res is not None:
            used = "gram"
            c_all, cond = res
            rss_all = _rss(G_all, c_all, True)
            holdout_r2 = float("nan")
            if n_hold:
                res_t = _solve_gram(Gs[0])
                if res_t is None:
                    used = "qr"
                else:
                    holdout_r2 = _r2(_rss(Gs[1], res_t[0], True), parts[1][2])
        else:
            log.info("%s: k = %d: normal equations unsafe, refitting by QR", label, k)
    if used == "qr":
        Rs = [_tsqr(*p, k, block_rows) for p in parts]
        R_all = np.linalg.qr(np.vstack(Rs), mode="r") if n_hold else Rs[0]
        c_all, cond = _solve_r(R_all, k, label)
        rss_all = _rss(R_all, c_all, False)
        holdout_r2 = float("nan")
        if n_hold:
            c_t, _ = _solve_r(Rs[0], k, label)
            holdout_r2 = _r2(_rss(Rs[1], c_t, False), parts[1][2])

    beta = legendre_to_monomial(c_all.reshape(k, k))
    beta[0, 0] += z_mean
    surface = Surface(beta, x_c, x_s, y_c, y_s)
    r2 = _r2(rss_all, z)
    fit = SurfaceFit(surface=surface, k=k, r2=r2, rmse_m=float(np.sqrt(rss_all / N)),
                     holdout_r2=holdout_r2, fit_time_s=time.perf_counter() - t0, n_points=N,
                     n_holdout=n_hold, cond=cond, method=used)
    log.debug("%s: k = %d: R2 %.5f, hold-out R2 %.5f, RMSE %.4f m, cond %.3g (%s), %.3f s", label, k,
              fit.r2, fit.holdout_r2, fit.rmse_m, cond, used, fit.fit_time_s)
    return fit


def _r2(rss: float, z: np.ndarray) -> float:
    """Eq. 26: 1 - RSS / total sum of squares about the mean of these z."""
    tss = float(np.sum((z - z.mean()) ** 2))
    return 1.0 - rss / tss if tss > 0 else (1.0 if rss == 0 else float("-inf"))


def grid_search(points, k_grid=(2, 4, 6, 8, 10), holdout_fraction: float = 0.2, r2_gain_min: float = 0.001,
                seed: int = 0, method: str = "auto", source: str | None = None) -> GridResult:
    """Fit every k of ``k_grid`` (Fig. 9/10) and choose one by the rule: the smallest k whose
    hold-out R^2 is within ``r2_gain_min`` of the best hold-out R^2 of the grid (a larger k must
    buy at least that much generalisation to be worth its terms and fit time). Without a hold-out
    (fraction 0) the rule uses the R^2 on all points instead."""
    ks = sorted(set(int(k) for k in k_grid))
    if not ks:
        raise SurfaceError(f"{source or 'point cloud'}: the k grid is empty")
    fits = tuple(fit_surface(points, k, holdout_fraction, seed, method, source) for k in ks)
    metric = "holdout_r2" if holdout_fraction > 0 else "r2"
    score = {f.k: getattr(f, metric) for f in fits}
    best_k = max(ks, key=lambda k: (score[k], -k))
    best = score[best_k]
    chosen = next(k for k in ks if score[k] >= best - r2_gain_min)
    name = "hold-out R2" if metric == "holdout_r2" else "R2"
    rule = (f"the smallest k whose {name} is within {r2_gain_min:g} of the best ({name} {best:.5f} at "
            f"k = {best_k}); k = {chosen} has {score[chosen]:.5f}")
    return GridResult(fits=fits, chosen_k=chosen, rule=rule, r2_gain_min=r2_gain_min, metric=metric)
