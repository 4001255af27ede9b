"""Case functions for the campaign tests (imported by the campaign's worker processes): the
real case, except for seeds chosen to crash the case's process or hang it."""

from __future__ import annotations

import ctypes
import time

from hil.campaign import execute_case

CRASH_SEED, HANG_SEED = 13, 14


def crash_or_hang(case: dict, case_dir: str, fmu_path: str | None = None) -> dict:
    if case["seed"] == CRASH_SEED:
        ctypes.string_at(0)  # a segfault, as a broken plant would
    if case["seed"] == HANG_SEED:
        time.sleep(3600)
    return execute_case(case, case_dir, fmu_path)
