"""Point-cloud readers on small files written by the real libraries, the crop box, and one clear
error naming the file for each kind of bad input."""

from __future__ import annotations

import laspy
import numpy as np
import pytest
from plyfile import PlyData, PlyElement
from pypcd4 import Encoding, PointCloud

from planner.cloud import CloudError, check_points, crop, crop_to_rig, read_cloud, suffixes
from planner.errors import UserError
from planner.prs import SurfaceError, fit_surface


@pytest.fixture
def pts():
    rng = np.random.default_rng(3)
    xy = rng.uniform([-2.0, 1.0], [4.0, 5.0], size=(200, 2))
    z = 0.3 * xy[:, 0] - 0.1 * xy[:, 1] ** 2 + 1.0
    return np.round(np.column_stack([xy, z]), 3)  # mm, so LAS scaling is exact


def test_suffixes_cover_the_formats():
    assert set(suffixes()) == {".las", ".laz", ".ply", ".pcd", ".xyz", ".csv", ".txt", ".npy", ".npz"}


@pytest.mark.parametrize("suffix", [".las", ".laz"])
def test_las_laz(tmp_path, pts, suffix):
    header = laspy.LasHeader(point_format=3, version="1.2")
    header.scales = np.array([0.001, 0.001, 0.001])
    header.offsets = np.array([0.0, 0.0, 0.0])
    las = laspy.LasData(header)
    las.x, las.y, las.z = pts[:, 0], pts[:, 1], pts[:, 2]
    f = tmp_path / f"scan{suffix.upper()}"  # suffix match is case-insensitive
    las.write(f)
    np.testing.assert_allclose(read_cloud(f), pts, atol=1e-9)


@pytest.mark.parametrize("text", [True, False], ids=["ascii", "binary"])
def test_ply(tmp_path, pts, text):
    v = np.empty(len(pts), dtype=[("x", "f8"), ("y", "f8"), ("z", "f8"), ("intensity", "u1")])
    v["x"], v["y"], v["z"], v["intensity"] = pts[:, 0], pts[:, 1], pts[:, 2], 7
    f = tmp_path / "scan.ply"
    PlyData([PlyElement.describe(v, "vertex")], text=text).write(str(f))
    np.testing.assert_allclose(read_cloud(f), pts)


@pytest.mark.parametrize("encoding", [Encoding.ASCII, Encoding.BINARY, Encoding.BINARY_COMPRESSED])
def test_pcd(tmp_path, pts, encoding):
    f = tmp_path / "scan.pcd"
    PointCloud.from_xyz_points(pts.astype(np.float32)).save(f, encoding=encoding)
    np.testing.assert_allclose(read_cloud(f), pts, atol=1e-5)


@pytest.mark.parametrize("suffix,delim,header", [
    (".xyz", " ", None),
    (".txt", "\t", None),
    (".csv", ",", "x,y,z"),
    (".csv", ";", "X;Y;Z;intensity"),
    (".txt", " ", "# exported points\n//X Y Z"),
])
def test_text(tmp_path, pts, suffix, delim, header):
    f = tmp_path / f"scan{suffix}"
    extra = np.full((len(pts), 1), 5.0)
    body = "\n".join(delim.join(f"{v:.3f}" for v in row) for row in np.hstack([pts, extra]))
    f.write_text((header + "\n" if header else "") + body + "\n")
    np.testing.assert_allclose(read_cloud(f), pts)


def test_text_header_picks_columns_by_name(tmp_path, pts):
    f = tmp_path / "scan.csv"
    lines = ["intensity,z,x,y"] + [f"1,{z},{x},{y}" for x, y, z in pts]
    f.write_text("\n".join(lines))
    np.testing.assert_allclose(read_cloud(f), pts)


def test_text_with_a_byte_order_mark(tmp_path, pts):
    """A CSV saved by a spreadsheet starts with a UTF-8 byte-order mark."""
    named = tmp_path / "named.csv"
    named.write_bytes(b"\xef\xbb\xbf" + "\n".join(["z,x,y"] + [f"{z},{x},{y}" for x, y, z in pts]).encode())
    np.testing.assert_allclose(read_cloud(named), pts)
    bare = tmp_path / "bare.csv"
    bare.write_bytes(b"\xef\xbb\xbf" + "\n".join(f"{x},{y},{z}" for x, y, z in pts).encode())
    np.testing.assert_allclose(read_cloud(bare), pts)  # the first point is a point, not a header


def test_npy_npz(tmp_path, pts):
    np.save(tmp_path / "a.npy", pts.astype(np.float32))
    np.testing.assert_allclose(read_cloud(tmp_path / "a.npy"), pts, atol=1e-5)
    rec = np.zeros(len(pts), dtype=[("x", "f8"), ("y", "f8"), ("z", "f8")])
    rec["x"], rec["y"], rec["z"] = pts.T
    np.save(tmp_path / "b.npy", rec)
    np.testing.assert_allclose(read_cloud(tmp_path / "b.npy"), pts)
    np.savez(tmp_path / "c.npz", points=pts, other=np.arange(3))
    np.testing.assert_allclose(read_cloud(tmp_path / "c.npz"), pts)
    np.savez_compressed(tmp_path / "d.npz", x=pts[:, 0], y=pts[:, 1], z=pts[:, 2])
    np.testing.assert_allclose(read_cloud(tmp_path / "d.npz"), pts)


def test_crop_keeps_the_box(pts):
    out = crop(pts, x=(-1.0, 2.0), y=(2.0, 4.0))
    assert 0 < len(out) < len(pts)
    assert out[:, 0].min() >= -1.0 and out[:, 0].max() <= 2.0
    assert out[:, 1].min() >= 2.0 and out[:, 1].max() <= 4.0
    inside = (pts[:, 0] >= -1) & (pts[:, 0] <= 2) & (pts[:, 1] >= 2) & (pts[:, 1] <= 4)
    assert len(out) == inside.sum()
    np.testing.assert_array_equal(crop(pts), pts)


def test_crop_to_rig_empty_box_names_the_extent(pts):
    from hil.rig import load_rig

    far = pts + [0.0, 100.0, 0.0]
    with pytest.raises(CloudError, match=r"scan\.ply: no point inside the crop box.*spans"):
        crop_to_rig(far, load_rig().surface, "scan.ply")


# --- bad input: one CloudError (a UserError) naming the file and the problem -------------------


def _bad(tmp_path, name, content: bytes | str):
    f = tmp_path / name
    f.write_bytes(content if isinstance(content, bytes) else content.encode())
    return f


@pytest.mark.parametrize("name,content,problem", [
    ("empty.xyz", "", "no points"),
    ("comments.csv", "# only a comment\n\n", "no points"),
    ("header_only.csv", "x,y,z\n", "no points"),
    ("nan.csv", "x,y,z\n1,2,3\n1,nan,3\n", "NaN or inf"),
    ("inf.xyz", "1 2 3\n1 2 inf\n", "NaN or inf"),
    ("two_cols.txt", "1 2\n3 4\n", "wrong column count"),
    ("ragged.xyz", "1 2 3\n4 5 6\n7 8\n", "wrong column count at line 3"),
    ("words.csv", "x,y,z\n1,2,3\n1,two,3\n", "line 3: 'two' is not a number"),
    ("garbage.ply", "ply\nformat nonsense 9.9\nend_header\n", "PLY"),
    ("noply.ply", b"\x00\x01binary junk", "PLY"),
    ("garbage.las", b"LASF" + b"\x00" * 50, "LAS"),
    ("garbage.laz", b"not a laz file at all", "LAS"),
    ("garbage.pcd", "# .PCD v0.7\nFIELDS x y\nWHAT is this\n", "PCD"),
    ("garbage.npy", b"\x93NUMPY garbage", ".npy"),
    ("garbage.npz", b"PK not a zip", ".npz"),
    ("scan.e57", "whatever", "unknown point-cloud suffix"),
])
def test_bad_files_raise_one_clear_error(tmp_path, name, content, problem):
    f = _bad(tmp_path, name, content)
    with pytest.raises(CloudError) as ei:
        read_cloud(f)
    msg = str(ei.value)
    assert name in msg and problem in msg
    assert isinstance(ei.value, UserError)


def test_bad_arrays(tmp_path):
    np.save(tmp_path / "empty.npy", np.zeros((0, 3)))
    np.save(tmp_path / "cols.npy", np.zeros((10, 2)))
    np.save(tmp_path / "flat.npy", np.zeros(30))
    np.savez(tmp_path / "keys.npz", a=np.zeros((4, 3)), b=np.zeros((4, 3)))
    for name, problem in [("empty.npy", "no points"), ("cols.npy", "wrong column count"),
                          ("flat.npy", "shape"), ("keys.npz", "arrays: a, b")]:
        with pytest.raises(CloudError, match=rf"{name}.*{problem}"):
            read_cloud(tmp_path / name)


def test_missing_file(tmp_path):
    with pytest.raises(CloudError, match=r"nothere\.ply: no such file"):
        read_cloud(tmp_path / "nothere.ply")


def test_ply_without_xyz(tmp_path):
    v = np.zeros(5, dtype=[("a", "f4"), ("b", "f4")])
    f = tmp_path / "noxyz.ply"
    PlyData([PlyElement.describe(v, "vertex")]).write(str(f))
    with pytest.raises(CloudError, match=r"noxyz\.ply: .*no element with x, y, z"):
        read_cloud(f)


def test_fit_errors_name_the_file(pts):
    with pytest.raises(SurfaceError, match=r"few\.xyz: 20 points are fewer than the k\^2 = 36"):
        fit_surface(pts[:20], 6, source="few.xyz")
    line = pts.copy()
    line[:, 0] = 1.5  # a single scan line: no extent in x
    with pytest.raises(SurfaceError, match=r"line\.xyz: the cloud has no extent in x"):
        fit_surface(line, 4, source="line.xyz")
    with pytest.raises(SurfaceError, match=r"ho\.xyz: after holding out"):
        fit_surface(pts[:40], 6, holdout_fraction=0.5, source="ho.xyz")


def test_check_points_keeps_xyz():
    a = check_points([[1, 2, 3, 9], [4, 5, 6, 9]], "t")
    assert a.shape == (2, 3) and a.dtype == np.float64


# --- property tests: whatever the bytes, the reader returns a clean cloud or one CloudError ------

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_text_lines = st.lists(
    st.one_of(
        st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=32),
                           st.integers(-10**6, 10**6)), min_size=0, max_size=5)
        .map(lambda r: " ".join(str(v) for v in r)),
        st.text(alphabet="xyzXYZ,;#/ \t-.e0123456789abc", max_size=20),
    ),
    max_size=8,
)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(lines=_text_lines, suffix=st.sampled_from([".xyz", ".csv", ".txt"]))
def test_text_reader_never_fails_with_anything_but_cloud_error(tmp_path, lines, suffix):
    f = tmp_path / f"fuzz{suffix}"
    f.write_text("\n".join(lines))
    try:
        pts = read_cloud(f)
    except CloudError as exc:
        assert str(exc).startswith(str(f))
    else:
        assert pts.ndim == 2 and pts.shape[1] == 3 and len(pts) >= 1 and np.isfinite(pts).all()


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.binary(max_size=300), suffix=st.sampled_from([".ply", ".pcd", ".las", ".laz", ".npy", ".npz"]))
def test_binary_readers_turn_garbage_into_cloud_error(tmp_path, data, suffix):
    f = tmp_path / f"fuzz{suffix}"
    f.write_bytes(data)
    try:
        pts = read_cloud(f)
    except CloudError as exc:
        assert str(f) in str(exc)
    else:  # a few bytes can be a valid tiny file (e.g. ascii PLY); then it must be a clean cloud
        assert pts.shape[1] == 3 and np.isfinite(pts).all()


@settings(max_examples=60, deadline=None)
@given(n=st.integers(0, 30), cols=st.integers(1, 5), bad=st.sampled_from([None, np.nan, np.inf, -np.inf]))
def test_check_points_accepts_only_clean_tables(n, cols, bad):
    a = np.arange(n * cols, dtype=float).reshape(n, cols)
    if bad is not None and a.size:
        a.flat[a.size // 2] = bad
    ok = n >= 1 and cols >= 3 and bool(np.isfinite(a[:, :3]).all())
    try:
        out = check_points(a, "t.npy")
    except CloudError as exc:
        assert str(exc).startswith("t.npy: ")
        assert not ok
    else:
        assert ok and out.shape == (n, 3) and np.isfinite(out).all()
