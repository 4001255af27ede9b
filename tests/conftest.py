"""Shared fixtures. `fmu_path`: the ShovelDrive FMU, built once per test session into a temporary
directory by the same function `hil fmu build` uses (fmu.build.build_fmu)."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def fmu_path(tmp_path_factory):
    from fmu.build import build_fmu

    return build_fmu(tmp_path_factory.mktemp("fmu"))
