"""Scenario files: what to run (rig, pile or setpoint table, planner, link, cycle, limits).

The same scenario runs in every mode; only the link changes (`--link` overrides it). Paths in a
scenario are relative to the scenario file. Unknown keys and bad values are errors naming the
file and the key, as for the rig file.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Literal

from pydantic import Field, ValidationError

from hil.rig import Rig, RigError, _format_errors, load_rig, read_toml
from logs.limits import Comparison
from planner.params import Section


class ScenarioError(RigError):
    """A scenario file that cannot be used."""


class ScenarioBody(Section):
    name: str = "dig"
    rig: str = ""
    cloud: str | tuple[str, ...] = ""  # one scan or a list of scans to merge
    setpoints: str = ""
    method: Literal["ptp", "tvp", "ls"] = "ptp"
    link: str = "fmu:"
    cycle_s: float = Field(default=0.0, ge=0.0, le=1.0)
    realtime: bool = True
    settle_s: float = Field(default=1.0, ge=0.0, le=600.0)
    duration_s: float = Field(default=0.0, ge=0.0, le=3600.0)


class ScenarioFile(Section):
    scenario: ScenarioBody
    limits: dict[str, float] = {}
    faults: tuple[dict, ...] = ()  # validated by hil.faults.parse_faults (errors name the fault and key)


@dataclass(frozen=True)
class Scenario:
    name: str
    rig: Rig
    clouds: tuple[Path, ...]  # merged; each placed by its .pose.toml sidecar or the rig's [lidar]
    setpoints: Path | None
    method: str
    link: str
    cycle_s: float
    realtime: bool
    settle_s: float
    duration_s: float
    limits: Comparison
    source: str = "<embedded default scenario>"
    text: str = field(default="", repr=False)
    faults: tuple = ()  # hil.faults.Fault, on the run's timeline

    @property
    def cloud(self) -> Path | None:
        """The first cloud (None: the bundled sample pile)."""
        return self.clouds[0] if self.clouds else None


def default_scenario_text() -> str:
    return resources.files("hil").joinpath("default_scenario.toml").read_text(encoding="utf-8")


def load_scenario(path: str | Path | None = None, *, link: str | None = None,
                  realtime: bool | None = None, rig_path: str | Path | None = None) -> Scenario:
    """Read a scenario (None = the embedded default) and resolve its rig, paths and limits."""
    if path is None:
        text, label, base = default_scenario_text(), "<embedded default scenario>", Path.cwd()
    else:
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise ScenarioError(f"{p}: scenario file not found") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise ScenarioError(f"{p}: cannot read scenario: {exc}") from None
        label, base = str(p), p.resolve().parent
    data = read_toml(text, label, ScenarioError)
    try:
        sf = ScenarioFile.model_validate(data)
    except ValidationError as exc:
        raise ScenarioError(_format_errors(label, exc)) from None
    body = sf.scenario

    def resolve(value: str) -> Path | None:
        if not value:
            return None
        q = Path(value)
        return q if q.is_absolute() else base / q

    rig_file = rig_path or (body.rig if body.rig.startswith("preset:") else resolve(body.rig))
    rig = load_rig(rig_file)
    try:
        limits = Comparison.model_validate({**rig.plant_comparison().model_dump(), **sf.limits})
    except ValidationError as exc:
        raise ScenarioError(_format_errors(f"{label}: limits", exc)) from None
    names = [body.cloud] if isinstance(body.cloud, str) else list(body.cloud)
    clouds = tuple(q for q in (resolve(n) for n in names) if q is not None)
    for what, q in [("cloud", c) for c in clouds] + [("setpoints", resolve(body.setpoints))]:
        if q is not None and not q.exists():
            raise ScenarioError(f"{label}: scenario.{what}: {q} does not exist")
    from hil.faults import parse_faults

    faults = parse_faults(sf.faults, label)
    return Scenario(
        faults=faults,
        name=body.name,
        rig=rig,
        clouds=clouds,
        setpoints=resolve(body.setpoints),
        method=body.method,
        link=link or body.link,
        cycle_s=body.cycle_s or rig.plc.cycle_s,
        realtime=body.realtime if realtime is None else realtime,
        settle_s=body.settle_s,
        duration_s=body.duration_s,
        limits=limits,
        source=label,
        text=text,
    )
