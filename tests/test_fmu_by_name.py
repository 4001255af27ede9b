"""The C model reads its parameters by name (the generated value references), never by their
position in the variable table: an FMU built from a table whose rows are in another order must
behave bit for bit like the normal one."""

from __future__ import annotations

import numpy as np
import pytest

import fmu.variables as fv
from fmu.build import build_fmu
from fmu.plant import ShovelPlant
from hil.rig import parse_rig
from planner.surface import Surface

# every drive parameter distinct between the drives and from its neighbours in the table, so a
# row read in place of another changes the response
RIG = parse_rig("""
[plant]
set = "machine"
[drives.hoist]
current_lag_s = 0.002
analog_filter_s = 0.012
speed_loop_bandwidth_rad_s = 45.0
ramp_rpm_s = 2500.0
coulomb_friction_Nm = 0.9
[drives.crowd]
current_lag_s = 0.005
analog_filter_s = 0.001
speed_loop_bandwidth_rad_s = 70.0
ramp_rpm_s = 4000.0
viscous_friction_Nms = 0.004
""")
FACE = Surface(np.array([[0.05, 1.2], [0.0, 0.0]]), 0.0, 1.0, 2.3, 1.0)


def _run(path):
    n = 300
    t = np.arange(n) * 0.01
    with ShovelPlant(path, RIG, surface=FACE, step_s=0.01) as p:
        out = p.run(np.where(t > 0.1, 7.0, 0.0), np.where(t > 0.3, 6.0, 0.0),
                    names=("hoist_speed_rpm", "crowd_speed_rpm", "hoist_force_N", "crowd_force_N", "hoist_torque_Nm",
                     "crowd_torque_Nm", "volume_m3", "hoist_electrical_energy_J", "status_word"))
    return out


@pytest.mark.parametrize("permute", ["reverse", "swap_lag_and_filter"])
def test_swapped_parameter_rows_change_nothing(fmu_path, tmp_path, monkeypatch, permute):
    rows = list(fv.RIG_REAL_PARAMS)
    if permute == "reverse":
        rows.reverse()
    else:  # the two rows the issue found swapped silently: current-loop lag and analog filter
        names = [r[0] for r in rows]
        for d in ("hoist", "crowd"):
            i, j = names.index(f"{d}_current_lag_s"), names.index(f"{d}_analog_filter_s")
            rows[i], rows[j] = rows[j], rows[i]
    monkeypatch.setattr(fv, "RIG_REAL_PARAMS", rows)
    permuted = build_fmu(tmp_path)
    assert [v.name for v in fv.variable_table() if v.causality == "parameter"][:len(rows)] == [r[0] for r in rows]
    monkeypatch.undo()
    normal, other = _run(fmu_path), _run(permuted)
    assert np.abs(normal["hoist_speed_rpm"]).max() > 100.0  # the drives moved
    for name in normal:
        np.testing.assert_array_equal(other[name], normal[name], err_msg=name)


def test_the_response_depends_on_the_parameters_compared(fmu_path):
    # the check above can fail: exchanging the two values themselves changes the response
    base = _run(fmu_path)
    with ShovelPlant(fmu_path, RIG, surface=FACE, step_s=0.01,
                     parameters={"hoist_current_lag_s": 0.012, "hoist_analog_filter_s": 0.002}) as p:
        t = np.arange(300) * 0.01
        swapped = p.run(np.where(t > 0.1, 7.0, 0.0), np.where(t > 0.3, 6.0, 0.0), names=("hoist_speed_rpm",))
    assert np.abs(swapped["hoist_speed_rpm"] - base["hoist_speed_rpm"]).max() > 1.0
