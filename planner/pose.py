"""Where a scan was taken from: the LiDAR's mounting pose, sensor frame -> machine frame.

A pose is the sensor's position in the machine frame (x lateral to the right, y forward from the
slew axis, z up, ground at z = 0), the sensor's own axis convention, and its mounting angles in
degrees, as an inclinometer and a compass on the machine would read them:

* `axes`: how the sensor labels its axes. "rfu": x right, y forward, z up, like the machine (the
  sample pile); "flu": x forward, y left, z up, the convention of most LiDARs (ROS REP 103:
  Velodyne, Ouster, RoboSense, Livox). The points are first relabelled to machine-aligned axes.
* `roll_deg` about the forward axis (positive: right side down), then `pitch_deg` about the
  lateral axis (positive: looking up; a LiDAR looking down at the pile has a negative pitch),
  then `yaw_deg` about the vertical (positive: turned to the left), all about the machine's axes:

    p_machine = Rz(yaw) Rx(pitch) Ry(roll) A p_sensor + t

(A the relabelling; extrinsic y-x-z, the same matrix as the vehicle's intrinsic yaw-pitch-roll).
The rig's `[lidar]` section is the pose of every scan; a scan file may carry its own pose in a
sidecar `<scan file>.pose.toml` (e.g. `front.ply.pose.toml`) holding a `[lidar]` table with the
same keys, which replaces the rig's pose for that scan (keys it leaves out take their defaults:
0 and "rfu"). docs/scans.md has the figure and worked examples.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydantic import ValidationError

from planner.errors import UserError
from planner.params import LidarPose

SIDECAR_SUFFIX = ".pose.toml"


class PoseError(UserError, ValueError):
    """A pose that cannot be used (malformed sidecar, bad key); the message names file and key."""


@dataclass(frozen=True)
class Pose:
    """A rigid transform sensor -> machine: translation t (m) and rotation R (3 x 3)."""

    translation_m: np.ndarray
    rotation: np.ndarray
    rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    axes: str = "rfu"
    source: str = "rig [lidar]"  # where the pose came from, for summaries
    _identity: bool = field(default=False, repr=False)

    @classmethod
    def from_params(cls, p: LidarPose, source: str = "rig [lidar]") -> Pose:
        t = np.array([p.x_m, p.y_m, p.z_m], dtype=float)
        rpy = (float(p.roll_deg), float(p.pitch_deg), float(p.yaw_deg))
        R = rotation_matrix(*rpy) @ AXES[p.axes]
        ident = not t.any() and not any(rpy) and p.axes == "rfu"
        return cls(t, R, rpy, p.axes, source, ident)

    @property
    def is_identity(self) -> bool:
        return self._identity

    @property
    def origin_m(self) -> np.ndarray:
        """The sensor's position in the machine frame (ranges are measured from it)."""
        return self.translation_m

    def apply(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) sensor-frame points -> machine frame (a copy; the identity returns the input)."""
        if self._identity:
            return points
        return points @ self.rotation.T + self.translation_m

    def inverse_apply(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) machine-frame points -> sensor frame (for tests and the scan generator)."""
        return (np.asarray(points, dtype=float) - self.translation_m) @ self.rotation

    def to_dict(self) -> dict:
        x, y, z = (float(v) for v in self.translation_m)
        r, p, w = self.rpy_deg
        return {"x_m": x, "y_m": y, "z_m": z, "axes": self.axes, "roll_deg": r, "pitch_deg": p,
                "yaw_deg": w, "from": self.source}


# the sensor's axes written in machine-aligned axes (columns: where sensor x, y, z point)
AXES = {
    "rfu": np.eye(3),
    "flu": np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),  # x fwd, y left
}


def rotation_matrix(roll_deg: float, pitch_deg: float, yaw_deg: float) -> np.ndarray:
    """Rz(yaw) Rx(pitch) Ry(roll) in the machine frame: roll about the forward axis y first,
    then pitch about the lateral axis x, then yaw about the vertical z (fixed axes)."""
    a, b, c = (math.radians(v) for v in (roll_deg, pitch_deg, yaw_deg))
    ca, sa, cb, sb, cc, sc = math.cos(a), math.sin(a), math.cos(b), math.sin(b), math.cos(c), math.sin(c)
    Ry = np.array([[ca, 0, sa], [0, 1, 0], [-sa, 0, ca]])  # roll: z towards +x, right side down
    Rx = np.array([[1, 0, 0], [0, cb, -sb], [0, sb, cb]])  # pitch: y towards +z, looking up
    Rz = np.array([[cc, -sc, 0], [sc, cc, 0], [0, 0, 1]])  # yaw: y towards -x, turned left
    return Rz @ Rx @ Ry


def sidecar_path(scan_path: str | Path) -> Path:
    """`front.ply` -> `front.ply.pose.toml`."""
    p = Path(scan_path)
    return p.with_name(p.name + SIDECAR_SUFFIX)


def read_pose(path: str | Path) -> Pose:
    """A pose file: a `[lidar]` table with x_m, y_m, z_m, axes, roll_deg, pitch_deg, yaw_deg
    (missing keys take their defaults). `PoseError` naming the file and the key for anything else."""
    from hil.rig import _format_errors  # the rig's one formatter of validation errors

    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise PoseError(f"{p}: pose file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise PoseError(f"{p}: cannot read the pose file: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise PoseError(f"{p}: not valid TOML: {exc}") from None
    extra = sorted(set(data) - {"lidar"})
    if extra:
        raise PoseError(f"{p}: {extra[0]}: unknown key (a pose file holds one [lidar] table)")
    if not isinstance(data.get("lidar"), dict):
        raise PoseError(f"{p}: lidar: missing table (a pose file holds one [lidar] table with "
                        f"x_m, y_m, z_m, axes, roll_deg, pitch_deg, yaw_deg)")
    try:
        params = LidarPose.model_validate(data["lidar"])
    except ValidationError as exc:
        first = _format_errors(f"{p}: lidar", exc).splitlines()[0]
        raise PoseError(first.replace(": lidar: ", ": lidar.", 1)) from None
    return Pose.from_params(params, source=str(p))


def write_pose(params: LidarPose, path: str | Path) -> Path:
    """Write a pose file (`read_pose` reads it back): a `[lidar]` table of every key."""
    from hil.rig import dump_toml  # the rig's one TOML writer

    p = Path(path)
    p.write_text("# LiDAR mounting pose of the scan beside this file (docs/scans.md)\n"
                 + dump_toml({"lidar": params.model_dump(mode="json")}), encoding="utf-8")
    return p


def pose_for(scan_path: str | Path | None, rig) -> Pose:
    """The pose of one scan: its sidecar if there is one, else the rig's `[lidar]`."""
    if scan_path is not None:
        side = sidecar_path(scan_path)
        if side.is_file():
            return read_pose(side)
    return Pose.from_params(rig.lidar)
