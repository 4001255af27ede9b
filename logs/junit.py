"""JUnit XML of a comparison, for CI: one test case per limited metric, a failure for each
metric over its limit, a skipped case for a limited metric the recording lacks data for."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

from logs.compare import RunComparison


def junit_xml(comparisons: list[RunComparison], suite_name: str = "hil.compare") -> ET.ElementTree:
    root = ET.Element("testsuites", name=suite_name)
    total = fails = skips = 0
    for comp in comparisons:
        checked = [m for m in comp.metrics if m.checked]
        n_fail = sum(1 for m in checked if m.passed is False)
        n_skip = sum(1 for m in checked if m.passed is None)
        suite = ET.SubElement(root, "testsuite", name=comp.label or "run", tests=str(len(checked)),
                              failures=str(n_fail), errors="0", skipped=str(n_skip))
        props = ET.SubElement(suite, "properties")
        for m in comp.metrics:
            if not m.checked:
                ET.SubElement(props, "property", name=m.name, value=f"{m.value_text()} {m.unit}".strip())
        for m in checked:
            case = ET.SubElement(suite, "testcase", classname=comp.label or "run", name=m.name)
            text = f"{m.name} = {m.value_text()} {m.unit}, limit {m.limit:g} {m.unit}".replace("  ", " ")
            if m.note:
                text += f" ({m.note})"
            if m.passed is False:
                ET.SubElement(case, "failure", message=text, type="LimitExceeded").text = text
            elif m.passed is None:
                ET.SubElement(case, "skipped", message=text)
        if comp.notes:
            ET.SubElement(suite, "system-out").text = "\n".join(comp.notes)
        total += len(checked)
        fails += n_fail
        skips += n_skip
    root.set("tests", str(total))
    root.set("failures", str(fails))
    root.set("errors", "0")
    root.set("skipped", str(skips))
    return ET.ElementTree(root)


def write_junit(comparisons: list[RunComparison], path: str | Path) -> Path:
    tree = junit_xml(comparisons)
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
