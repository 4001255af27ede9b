"""The `[comparison]` section: pass/fail limits of a planned-versus-actual comparison."""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

from planner.params import Pos, Section


class Comparison(Section):
    speed_rmse_pct_max: Pos
    force_rmse_pct_max: Pos
    speed_lag_s_max: Pos
    fill_factor_error_max: Pos
    timing_p99_lateness_s_max: Pos
    overruns_max: Annotated[int, Field(ge=0)]
