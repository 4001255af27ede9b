"""The sample pile's figures docs/deviations.md quotes are the planner's: each phrase below is
computed from a plan and must appear in the file (whitespace aside), so a change of the planner
that moves them fails here until the file says what the planner now gives. The phrase is printed
on failure, ready to paste."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from hil.rig import load_rig
from planner.cloud import load_sample_pile
from planner.plan import plan_dig, prepare_pile

DOC = Path(__file__).resolve().parents[1] / "docs" / "deviations.md"
DEFAULT = load_rig()
PAPER = DEFAULT.model_copy(update={"bounds": DEFAULT.bounds.model_copy(update={"preset": "paper"})})


def _flat(text: str) -> str:
    return re.sub(r"\s+", " ", text)


@pytest.fixture(scope="module")
def plans():
    out = {}
    for name, rig in (("paper", PAPER), ("default", DEFAULT)):
        pile = prepare_pile(load_sample_pile(), rig)
        for method in ("ptp", "tvp", "ls"):
            out[name, method] = plan_dig(pile, rig, method, check=False)
    return out


def phrases(plans) -> list[str]:
    p, d = plans["paper", "ptp"], plans["default", "ptp"]
    ms = d.to_json_dict()["multistart"]

    def order(name):
        ranked = sorted((plans[name, m] for m in ("ptp", "tvp", "ls")), key=lambda q: q.J)
        return " < ".join(f"{q.method.upper()} {q.J:.3f} ({q.t_f_s:.2f} s)" for q in ranked)

    return [
        # C9 where the motor sees it: the paper preset's PTP
        f"J = {p.J:.4f}, V = {p.V_m3:.4f} m³ (fill {100 * p.fill_factor:.1f} %), t_f = {p.t_f_s:.2f} s, "
        f"E_per = {p.E_per_kWh_m3:.4f} kWh/m³ in {p.evaluations} evaluations",
        # the search box: the default rig's PTP
        f"the default rig plans PTP at J = {d.J:.3f}, V = {d.V_m3:.3f} m³ (fill {100 * d.fill_factor:.1f} %), "
        f"t_f = {d.t_f_s:.2f} s, E_per = {d.E_per_kWh_m3:.4f} kWh/m³",
        # the multi-start's spread
        f"on the sample pile {ms['feasible']} of {ms['count']} are feasible, J {ms['J']['min']:.3f}–"
        f"{ms['J']['max']:.3f} on the coarse grid",
        # the ordering of Table 5, with Table 3's box and with the machine box
        f"with Table 3's box the model gives {order('paper')}",
        f"with the default machine box {order('default')}",
        f"with Table 3's box {p.evaluations} evaluations",
    ]


def test_deviations_quotes_the_planners_figures_on_the_sample_pile(plans):
    doc = _flat(DOC.read_text())
    missing = [s for s in phrases(plans) if _flat(s) not in doc]
    assert not missing, "docs/deviations.md does not say: " + " | ".join(missing)


def test_a_stale_figure_is_caught(plans):
    # the failing case: the same phrases against the file with one figure changed
    doc = _flat(DOC.read_text())
    first = _flat(phrases(plans)[0])
    stale = doc.replace(first, first.replace("J = ", "J = 9", 1))
    assert first in doc and first not in stale
