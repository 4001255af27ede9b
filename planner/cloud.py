"""Point-cloud input: readers chosen by file suffix, the crop box, the bundled sample pile.

Every reader returns an (N, 3) float64 array of x, y, z in metres (the rig frame: x lateral, y
forward from the slew axis, z up). Binary formats go through well-kept libraries: laspy (+ lazrs
for LAZ), plyfile, pypcd4; text and numpy files through numpy. Anything wrong with a file (missing,
unknown suffix, unreadable header, wrong column count, no points, NaN/inf) raises `CloudError`
naming the file and the problem; the `hil` command line prints it and exits 2.

| suffix | format | columns used |
|---|---|---|
| .las .laz | ASPRS LAS 1.0-1.4, LAZ (laspy, lazrs) | scaled X, Y, Z |
| .ply | PLY ascii / binary (plyfile) | vertex x, y, z |
| .pcd | PCL PCD ascii / binary / binary_compressed (pypcd4) | x, y, z |
| .xyz .csv .txt | delimited text (comma, semicolon, tab or spaces), optional header | x, y, z by header name, else the first three |
| .npy | (N, >=3) array or a structured array with x, y, z fields | first three / x, y, z |
| .npz | an array named points, xyz or cloud; or arrays x, y, z; or a single array | as .npy |
"""

from __future__ import annotations

import logging
import re
from collections.abc import Callable
from importlib import resources
from pathlib import Path

import numpy as np

from planner.errors import UserError

log = logging.getLogger(__name__)

SAMPLE_PILE = "sample_pile.ply"


class CloudError(UserError, ValueError):
    """A point-cloud file that cannot be used; the message names the file and the problem."""


_READERS: dict[str, Callable[[Path], np.ndarray]] = {}


def _reader(*suffixes: str):
    def deco(fn):
        for s in suffixes:
            _READERS[s] = fn
        return fn

    return deco


def suffixes() -> list[str]:
    """The file suffixes `read_cloud` understands."""
    return sorted(_READERS)


def read_cloud(path) -> np.ndarray:
    """Read a point cloud; the reader is chosen by the file suffix (case-insensitive).

    Returns an (N, 3) float64 array of x, y, z in m with N >= 1 and every value finite."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in _READERS:
        raise CloudError(f"{p}: unknown point-cloud suffix {p.suffix or '(none)'!r}; "
                         f"use one of {', '.join(suffixes())}")
    if not p.is_file():
        raise CloudError(f"{p}: no such file")
    try:
        pts = _READERS[suffix](p)
    except CloudError:
        raise
    except (OSError, UnicodeDecodeError) as exc:
        raise CloudError(f"{p}: cannot read the file: {exc}") from exc
    except Exception as exc:  # a library's failure on malformed bytes (EOFError, struct.error, ...)
        raise CloudError(f"{p}: cannot read the {suffix} file: {type(exc).__name__}: {_short(exc)}") from exc
    out = check_points(pts, str(p))
    log.info("%s: %d points", p, out.shape[0])
    return out


def check_points(points, source: str = "point cloud") -> np.ndarray:
    """Validate a cloud: an (N, >=3) numeric array, N >= 1, every value finite. Returns the
    (N, 3) float64 x, y, z columns or raises `CloudError` naming ``source``."""
    try:
        a = np.asarray(points, dtype=float)
    except (TypeError, ValueError) as exc:
        raise CloudError(f"{source}: the values are not numbers ({exc})") from exc
    if a.ndim != 2:
        raise CloudError(f"{source}: expected a table of points (N rows of x, y, z), got an array of "
                         f"shape {a.shape}")
    if a.shape[0] == 0:
        raise CloudError(f"{source}: the file contains no points")
    if a.shape[1] < 3:
        raise CloudError(f"{source}: wrong column count: {a.shape[1]} column(s), need at least 3 "
                         f"(x, y, z)")
    a = np.ascontiguousarray(a[:, :3])
    finite = np.isfinite(a).all(axis=1)
    if not finite.all():
        bad = np.flatnonzero(~finite)
        raise CloudError(f"{source}: {bad.size} point(s) with NaN or inf coordinates, the first is "
                         f"point {bad[0]} {a[bad[0]].tolist()}; remove them before fitting")
    return a


def crop(points: np.ndarray, x=None, y=None, z=None) -> np.ndarray:
    """The points inside the box lo <= coordinate <= hi for each given (lo, hi) pair (the paper
    keeps x in [-2, 4], Section 5.1); None leaves that axis open."""
    P = np.asarray(points)
    keep = np.ones(P.shape[0], dtype=bool)
    for axis, box in enumerate((x, y, z)):
        if box is not None:
            lo, hi = box
            keep &= (P[:, axis] >= lo) & (P[:, axis] <= hi)
    return P[keep]


def crop_to_rig(points: np.ndarray, surface_params, source: str = "point cloud") -> np.ndarray:
    """Crop by the rig's [surface] box (crop_x_m, crop_y_m, crop_z_m); `CloudError` if the box
    leaves no point, with the cloud's own extent so the user can fix the box."""
    sp = surface_params
    out = crop(points, sp.crop_x_m, sp.crop_y_m, sp.crop_z_m)
    if out.shape[0] == 0:
        lo, hi = points.min(axis=0), points.max(axis=0)
        raise CloudError(
            f"{source}: no point inside the crop box x {list(sp.crop_x_m)}, y {list(sp.crop_y_m)}, "
            f"z {list(sp.crop_z_m)} m; the cloud spans x [{lo[0]:.2f}, {hi[0]:.2f}], "
            f"y [{lo[1]:.2f}, {hi[1]:.2f}], z [{lo[2]:.2f}, {hi[2]:.2f}] (rig [surface] crop_*_m)")
    return out


def sample_pile_path() -> Path:
    """The bundled sample pile (binary PLY written by `python -m planner.sample_pile`)."""
    return Path(str(resources.files("planner").joinpath("data", SAMPLE_PILE)))


def load_sample_pile() -> np.ndarray:
    """The bundled sample pile as an (N, 3) float64 array (uncropped)."""
    return read_cloud(sample_pile_path())


# --- readers -----------------------------------------------------------------------------------


@_reader(".las", ".laz")
def _read_las(path: Path) -> np.ndarray:
    import laspy

    try:
        las = laspy.read(path)
    except Exception as exc:  # laspy raises its own and struct/value errors on a bad header
        raise CloudError(f"{path}: cannot read the LAS/LAZ file (unreadable header or data): {_short(exc)}") from exc
    return np.column_stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)])


@_reader(".ply")
def _read_ply(path: Path) -> np.ndarray:
    from plyfile import PlyData

    try:
        ply = PlyData.read(str(path))
    except Exception as exc:  # PlyHeaderParseError, PlyElementParseError, ValueError on bad data
        raise CloudError(f"{path}: cannot read the PLY file (unreadable header or data): {_short(exc)}") from exc
    for el in sorted(ply.elements, key=lambda e: e.name != "vertex"):
        names = {p.name for p in el.properties}
        if {"x", "y", "z"} <= names:
            d = el.data
            return np.column_stack([d["x"], d["y"], d["z"]]).astype(float)
    have = ", ".join(f"{e.name}({', '.join(p.name for p in e.properties)})" for e in ply.elements)
    raise CloudError(f"{path}: the PLY file has no element with x, y, z properties (has {have or 'none'})")


@_reader(".pcd")
def _read_pcd(path: Path) -> np.ndarray:
    from pypcd4 import PointCloud

    try:
        pc = PointCloud.from_path(path)
    except Exception as exc:  # pypcd4 raises assorted errors on a bad header
        raise CloudError(f"{path}: cannot read the PCD file (unreadable header or data): {_short(exc)}") from exc
    fields = tuple(pc.fields)
    if not {"x", "y", "z"} <= set(fields):
        raise CloudError(f"{path}: the PCD file has no x, y, z fields (fields: {', '.join(fields)})")
    return np.asarray(pc.numpy(("x", "y", "z")), dtype=float).reshape(-1, 3)


_NUM = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$|^[+-]?(nan|inf|infinity)$", re.IGNORECASE)


@_reader(".xyz", ".csv", ".txt")
def _read_text(path: Path) -> np.ndarray:
    # utf-8-sig: a spreadsheet's byte-order mark would hide the header's first name (or make the
    # first row of numbers look like a header)
    with open(path, encoding="utf-8-sig") as fh:
        lines = fh.read().splitlines()
    body = [(i, ln) for i, ln in enumerate(lines) if ln.strip() and not ln.lstrip().startswith(("#", "//"))]
    if not body:
        raise CloudError(f"{path}: the file contains no points")
    first = body[0][1]
    delim = next((d for d in (",", ";", "\t") if d in first), None)

    def split(ln: str) -> list[str]:
        return [f.strip() for f in (ln.split(delim) if delim else ln.split())]

    cols = [0, 1, 2]
    head = split(first)
    if not all(_NUM.match(f) for f in head):
        names = [f.lower().lstrip("/").strip("\"' ") for f in head]
        if {"x", "y", "z"} <= set(names):
            cols = [names.index("x"), names.index("y"), names.index("z")]
        elif len(head) < 3:
            raise CloudError(f"{path}: wrong column count: the header {first.strip()!r} has "
                             f"{len(head)} column(s), need at least 3 (x, y, z)")
        body = body[1:]
        if not body:
            raise CloudError(f"{path}: the file contains no points (only a header)")
    width = len(split(body[0][1]))
    if width < 3:
        raise CloudError(f"{path}: wrong column count: line {body[0][0] + 1} has {width} column(s), "
                         f"need at least 3 (x, y, z)")
    if max(cols) >= width:
        raise CloudError(f"{path}: wrong column count: the header names column {max(cols) + 1} but "
                         f"line {body[0][0] + 1} has {width}")
    rows = [ln.replace(delim, " ") for _, ln in body] if delim else [ln for _, ln in body]
    try:
        data = np.loadtxt(rows, ndmin=2)
    except ValueError as exc:
        raise CloudError(f"{path}: {_bad_line(body, split, width) or 'cannot parse the numbers'}") from exc
    return data[:, cols]


def _bad_line(body, split, width) -> str | None:
    """What is wrong with the first bad line (1-based line number), for the message."""
    for i, ln in body:
        f = split(ln)
        if len(f) != width:
            return (f"wrong column count at line {i + 1}: {len(f)} column(s) where the first line of "
                    f"numbers has {width}")
        bad = next((v for v in f if not _NUM.match(v)), None)
        if bad is not None:
            return f"line {i + 1}: {bad!r} is not a number"
    return None


def _short(exc: Exception) -> str:
    """A one-line reason from a library exception (pydantic-style errors condensed)."""
    errors = getattr(exc, "errors", None)
    if callable(errors):
        try:
            items = errors()
            return "; ".join(f"{'.'.join(map(str, e.get('loc', ())))}: {e.get('msg', '')}" for e in items)
        except Exception:  # not a pydantic error after all
            pass
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def _from_array(a: np.ndarray, path: Path) -> np.ndarray:
    if a.dtype.names:
        names = {n.lower(): n for n in a.dtype.names}
        if not {"x", "y", "z"} <= set(names):
            raise CloudError(f"{path}: the structured array has no x, y, z fields "
                             f"(fields: {', '.join(a.dtype.names)})")
        return np.column_stack([a[names[c]] for c in "xyz"]).astype(float)
    if a.ndim != 2:
        raise CloudError(f"{path}: expected an (N, 3) array of x, y, z, got shape {a.shape}")
    if a.shape[1] < 3:
        raise CloudError(f"{path}: wrong column count: the array has {a.shape[1]} column(s), need at "
                         f"least 3 (x, y, z)")
    if not np.issubdtype(a.dtype, np.number):
        raise CloudError(f"{path}: the array holds {a.dtype}, not numbers")
    return a


@_reader(".npy")
def _read_npy(path: Path) -> np.ndarray:
    try:
        a = np.load(path, allow_pickle=False)
    except (ValueError, EOFError) as exc:
        raise CloudError(f"{path}: cannot read the .npy file (unreadable header, or it holds Python "
                         f"objects): {exc}") from exc
    return _from_array(a, path)


@_reader(".npz")
def _read_npz(path: Path) -> np.ndarray:
    try:
        with np.load(path, allow_pickle=False) as z:
            keys = list(z.keys())
            for name in ("points", "xyz", "cloud"):
                if name in keys:
                    return _from_array(z[name], path)
            if {"x", "y", "z"} <= set(keys):
                return np.column_stack([np.ravel(z[c]) for c in "xyz"]).astype(float)
            if len(keys) == 1:
                return _from_array(z[keys[0]], path)
    except CloudError:
        raise
    except (ValueError, OSError) as exc:
        raise CloudError(f"{path}: cannot read the .npz file: {exc}") from exc
    except Exception as exc:  # zipfile.BadZipFile and friends
        raise CloudError(f"{path}: cannot read the .npz file (not a valid archive): {exc}") from exc
    raise CloudError(f"{path}: the .npz file has no array named points, xyz or cloud, nor x, y, z "
                     f"(arrays: {', '.join(keys) or 'none'})")
