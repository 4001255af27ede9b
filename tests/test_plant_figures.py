"""docs/deviations.md's plant figures are what the current code gives (fmu.plant_figures)."""

from fmu.plant_figures import DOC, current_block, markdown, plant_figures


def test_the_deviation_figures_are_current(fmu_path):
    f = plant_figures(fmu_path)
    block = markdown(f)
    text = DOC.read_text(encoding="utf-8")
    assert current_block(text) == block, "docs/deviations.md is stale: run `python -m fmu.plant_figures --write`"
    # the figures the issue sets targets for (the machine plant on the sample pile)
    assert 3.0 <= f["fill_planned_pct"] - f["fill_actual_pct"] <= 10.0
    assert f["hoist_speed_rmse_pct"] <= 5.0 and f["crowd_speed_rmse_pct"] <= 5.0
    assert f["hoist_force_rmse_pct"] > 2 * f["hoist_force_rmse_ideal_pct"]
    # the check can fail: a figure changed by hand (or by the code) no longer matches
    stale = text.replace(block, block.replace(f"{f['fill_actual_pct']:.1f} %", f"{f['fill_actual_pct'] + 1:.1f} %"))
    assert current_block(stale) != block
