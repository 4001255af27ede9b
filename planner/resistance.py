"""Digging resistance and loaded volume (Eq. 11) on the section of the pile in the dig plane.

The dig is planned in the vertical plane x = plane_x_m, so the surface reduces to its section
z = f_s(plane_x, y), a polynomial in w = (y - y_c)/y_s (`Surface.profile`).

Resistance ([X], docs/equations.md): specific cutting resistance F_t = K1 * b * h *
tanh(|v_teeth| / v_smooth), h = (f_s - z_teeth)+ the cut depth, and F_n = psi * F_t. F_t acts
along -e_theta at the teeth, F_n along -e_r (the handle frame Eq. 10 uses). The tanh keeps the
force continuous where the teeth start and stop.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.polynomial import polynomial as P

from planner.params import Material
from planner.surface import Surface


@dataclass(frozen=True)
class Section:
    """The pile's section z = f_s(x0, y) as a polynomial in w = (y - y_c)/y_s."""

    coef: np.ndarray
    y_c: float
    y_s: float
    plane_x_m: float

    @classmethod
    def of(cls, surface: Surface, plane_x_m: float) -> Section:
        return cls(np.asarray(surface.profile(plane_x_m), dtype=float), surface.y_c, surface.y_s,
                   float(plane_x_m))

    def height_m(self, y_m):
        """Pile height f_s(x0, y) in m (Horner's rule as numpy's polyval, without its checks:
        the optimiser calls this at every evaluation)."""
        w = (np.asarray(y_m, dtype=float) - self.y_c) / self.y_s
        c = self.coef
        out = c[-1] + 0.0 * w
        for ci in c[-2::-1]:
            out = ci + out * w
        return out

    def slope(self, y_m):
        """df_s/dy along the section (dimensionless)."""
        return P.polyval((np.asarray(y_m, dtype=float) - self.y_c) / self.y_s,
                         P.polyder(self.coef)) / self.y_s


def cut_depth_m(section: Section, y_m, z_m):
    """h = (f_s(x0, y) - z)+, the material above the teeth (m)."""
    return np.maximum(section.height_m(y_m) - z_m, 0.0)


def resistance_N(depth_m, teeth_speed_m_s, material: Material):
    """Tangential and normal digging resistance (F_t, F_n) in N.

    F_t = K1 * b * h * tanh(|v| / v_smooth), F_n = psi * F_t."""
    F_t = material.K1_Pa * material.dipper_width_m * depth_m * np.tanh(
        np.abs(teeth_speed_m_s) / material.v_smooth_m_s)
    return F_t, material.psi * F_t


def loaded_volume_m3(t_s, depth_m, vy_m_s, width_m: float):
    """Eq. 11 in the dig plane: V(t) = b * int_0^t (f_s - z)+ * y_dot dtau while y_dot > 0.

    The 2-D form of the surface integral: the dipper, b wide, takes in the material above the
    teeth as they advance; a retreating dipper takes in nothing. Trapezoidal rule; returns the
    cumulative volume (m^3), V(0) = 0."""
    q = width_m * depth_m * np.maximum(vy_m_s, 0.0)
    dV = 0.5 * (q[1:] + q[:-1]) * np.diff(t_s)
    out = np.empty_like(q)
    out[0] = 0.0
    np.cumsum(dV, out=out[1:])
    return out
