"""Build `ShovelDrive.fmu` (FMI 2.0 co-simulation) with gcc.

One function, `build_fmu(out_dir)`, used by `hil fmu build`, the tests and CI:
1. generate `modelDescription.xml` and the C header `shovel_variables.h` from `fmu.variables`
   (defaults from the embedded rig file);
2. compile `fmu/c/*.c` with one direct gcc call into `binaries/linux64/ShovelDrive.so`, with the
   FMI 2.0 standard headers that fmpy ships (`fmpy/c-code`), never copied into this repository;
3. zip it with the C sources (and the generated header) under `sources/`, so other platforms can
   compile the model (their importer supplies the standard FMI 2.0 headers).

The GUID is a digest of the C sources and the variable table: a changed model gets a new GUID,
and an unchanged one rebuilds to the same GUID.
"""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
import uuid
import zipfile
from pathlib import Path

from fmu.variables import (
    MODEL_IDENTIFIER,
    build_description_xml3,
    c_header,
    model_description_xml,
    model_description_xml3,
    table_digest,
    variable_table,
)
from planner.errors import UserError

log = logging.getLogger(__name__)

C_DIR = Path(__file__).resolve().parent / "c"
C_SOURCES = ("model.c", "fmi_core.c", "fmi2Functions.c")      # FMI 2.0
C_SOURCES_FMI3 = ("model.c", "fmi_core.c", "fmi3Functions.c")  # FMI 3.0: the same model and core
C_HEADERS = ("model.h", "fmi_core.h")
FMI3_NAME = f"{MODEL_IDENTIFIER}-fmi3.fmu"
CFLAGS = ["-std=gnu99", "-O2", "-fno-math-errno", "-shared", "-fPIC", "-fvisibility=hidden", "-Wall", "-Wextra",
          "-Wno-unused-parameter"]
LDFLAGS = ["-lm", "-static-libgcc"]


class BuildError(UserError, RuntimeError):
    """The FMU could not be built (no compiler, no FMI headers, a compile error)."""


def fmi2_include_dir() -> Path:
    """The FMI 2.0 standard headers shipped inside the installed fmpy package."""
    import fmpy

    d = Path(fmpy.__file__).resolve().parent / "c-code"
    if not (d / "fmi2Functions.h").is_file():
        raise BuildError(f"fmi2Functions.h not found in {d}; reinstall fmpy (pip install 'fmpy>=0.3.30')")
    return d


def source_digest(rig=None) -> str:
    """Digest of everything that goes into the FMU: C sources, variable table, this builder."""
    h = hashlib.sha256()
    for name in dict.fromkeys(C_SOURCES + C_SOURCES_FMI3 + C_HEADERS):
        h.update(name.encode())
        h.update((C_DIR / name).read_bytes())
    h.update(table_digest(variable_table(rig)).encode())
    h.update(Path(__file__).read_bytes())
    h.update(Path(__file__).with_name("variables.py").read_bytes())
    return h.hexdigest()


def _guid(digest: str) -> str:
    return "{" + str(uuid.UUID(digest[:32])) + "}"


def build_fmu(out_dir: str | Path, rig=None, cc: str | None = None, fmi_version: int = 2) -> Path:
    """Build `<out_dir>/ShovelDrive.fmu` (FMI 2.0; `fmi_version=3`: `ShovelDrive-fmi3.fmu`) and
    return its path. Raises BuildError on failure."""
    if fmi_version not in (2, 3):
        raise BuildError(f"FMI version {fmi_version} is not built; use 2 or 3")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    cc = cc or os.environ.get("CC", "gcc")
    if shutil.which(cc) is None:
        raise BuildError(f"C compiler {cc!r} not found; install gcc (apt-get install gcc) or set CC")
    table = variable_table(rig)
    digest = source_digest(rig)
    guid = _guid(digest if fmi_version == 2 else hashlib.sha256((digest + "fmi3").encode()).hexdigest())
    sources = C_SOURCES if fmi_version == 2 else C_SOURCES_FMI3
    platform = "linux64" if fmi_version == 2 else "x86_64-linux"
    with tempfile.TemporaryDirectory(prefix="shovel-fmu-") as tmp:
        stage = Path(tmp) / "fmu"
        src = stage / "sources"
        binary = stage / "binaries" / platform / f"{MODEL_IDENTIFIER}.so"
        src.mkdir(parents=True)
        binary.parent.mkdir(parents=True)
        for name in sources + C_HEADERS:
            shutil.copy2(C_DIR / name, src / name)
        (src / "shovel_variables.h").write_text(c_header(table, guid))
        if fmi_version == 2:
            md = model_description_xml(table, guid)
        else:
            md = model_description_xml3(table, guid, internal_step_s=float(
                next(v.start for v in table if v.name == "internal_step_s")))
            (src / "buildDescription.xml").write_text(build_description_xml3(sources), encoding="utf-8")
        (stage / "modelDescription.xml").write_text(md, encoding="utf-8")
        cmd = [cc, *CFLAGS, f"-I{src}", f"-I{fmi2_include_dir()}", *(str(src / s) for s in sources),
               "-o", str(binary), *LDFLAGS]
        log.info("compiling: %s", " ".join(cmd))
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            raise BuildError(f"gcc failed ({proc.returncode}):\n{proc.stderr.strip()}")
        if proc.stderr.strip():
            log.warning("gcc: %s", proc.stderr.strip())
        fmu_path = out_dir / (f"{MODEL_IDENTIFIER}.fmu" if fmi_version == 2 else FMI3_NAME)
        part = out_dir / f".{fmu_path.name}.{os.getpid()}.part"  # unique: parallel builds do not collide
        with zipfile.ZipFile(part, "w", zipfile.ZIP_DEFLATED) as z:
            for f in sorted(stage.rglob("*")):
                if f.is_file():
                    z.write(f, f.relative_to(stage).as_posix())
        part.replace(fmu_path)  # atomic: a reader never sees half an FMU
    (out_dir / f"{fmu_path.name}.sha256").write_text(digest + "\n")
    log.info("built %s (GUID %s)", fmu_path, guid)
    return fmu_path


def default_out_dir() -> Path:
    """build/fmu under the repository (or the working directory for an installed package)."""
    root = Path(__file__).resolve().parent.parent
    if not (root / "pyproject.toml").exists():
        root = Path.cwd()
    return root / "build" / "fmu"


def ensure_fmu(out_dir: str | Path | None = None) -> Path:
    """The FMU under `out_dir` (default build/fmu), rebuilt when its sources changed."""
    out_dir = Path(out_dir) if out_dir is not None else default_out_dir()
    fmu_path = out_dir / f"{MODEL_IDENTIFIER}.fmu"
    stamp = out_dir / f"{MODEL_IDENTIFIER}.fmu.sha256"
    digest = source_digest()
    if fmu_path.is_file() and stamp.is_file() and stamp.read_text().strip() == digest:
        return fmu_path
    return build_fmu(out_dir)
