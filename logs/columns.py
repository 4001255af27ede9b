"""Columns of a recording kept on disk and read a block at a time, so a report of a long run
holds a few blocks in memory, not its columns.

`SpillColumn` is one float64 column in a temporary file (`SpillDir`): the reader fills it a
chunk at a time (`read_recording(..., spill=True)`), the metrics and figures read it back in
blocks of `BLOCK` samples (`col[i0:i1]`, like an array slice). `Derived` is an elementwise
function of other columns, computed block by block (a power F·v from a force and a speed column).

The helpers below take an array or a column and give the same result for both (the array is
simply one block): `pieces` (columns side by side, a block at a time), `finite_pieces` (the
same, cut to the rows where all are finite), `finite_count`,
`last_finite`, `first_last_finite`, `nan_extrema`, `total`, `dot`, `percentile` and `median`
(exact, numpy's linear method, by narrowing a histogram over a few passes and then selecting
among the few values left), `interp_at` (np.interp at one point) and `cumulative_at` (∫y dt by
the trapezoidal rule up to a time). Each keeps across a block boundary what the next block needs
(the last finite sample, the running sum), so the blocks add up to the whole-column result.
`Diff`, `Interpolated` (np.interp onto a column of times, reading only the stretch of the plan
that brackets each block) and `Rows` are columns computed from others, also a block at a time.
"""

from __future__ import annotations

import math
import os
import tempfile
import weakref
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import numpy as np

BLOCK = 1 << 18  # samples per block read back: 2 MB of float64
SELECT_MAX = 1 << 20  # values gathered in memory for the last step of an exact percentile


class BlockColumn:
    """A column read a block at a time (`col[i0:i1]` gives an array); what `is_spilled` spots."""

    dtype = np.dtype(np.float64)
    n = 0

    def __len__(self) -> int:
        return self.n


class SpillDir:
    """Where the spilled columns of one recording live: files with no name in the temporary
    folder (TMPDIR, or `parent`). The kernel frees each one when its descriptor closes, so a
    report that is killed (SIGKILL, out of memory) leaves nothing behind; `close()` (or garbage
    collection) closes them all."""

    def __init__(self, parent: str | Path | None = None):
        self.path = Path(parent if parent is not None else tempfile.gettempdir())
        self._columns: weakref.WeakSet[SpillColumn] = weakref.WeakSet()

    def column(self, name: str) -> SpillColumn:
        col = SpillColumn(self, name)
        self._columns.add(col)
        return col

    def bytes_on_disk(self) -> int:
        """What the open spilled columns take on disk (their files have no name to list)."""
        return sum(col.bytes_on_disk() for col in list(self._columns))

    def close(self) -> None:
        for col in list(self._columns):
            col.discard()


def _nameless_file(folder: Path) -> int:
    """A descriptor of a new file in folder that has no name (O_TMPFILE where the system has it,
    else created and unlinked at once, which tempfile.TemporaryFile does)."""
    try:
        with tempfile.TemporaryFile(dir=folder, prefix="hil-report-") as f:
            return os.dup(f.fileno())
    except OSError as exc:
        raise OSError(exc.errno, f"{folder}: cannot create a spilled column ({exc.strerror}); set TMPDIR to "
                      "a folder with room (a report spills about 250 bytes per cycle)") from None


class SpillColumn(BlockColumn):
    """One float64 column in a nameless file: `put(start, values)` writes (the rows before `start`
    that were never written read as NaN), `col[i0:i1]` and `col[i]` read back."""

    def __init__(self, spill: SpillDir, name: str = ""):
        self.spill = spill
        self.name = name
        self._fd = _nameless_file(spill.path)
        self._close = weakref.finalize(self, os.close, self._fd)
        self.n = 0

    def discard(self) -> None:
        """Free the file now (a temporary column done with), not when the SpillDir goes."""
        self._close()

    def bytes_on_disk(self) -> int:
        return os.fstat(self._fd).st_size if self._close.alive else 0

    def __repr__(self) -> str:
        return f"SpillColumn({self.name!r}, {self.n} rows)"

    def _write(self, values: np.ndarray, start: int) -> None:
        data = values.tobytes()
        try:
            written = os.pwrite(self._fd, data, start * 8)
        except OSError as exc:
            raise OSError(exc.errno, f"{self.spill.path}: cannot write a spilled column ({exc.strerror}); set TMPDIR to "
                          "a folder with room (a report spills about 250 bytes per cycle)") from None
        if written != len(data):
            raise OSError(f"{self.spill.path}: short write of a spilled column (disk full?)")

    def _fill_nan(self, start: int, end: int) -> None:
        for i0 in range(start, end, BLOCK):
            self._write(np.full(min(BLOCK, end - i0), np.nan), i0)

    def put(self, start: int, values) -> None:
        v = np.asarray(values)
        if v.dtype.kind not in "biuf":  # strings are no measured value: NaN, as the reader does for odd types
            v = np.array([x if isinstance(x, (int, float)) and not isinstance(x, bool) else np.nan for x in v])
        v = np.ascontiguousarray(v, dtype=np.float64)
        if start > self.n:
            self._fill_nan(self.n, start)
        self._write(v, start)
        self.n = max(self.n, start + len(v))

    def extend(self, values) -> None:
        self.put(self.n, values)

    def finish(self, n: int) -> SpillColumn:
        """Pad with NaN to n rows (a field missing from the last messages of its topic)."""
        if n > self.n:
            self._fill_nan(self.n, n)
            self.n = n
        return self

    def __getitem__(self, key):
        if isinstance(key, slice):
            i0, i1, step = key.indices(self.n)
            if step != 1:
                raise ValueError("a spilled column is read in contiguous slices")
            out = np.empty(max(0, i1 - i0))
            if len(out):
                got = os.preadv(self._fd, [out], i0 * 8)
                if got != out.nbytes:
                    raise OSError(f"spilled column {self.name}: short read")
            return out
        i = int(key)
        if i < 0:
            i += self.n
        if not 0 <= i < self.n:
            raise IndexError(i)
        return float(self[i : i + 1][0])


class Derived(BlockColumn):
    """An elementwise function of columns of one length, evaluated a block at a time."""

    def __init__(self, fn: Callable[..., np.ndarray], *cols):
        self.fn, self.cols = fn, cols
        self.n = len(cols[0])

    def __getitem__(self, key):
        if isinstance(key, slice):
            return np.asarray(self.fn(*(c[key] for c in self.cols)), dtype=np.float64)
        return float(self.fn(*(np.asarray([c[key]]) for c in self.cols))[0])


def is_spilled(*cols) -> bool:
    """True if any of cols lives on disk (is read in blocks) rather than in memory."""
    return any(isinstance(c, BlockColumn) for c in cols)


def blocks(n: int, size: int | None = None) -> Iterator[tuple[int, int]]:
    size = size or BLOCK
    for i0 in range(0, n, size):
        yield i0, min(n, i0 + size)


def pieces(*cols, size: int | None = None) -> Iterator[tuple[np.ndarray, ...]]:
    """The columns side by side, a block at a time (an in-memory array is one block)."""
    n = len(cols[0])
    if not is_spilled(*cols):
        yield tuple(np.asarray(c) for c in cols)
        return
    for i0, i1 in blocks(n, size):
        yield tuple(np.asarray(c[i0:i1]) for c in cols)


def finite_pieces(*cols) -> Iterator[tuple[np.ndarray, ...]]:
    """The blocks of cols side by side, each cut to the rows where every column is finite;
    blocks left with no row are skipped."""
    for p in pieces(*cols):
        ok = _finite(p)
        if ok.any():
            yield tuple(x[ok] for x in p)


def finite_count(*cols) -> int:
    return sum(int(np.count_nonzero(_finite(p))) for p in pieces(*cols))


def _finite(p: Sequence[np.ndarray]) -> np.ndarray:
    ok = np.isfinite(p[0])
    for x in p[1:]:
        ok &= np.isfinite(x)
    return ok


def last_finite(x) -> tuple[int, float] | None:
    """(index, value) of the last finite value, None if there is none."""
    n = len(x)
    if not is_spilled(x):
        idx = np.flatnonzero(np.isfinite(x))
        return (int(idx[-1]), float(x[idx[-1]])) if len(idx) else None
    for i0, i1 in reversed(list(blocks(n))):
        b = x[i0:i1]
        idx = np.flatnonzero(np.isfinite(b))
        if len(idx):
            return i0 + int(idx[-1]), float(b[idx[-1]])
    return None


def first_last_finite(x) -> tuple[float, float] | None:
    """(first, last) finite value."""
    first = None
    for (b,) in pieces(x):
        f = b[np.isfinite(b)]
        if len(f):
            first = float(f[0]) if first is None else first
            last = float(f[-1])
    return None if first is None else (first, last)


def nan_extrema(x) -> tuple[float, float] | None:
    """(min, max) of the finite values, None if there are none."""
    lo, hi = math.inf, -math.inf
    for (b,) in pieces(x):
        f = b[np.isfinite(b)]
        if len(f):
            lo, hi = min(lo, float(f.min())), max(hi, float(f.max()))
    return (lo, hi) if lo <= hi else None


def percentile(x, q: float) -> float:
    """np.percentile(x[finite], q) (linear method), exact, in memory bounded by SELECT_MAX values
    whatever the column's length: the two order statistics it needs are found by narrowing a
    value range with histograms (a pass each) until few enough values are left to select from."""
    if not is_spilled(x):
        x = np.asarray(x)
        return float(np.percentile(x[np.isfinite(x)], q))
    n = finite_count(x)
    if n == 0:
        raise ValueError("percentile of no values")
    # numpy's virtual index and interpolation for method="linear" (Hyndman & Fan 7), term for term.
    virtual = (n - 1) * np.true_divide(q, 100)
    lo_rank = int(np.floor(virtual))
    hi_rank = min(lo_rank + 1, n - 1)
    gamma = virtual - np.floor(virtual)
    a, b = np.float64(_order_statistic(x, lo_rank)), np.float64(_order_statistic(x, hi_rank))
    diff = b - a
    return float(b - diff * (1 - gamma) if gamma >= 0.5 else a + diff * gamma)


def _order_statistic(x, rank: int) -> float:
    """The rank-th smallest finite value (0-based)."""
    lo, hi = nan_extrema(x)
    below = 0  # finite values < lo; the rank-th lies in [lo, hi]

    def inside(b):
        return b[(b >= lo) & (b <= hi)]

    while True:
        count = sum(int(np.count_nonzero((b >= lo) & (b <= hi))) for (b,) in pieces(x))
        if lo == hi:
            return lo
        if count <= SELECT_MAX:
            break
        edges = np.linspace(lo, hi, 4097)
        counts = np.zeros(len(edges) - 1, dtype=np.int64)  # [edges[i], edges[i+1]), the last closed
        for (b,) in pieces(x):
            i = np.clip(np.searchsorted(edges, inside(b), side="right") - 1, 0, len(counts) - 1)
            counts += np.bincount(i, minlength=len(counts))
        cum = below + np.cumsum(counts)
        i = int(np.searchsorted(cum, rank, side="right"))
        new_lo = float(edges[i])
        new_hi = hi if i == len(counts) - 1 else float(np.nextafter(edges[i + 1], -np.inf))
        if (new_lo, new_hi) == (lo, hi):
            break  # a few floats apart: no narrower range to find, select among what is left
        lo, hi, below = new_lo, new_hi, int(cum[i - 1]) if i >= 1 else below
    vals = np.concatenate([inside(b) for (b,) in pieces(x)])
    return float(np.partition(vals, rank - below)[rank - below])


def interp_at(t, y, x: float) -> float | None:
    """np.interp(x, t[ok], y[ok]) over the samples where both are finite (t increasing), None
    with fewer than two of them."""
    prev = None  # the last finite sample (t, y) before the current block
    count = 0
    for tb, yb in finite_pieces(t, y):
        count += len(tb)
        j = int(np.searchsorted(tb, x, side="right"))  # tb[:j] <= x < tb[j:]
        if j < len(tb):
            left = (tb[j - 1], yb[j - 1]) if j >= 1 else prev
            if left is not None:
                return float(np.interp(x, [left[0], tb[j]], [left[1], yb[j]]))
            if count >= 2:  # before the first sample: np.interp gives the first value
                return float(yb[0])
        prev = (tb[-1], yb[-1])
    return None if count < 2 else float(prev[1])  # at or beyond the last sample


def cumulative_at(t, y, x: float | None = None) -> tuple[float, float] | None:
    """(t_end, ∫y dt up to t_end) by the trapezoidal rule over the samples where both t and y
    are finite, read at x (np.interp onto the running integral) or, with x None, at the last
    sample. None with fewer than two samples. The running sum adds the increments in order, as
    np.cumsum does, so the blocks give the whole-column figure bit for bit."""
    carry = 0.0
    prev = None  # (t, y, integral) of the last finite sample
    count = 0
    for tb, yb in finite_pieces(t, y):
        if prev is not None:
            tb, yb = np.concatenate([[prev[0]], tb]), np.concatenate([[prev[1]], yb])
        inc = 0.5 * (yb[1:] + yb[:-1]) * np.diff(tb)
        e = np.cumsum(np.concatenate([[carry], inc]))
        count += len(tb) - (prev is not None)
        if x is not None and count >= 2:
            j = int(np.searchsorted(tb, x, side="right"))
            if j < len(tb) and (j >= 1 or prev is None):
                if j == 0:
                    return x, float(e[0])
                return x, float(np.interp(x, tb[j - 1 : j + 1], e[j - 1 : j + 1]))
        carry = float(e[-1])
        prev = (tb[-1], yb[-1], carry)
    if count < 2:
        return None
    return (x if x is not None else float(prev[0])), carry


def median(x) -> float:
    """np.median of the finite values, exact (the mean of the two middle values for an even count)."""
    if not is_spilled(x):
        x = np.asarray(x)
        return float(np.median(x[np.isfinite(x)]))
    n = finite_count(x)
    if n == 0:
        raise ValueError("median of no values")
    if n % 2:
        return _order_statistic(x, n // 2)
    return float(np.mean(np.array([_order_statistic(x, n // 2 - 1), _order_statistic(x, n // 2)])))


def total(x) -> float:
    """Σx over the blocks (float64)."""
    return float(sum(float(np.sum(b)) for (b,) in pieces(x)))


def dot(x, y) -> float:
    """Σ x·y over the blocks."""
    return float(sum(float(np.dot(a, b)) for a, b in pieces(x, y)))


class Diff(BlockColumn):
    """x[i+1] - x[i], read a block at a time (one sample of overlap per read)."""

    def __init__(self, x):
        self.x = x
        self.n = max(0, len(x) - 1)

    def __getitem__(self, key):
        i0, i1, _ = key.indices(self.n)
        return np.diff(self.x[i0 : i1 + 1]) if i1 > i0 else np.empty(0)


class Interpolated(BlockColumn):
    """np.interp(x, tp, yp) read a block at a time, for tp increasing and finite: each read looks
    up the stretch of (tp, yp) that brackets its x by a coarse index (every BLOCK-th tp), so it
    reads a block or two of the plan, not all of it. `x` is a column or a function (i0, i1) ->
    the x values of rows i0..i1."""

    def __init__(self, x, n: int, tp, yp):
        self.x, self.n, self.tp, self.yp = x, n, tp, yp
        self.coarse = np.array([tp[i] for i in range(0, len(tp), BLOCK)]) if len(tp) else np.empty(0)

    def window(self, lo: float, hi: float) -> tuple[np.ndarray, np.ndarray]:
        """(tp, yp) from the last sample <= lo (or the first) to the first sample >= hi (or the last)."""
        b0 = max(0, int(np.searchsorted(self.coarse, lo, side="right")) - 1)
        b1 = int(np.searchsorted(self.coarse, hi, side="left"))
        i0, i1 = b0 * BLOCK, min(len(self.tp), (b1 + 1) * BLOCK + 1)
        return self.tp[i0:i1], self.yp[i0:i1]

    def __getitem__(self, key):
        i0, i1, _ = key.indices(self.n)
        x = self.x(i0, i1) if callable(self.x) else self.x[i0:i1]
        if not len(x):
            return np.empty(0)
        tw, yw = self.window(float(np.min(x)), float(np.max(x)))
        return np.interp(x, tw, yw)


class Rows(BlockColumn):
    """Rows i0..i1 of a column, as a column."""

    def __init__(self, col, i0: int, i1: int):
        self.col, self.i0, self.n = col, i0, i1 - i0

    def __getitem__(self, key):
        a, b, _ = key.indices(self.n)
        return self.col[self.i0 + a : self.i0 + b]


def spill_dir_of(*cols) -> SpillDir:
    """The SpillDir behind the first spilled column among cols (looking through derived ones)."""
    for c in cols:
        if isinstance(c, SpillColumn):
            return c.spill
        inner = [*getattr(c, "cols", ()), *(getattr(c, k, None) for k in ("x", "tp"))]
        inner = [i for i in inner if is_spilled(i)]
        if inner:
            return spill_dir_of(*inner)
    raise TypeError("no spilled column among the arguments")


def spill_blocks(spill: SpillDir, name: str, values_blocks) -> SpillColumn:
    """A new spilled column filled from an iterator of blocks."""
    out = spill.column(name)
    for b in values_blocks:
        out.extend(b)
    return out
