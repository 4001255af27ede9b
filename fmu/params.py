"""The rig's `[fmu]` and `[plant]` sections: settings of the plant that the planner does not read.

`[plant]` names the plant set (`machine` or `ideal`, docs/fmu.md) and holds the machine's
material physics that the planner's model leaves out: the resistance law of its own, dipper
filling, heaped capacity and spill, where the load sits, boulders, and what the bench's force
readings are. The `ideal` set switches every one of them off (fmu.variables.ideal_overrides).
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from logs.limits import Comparison
from planner.params import NonNeg, Pos, Section


class FmuParams(Section):
    internal_step_s: Annotated[float, Field(ge=1e-5, le=0.01)]
    sensor_noise_rpm: NonNeg
    sensor_noise_N: NonNeg
    noise_seed: Annotated[int, Field(ge=0)]


class IdealLimits(Section):
    """Comparison limits that replace `[comparison]`'s when the plant set is `ideal`."""

    speed_rmse_pct_max: Pos | None = None
    force_rmse_pct_max: Pos | None = None
    speed_lag_s_max: Pos | None = None
    fill_factor_error_max: Pos | None = None
    energy_error_pct_max: Pos | None = None


class PlantParams(Section):
    set: Literal["machine", "ideal"] = "machine"
    resistance_law: Literal["planner", "machine"] = "machine"
    resistance_depth_exponent: Annotated[float, Field(ge=1.0, le=2.0)] = 1.35
    resistance_reference_depth_m: Pos = 0.10
    resistance_angle_coeff_per_deg: Annotated[float, Field(ge=0.0, le=0.05)] = 0.0075
    resistance_reference_angle_deg: Annotated[float, Field(ge=0.0, le=90.0)] = 45.0
    resistance_inertia_factor: Annotated[float, Field(ge=0.0, le=10.0)] = 1.0
    fill_efficiency: Annotated[float, Field(gt=0.0, le=1.0)] = 1.0
    fill_hindrance_exponent: Annotated[float, Field(ge=0.0, le=20.0)] = 0.0
    heap_factor: Annotated[float, Field(ge=1.0, le=3.0)] = 1.25
    spill_time_s: NonNeg = 0.0
    spill_elevation_deg: Annotated[float, Field(ge=-90.0, le=90.0)] = -30.0
    heaped_elevation_deg: Annotated[float, Field(ge=-90.0, le=90.0)] = 0.0
    load_start_frac: Annotated[float, Field(ge=0.0, le=1.0)] = 0.0
    load_end_frac: Annotated[float, Field(ge=0.0, le=1.0)] = 1.0
    boulder_count: Annotated[int, Field(ge=0, le=16)] = 0
    boulder_radius_m: Pos = 0.06
    boulder_factor: Annotated[float, Field(ge=1.0, le=20.0)] = 3.0
    boulder_depth_m: NonNeg = 0.25
    boulder_y_m: tuple[float, float] = (2.0, 3.2)
    boulder_seed: Annotated[int, Field(ge=0)] = 3
    boulders_from_scan: bool = True
    boulder_scan_height_m: Pos = 0.04
    boulder_scan_window_m: Pos = 0.8
    force_measurement: Literal["load_cell", "torque"] = "load_cell"
    ideal_limits: IdealLimits = IdealLimits()

    @model_validator(mode="after")
    def _order(self):
        if not self.load_start_frac < self.load_end_frac:
            raise ValueError("load_start_frac must be below load_end_frac")
        if not self.spill_elevation_deg < self.heaped_elevation_deg:
            raise ValueError("spill_elevation_deg must be below heaped_elevation_deg")
        if not self.boulder_y_m[0] <= self.boulder_y_m[1]:
            raise ValueError("boulder_y_m: lower end above the upper end")
        return self

    def comparison(self, base: Comparison) -> Comparison:
        """The comparison limits of this plant set: `base` ([comparison]) for `machine`, with
        `ideal_limits` laid over it for `ideal`."""
        if self.set != "ideal":
            return base
        over = {k: v for k, v in self.ideal_limits.model_dump().items() if v is not None}
        return base.model_copy(update=over)
