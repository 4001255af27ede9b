"""Start pose of the dig: the toe of the reconstructed pile (the paper's "mining initialisation").

The toe is searched on the pile's section in the dig plane, in front of the crowd shaft and within
the dipper's reach at ground level: it is where the steepest tangent of the lower face meets the
ground (the foot of the face). The teeth start there, on the ground or on the pile if the fit
puts the toe above ground.

On the real rig the encoders report the pose the dipper is in; such a fixed start (rig
`dig.start = "fixed"` or `hil plan --start Y,Z`) is accepted only within `dig.toe_tolerance_m` of
the toe, because a dig that starts elsewhere is not the dig the planner's constraints describe.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner.errors import UserError
from planner.geometry import Geometry
from planner.resistance import Section

FACE_FRACTION = 0.6  # [X] the face is looked for below 60 % of the pile height in reach
MIN_FACE_HEIGHT_M = 0.15  # [X] a section lower than this in reach is no pile face (ripples of the fit)
SEARCH_STEP_M = 0.002


class StartPoseError(UserError, ValueError):
    """No toe in reach, or a fixed start pose away from the toe (the message says why)."""


@dataclass(frozen=True)
class StartPose:
    y_m: float
    z_m: float
    source: str  # "toe" or "fixed"
    toe_y_m: float
    toe_z_m: float
    distance_to_toe_m: float


def find_toe(section: Section, geo: Geometry, reach_m: float) -> tuple[float, float]:
    """Toe (y, z) of the pile section, between the crowd shaft and the reach at ground level.

    The face is located at its steepest point below 60 % of the highest point in reach (before
    that point); the toe is where the tangent there meets the ground z = 0, which is robust to
    the small ripples a polynomial fit leaves on the flat ground in front of the pile. The teeth
    start at the toe on the ground (or on the fitted surface if it lies above ground there).
    reach_m is the largest teeth distance from O (r_a + L_d)."""
    below = max(geo.O_z_m, 0.0)
    if reach_m <= below:
        raise StartPoseError(f"the dipper cannot reach the ground: reach {reach_m:.2f} m from the "
                             f"crowd shaft, which is {below:.2f} m high")
    y_far = geo.O_y_m + math.sqrt(reach_m ** 2 - below ** 2)
    y = np.arange(geo.O_y_m, y_far, SEARCH_STEP_M)
    h = section.height_m(y)
    i_top = int(np.argmax(h))
    h_max = float(h[i_top])
    if h_max < MIN_FACE_HEIGHT_M:
        raise StartPoseError(
            f"no pile face in reach in the plane x = {section.plane_x_m:g} m: the surface stays "
            f"below {h_max:.3f} m between y = {y[0]:.2f} and {y[-1]:.2f} m (pile too low or too far)")
    slope = section.slope(y)
    lower = (h < FACE_FRACTION * h_max) & (np.arange(len(y)) < i_top) & (slope > 0)
    if not np.any(lower):
        raise StartPoseError(
            f"the pile already stands {h[0]:.2f} m high at y = {y[0]:.2f} m, under the crowd shaft: "
            f"no toe in front of the shovel in the plane x = {section.plane_x_m:g} m (pile too close)")
    i = int(np.argmax(np.where(lower, slope, -np.inf)))
    toe_y = float(y[i] - h[i] / slope[i])
    if toe_y < geo.O_y_m:
        raise StartPoseError(
            f"the toe of the pile lies at y = {toe_y:.2f} m, behind the crowd shaft at y = "
            f"{geo.O_y_m:.2f} m: the pile is too close to the shovel to dig")
    return toe_y, max(float(section.height_m(toe_y)), 0.0)


def start_pose(section: Section, geo: Geometry, reach_m: float, fixed_yz_m=None,
               tolerance_m: float = 0.1) -> StartPose:
    """The toe, or a fixed pose checked against it (StartPoseError if farther than tolerance)."""
    toe_y, toe_z = find_toe(section, geo, reach_m)
    if fixed_yz_m is None:
        return StartPose(toe_y, toe_z, "toe", toe_y, toe_z, 0.0)
    y, z = float(fixed_yz_m[0]), float(fixed_yz_m[1])
    if not (math.isfinite(y) and math.isfinite(z)):
        raise StartPoseError(f"start pose (y={y} m, z={z} m): the coordinates must be finite numbers")
    d = math.hypot(y - toe_y, z - toe_z)
    if d > tolerance_m:
        raise StartPoseError(
            f"start pose (y={y:.3f} m, z={z:.3f} m) is {d:.3f} m from the toe of the pile at "
            f"(y={toe_y:.3f} m, z={toe_z:.3f} m), more than dig.toe_tolerance_m = {tolerance_m:g} m: "
            "move the dipper to the toe (the paper's mining initialisation pose) or start from the toe")
    return StartPose(y, z, "fixed", toe_y, toe_z, d)
