"""The reconstructed pile surface z = f_s(x, y) (Eq. 2) in centred, scaled coordinates.

The fit (Eq. 3-5) lives in `planner.prs`; this module is the value both the planner and the FMU
parameters use. Coefficients are stored for u = (x - x_c)/x_s, w = (y - y_c)/y_s, so that the
tensor basis u^i w^j stays well conditioned up to k = 10: beta[i, j] multiplies u^i w^j.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.polynomial import polynomial as P


@dataclass(frozen=True)
class Surface:
    beta: np.ndarray  # (k, k): beta[i, j] multiplies u**i * w**j
    x_c: float
    x_s: float
    y_c: float
    y_s: float

    @property
    def k(self) -> int:
        return int(self.beta.shape[0])

    def __call__(self, x, y):
        """Height of the pile in m at (x, y) in m (arrays broadcast)."""
        u = (np.asarray(x, dtype=float) - self.x_c) / self.x_s
        w = (np.asarray(y, dtype=float) - self.y_c) / self.y_s
        u, w = np.broadcast_arrays(u, w)  # polyval2d itself wants equal shapes
        return P.polyval2d(u, w, self.beta)

    def dz_dy(self, x, y):
        """Slope of the pile along y (dimensionless)."""
        u = (np.asarray(x, dtype=float) - self.x_c) / self.x_s
        w = (np.asarray(y, dtype=float) - self.y_c) / self.y_s
        u, w = np.broadcast_arrays(u, w)
        return P.polyval2d(u, w, P.polyder(self.beta, axis=1)) / self.y_s

    def profile(self, x0: float) -> np.ndarray:
        """Coefficients c[j] of the section f_s(x0, y) = sum_j c[j] w**j, w = (y - y_c)/y_s."""
        u0 = (x0 - self.x_c) / self.x_s
        return P.polyval(u0, self.beta)  # polyval over the first axis -> (k,)

    def to_dict(self) -> dict:
        return {"k": self.k, "beta": self.beta.tolist(), "x_c": self.x_c, "x_s": self.x_s,
                "y_c": self.y_c, "y_s": self.y_s}

    @classmethod
    def from_dict(cls, d: dict) -> Surface:
        return cls(np.asarray(d["beta"], dtype=float), float(d["x_c"]), float(d["x_s"]),
                   float(d["y_c"]), float(d["y_s"]))
