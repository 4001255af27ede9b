"""The rig file: one TOML that feeds every room. One loader, one embedded default.

`load_rig()` returns the embedded default (`hil/default_rig.toml`); `load_rig(path)` reads a
rig file. A rig file may be partial: its tables are merged key by key over the default, so a
bench only writes what differs. Unknown keys, wrong types and out-of-range values raise
`RigError` naming the file and the key (for example `rig.toml: drives.hoist.gear_ratio: ...`).

Presets are rig fragments shipped in `hil/presets/` for the PLCs people bench with (an S7
MB_SERVER, CODESYS, scaled integers, ...): `load_rig("preset:s7-mb-server")`, listed by
`hil rig presets`, documented in docs/presets.md. A preset merges over the default like any file.
"""

from __future__ import annotations

import hashlib
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from fmu.params import FmuParams, PlantParams
from hil.supervision import Supervision
from logs.limits import Comparison
from planner.errors import UserError
from planner.params import (
    Bounds,
    Dig,
    Drives,
    LidarPose,
    Limits,
    Material,
    Objective,
    Optimizer,
    ScanSettings,
    Section,
    Signal,
    Structure,
    SurfaceParams,
)
from plc_interface.opcua_map import OpcUaMap
from plc_interface.registers import Plc, RegisterMap

DEFAULT_NAME = "default_rig.toml"
PRESET_PREFIX = "preset:"


class RigError(UserError, ValueError):
    """A rig file that cannot be used; the message names the file and the key."""


class Rig(Section):
    structure: Structure
    limits: Limits
    bounds: Bounds
    objective: Objective
    optimizer: Optimizer
    material: Material
    dig: Dig
    surface: SurfaceParams
    lidar: LidarPose = LidarPose()
    scan: ScanSettings = ScanSettings()
    drives: Drives
    signal: Signal
    plc: Plc
    supervision: Supervision
    registers: RegisterMap
    opcua: OpcUaMap
    fmu: FmuParams
    comparison: Comparison
    plant: PlantParams = PlantParams()

    # Where it came from, for recordings and messages (not part of the TOML).
    source: str = "<embedded default>"
    sha256: str = ""

    @property
    def plant_set(self) -> str:
        """The plant set the FMU runs as: "machine" or "ideal" (`[plant] set`)."""
        return self.plant.set

    def plant_comparison(self) -> Comparison:
        """The comparison limits of the plant set: `[comparison]`, for `ideal` with
        `[plant.ideal_limits]` over it."""
        return self.plant.comparison(self.comparison)

    def to_toml(self) -> str:
        """The effective rig as TOML (the `hil rig show` output)."""
        return dump_toml(self.toml_dict())

    def toml_dict(self) -> dict[str, Any]:
        # exclude_none: an unset optional key ([plant.ideal_limits]) is absent, as in the file
        return self.model_dump(mode="json", exclude={"source", "sha256"}, exclude_none=True)


def default_rig_text() -> str:
    return resources.files("hil").joinpath(DEFAULT_NAME).read_text(encoding="utf-8")


def _merge(base: dict, over: dict, where: str, label: str) -> dict:
    out = dict(base)
    for key, value in over.items():
        path = f"{where}.{key}" if where else key
        if key not in base:
            raise RigError(f"{label}: {path}: unknown key")
        if isinstance(base[key], dict):
            if not isinstance(value, dict):
                raise RigError(f"{label}: {path}: expected a table, got {value!r}")
            out[key] = _merge(base[key], value, path, label)
        else:
            out[key] = value
    return out


def _format_errors(label: str, err: ValidationError) -> str:
    lines = []
    for e in err.errors():
        key = ".".join(str(p) for p in e["loc"])
        msg = e["msg"]
        if e["type"] == "missing":
            msg = "missing value"
        elif e["type"] == "extra_forbidden":
            msg = "unknown key"
        got = e.get("input")
        detail = "" if e["type"] in ("missing", "extra_forbidden") or isinstance(got, dict) else f" (got {got!r})"
        lines.append(f"{label}: {key}: {msg}{detail}")
    return "\n".join(lines)


def read_toml(text: str, label: str, error: type[UserError] = RigError) -> dict[str, Any]:
    """TOML text -> dict; `error` naming `label` for text that is not TOML or nests so deeply
    that the parser gives up (a 500-deep array: RecursionError)."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{label}: not valid TOML: {exc}") from None
    except RecursionError:
        raise error(f"{label}: not valid TOML: arrays or tables nested too deeply") from None


def parse_rig(text: str, label: str = "<rig>", *, merge_default: bool = True) -> Rig:
    """Validate rig TOML text. With merge_default, keys missing from it come from the default."""
    data = read_toml(text, label)
    if merge_default:
        base = tomllib.loads(default_rig_text())
        data = _merge(base, data, "", label)
    try:
        rig = Rig.model_validate(data)
    except ValidationError as exc:
        raise RigError(_format_errors(label, exc)) from None
    return rig.model_copy(
        update={"source": label, "sha256": hashlib.sha256(text.encode()).hexdigest()}
    )


def _presets_dir():
    return resources.files("hil").joinpath("presets")


def preset_names() -> list[str]:
    """Names of the shipped presets (`preset:NAME`)."""
    return sorted(p.name[:-5] for p in _presets_dir().iterdir() if p.name.endswith(".toml"))


def preset_text(name: str) -> str:
    """The TOML of one preset; RigError listing the known ones if there is no such preset."""
    if name not in preset_names():
        raise RigError(f"{PRESET_PREFIX}{name}: no such preset; known: {', '.join(preset_names())}")
    return _presets_dir().joinpath(f"{name}.toml").read_text(encoding="utf-8")


def preset_summary(name: str) -> str:
    """The first comment line of a preset (what PLC it describes)."""
    for line in preset_text(name).splitlines():
        if line.startswith("#"):
            return line.lstrip("# ").strip()
    return ""


def load_rig(path: str | Path | None = None, *, merge_default: bool = True) -> Rig:
    """Load the rig file at `path` (or `preset:NAME`), or the embedded default when `path` is None."""
    if path is None:
        return parse_rig(default_rig_text(), "<embedded default>", merge_default=False)
    if str(path).startswith(PRESET_PREFIX):
        name = str(path)[len(PRESET_PREFIX):]
        return parse_rig(preset_text(name), f"{PRESET_PREFIX}{name}", merge_default=merge_default)
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise RigError(f"{p}: rig file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise RigError(f"{p}: cannot read rig file: {exc}") from None
    return parse_rig(text, str(p), merge_default=merge_default)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def dump_toml(data: dict[str, Any], prefix: str = "") -> str:
    """Write nested tables of scalars and arrays (all a rig holds) as TOML."""
    scalars = [f"{k} = {_toml_value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    out = []
    if scalars:
        if prefix:
            out.append(f"[{prefix}]")
        out.extend(scalars)
        out.append("")
    for k, v in data.items():
        if isinstance(v, dict):
            out.append(dump_toml(v, f"{prefix}.{k}" if prefix else k))
    return "\n".join(out)
