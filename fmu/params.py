"""The `[fmu]` section of the rig file: settings of the plant that are not physics."""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

from planner.params import NonNeg, Section


class FmuParams(Section):
    internal_step_s: Annotated[float, Field(ge=1e-5, le=0.01)]
    sensor_noise_rpm: NonNeg
    sensor_noise_N: NonNeg
    noise_seed: Annotated[int, Field(ge=0)]
