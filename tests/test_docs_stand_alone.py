"""The project speaks for itself: no file it ships cites material that lives outside it (the
reference notes, the design card, a sibling folder). Its docs/ say what it needs."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# Spelled in pieces so that this file does not cite what it looks for.
OUTSIDE = re.compile("|".join((r"notes" + r"/[\w-]+\.md", r"DESIGN" + r"\.md", r"\.\./" + "shared")))


def tracked_text_files() -> list[Path]:
    out = subprocess.run(["git", "-C", str(ROOT), "ls-files"], capture_output=True, text=True, check=True).stdout
    keep = (".py", ".md", ".toml", ".json", ".c", ".h", ".txt", ".eds", ".cfg")
    return [ROOT / p for p in out.splitlines() if p.endswith(keep)]


def citations_outside(paths: list[Path], root: Path = ROOT) -> list[str]:
    hits = []
    for p in paths:
        try:
            text = p.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError):
            continue
        for i, line in enumerate(text.splitlines(), 1):
            if OUTSIDE.search(line):
                hits.append(f"{p.relative_to(root)}:{i}: {line.strip()[:100]}")
    return hits


def test_nothing_the_project_ships_cites_material_outside_it():
    assert citations_outside(tracked_text_files()) == []


def test_the_check_finds_a_citation(tmp_path):
    f = tmp_path / "x.md"
    cited = "notes" + "/shovel-model.md"
    f.write_text(f"see {cited}\nand nothing else\n")
    (tmp_path / "ok.md").write_text("docs/fmu.md says so\n")
    assert citations_outside([f, tmp_path / "ok.md"], tmp_path) == [f"x.md:1: see {cited}"]
