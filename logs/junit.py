"""JUnit XML of a comparison, for CI: one test case per limited metric, a failure for each
metric over its limit, a skipped case for a limited metric the recording lacks data for.

The file follows the Jenkins junit-10 schema (what Jenkins, GitLab and GitHub test reporters
read): `testsuites` carries name/tests/failures/errors/time only, each `testsuite` its counts,
`time` and `timestamp`. A test case cannot carry properties in that schema, so every metric's
value, limit and unit travel twice: as the suite's properties `METRIC.value`, `METRIC.limit`,
`METRIC.unit`, `METRIC.status` (machine-readable) and as one line in the case's `system-out`
(what a CI page shows for a passing case). A case's `time` is the recorded span it was judged
on (s): a HIL test case takes as long as the run it checks."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

from logs.compare import Metric, RunComparison


def _line(m: Metric) -> str:
    text = f"{m.name} = {m.value_text()} {m.unit}".rstrip()
    if m.limit is not None:
        text += f", limit {m.limit_text()}"
    text += f": {m.status}"
    if m.note:
        text += f" ({m.note})"
    return text.replace("  ", " ")


def junit_xml(comparisons: list[RunComparison], suite_name: str = "hil.compare",
              spans_s: list[float] | None = None, timestamps: list[str] | None = None) -> ET.ElementTree:
    """`spans_s`, `timestamps`: per comparison, the recorded span (s) and the run's start
    (ISO 8601), when known."""
    root = ET.Element("testsuites", name=suite_name)
    total = fails = 0
    total_time = 0.0
    for i, comp in enumerate(comparisons):
        span = float(spans_s[i]) if spans_s and spans_s[i] is not None else 0.0
        checked = [m for m in comp.metrics if m.checked]
        n_fail = sum(1 for m in checked if m.passed is False)
        n_skip = sum(1 for m in checked if m.passed is None)
        suite = ET.SubElement(root, "testsuite", name=comp.label or "run", tests=str(len(checked)),
                              failures=str(n_fail), errors="0", skipped=str(n_skip), time=f"{span:.3f}")
        if timestamps and timestamps[i]:
            suite.set("timestamp", timestamps[i])
        props = ET.SubElement(suite, "properties")
        for m in comp.metrics:
            ET.SubElement(props, "property", name=f"{m.name}.value", value=m.value_text())
            if m.unit:
                ET.SubElement(props, "property", name=f"{m.name}.unit", value=m.unit)
            if m.checked:
                ET.SubElement(props, "property", name=f"{m.name}.limit", value=m.limit_text())
                ET.SubElement(props, "property", name=f"{m.name}.status", value=m.status)
        for m in checked:
            case = ET.SubElement(suite, "testcase", classname=comp.label or "run", name=m.name, time=f"{span:.3f}")
            text = _line(m)
            if m.passed is False:
                ET.SubElement(case, "failure", message=text, type="LimitExceeded").text = text
            elif m.passed is None:
                ET.SubElement(case, "skipped", message=text)
            ET.SubElement(case, "system-out").text = text
        out = [_line(m) for m in comp.metrics if not m.checked] + list(comp.notes)
        if out:
            ET.SubElement(suite, "system-out").text = "\n".join(out)
        total += len(checked)
        fails += n_fail
        total_time += span
    root.set("tests", str(total))
    root.set("failures", str(fails))
    root.set("errors", "0")
    root.set("time", f"{total_time:.3f}")
    return ET.ElementTree(root)


def write_junit(comparisons: list[RunComparison], path: str | Path, spans_s: list[float] | None = None,
                timestamps: list[str] | None = None) -> Path:
    tree = junit_xml(comparisons, spans_s=spans_s, timestamps=timestamps)
    ET.indent(tree)
    tree.write(Path(path), encoding="utf-8", xml_declaration=True)
    return Path(path)


def write_cases(suite_name: str, label: str, cases: list[tuple[str, str | None, str | None, str]],
                path: str | Path) -> Path:
    """JUnit XML of named checks that are not comparison metrics (a fault suite): each case is
    (name, failure message or None, skipped reason or None, text for system-out)."""
    root = ET.Element("testsuites", name=suite_name)
    suite = ET.SubElement(root, "testsuite", name=label, tests=str(len(cases)),
                          failures=str(sum(1 for c in cases if c[1])), errors="0",
                          skipped=str(sum(1 for c in cases if c[2] and not c[1])))
    for name, failure, skipped, text in cases:
        case = ET.SubElement(suite, "testcase", classname=label, name=name)
        if failure:
            ET.SubElement(case, "failure", message=failure, type="ReactionMissing").text = failure
        elif skipped:
            ET.SubElement(case, "skipped", message=skipped)
        ET.SubElement(case, "system-out").text = text
    for key in ("tests", "failures", "errors", "skipped"):
        root.set(key, suite.get(key))
    tree = ET.ElementTree(root)
    ET.indent(tree)
    tree.write(Path(path), encoding="utf-8", xml_declaration=True)
    return Path(path)
