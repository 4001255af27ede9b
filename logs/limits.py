"""The `[comparison]` section: pass/fail limits of a planned-versus-actual comparison.

Each limit bounds one metric of `logs.compare` (the metric names are listed in
docs/recording.md). A scenario may override any of them; the runner then passes the merged
`Comparison` to `compare_run`.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

from planner.params import Pos, Section


class Comparison(Section):
    speed_rmse_pct_max: Pos  # RMSE of each motor speed, % of its planned peak
    force_rmse_pct_max: Pos  # RMSE of each force, % of its planned peak
    speed_lag_s_max: Pos  # |lag| of actual behind planned motor speed (cross-correlation)
    fill_factor_error_max: Pos  # |actual - planned| fill factor (a fraction)
    timing_p99_lateness_s_max: Pos  # p99 of the cycle lateness
    overruns_pct_max: Annotated[float, Field(ge=0, le=100)]  # % of cycles whose work ran into the next cycle
    # Defaults keep partial rig files written before these keys existed usable.
    energy_error_pct_max: Pos = 25.0  # |actual - planned| total mechanical energy, % of |planned|
    error_events_max: Annotated[int, Field(ge=0)] = 0  # /events at level "error" (faults, trips)
