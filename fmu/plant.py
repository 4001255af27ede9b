"""The Python plant: the ShovelDrive FMU stepped in-process.

`ShovelPlant` extracts the FMU, instantiates it through fmpy, sets every parameter from the rig
file (plus the pile surface and the start pose), and then steps it through the raw `fmi2*`
functions with preallocated ctypes arrays: one `fmi2SetReal`, one `fmi2DoStep`, one
`fmi2GetReal` and one `fmi2GetInteger` per communication step. It terminates and frees the
instance in `close()` (a context manager; `close()` runs in a `finally`).

    with ShovelPlant(ensure_fmu(), load_rig(), surface=surf) as plant:
        plant.set_inputs(hoist_mA, crowd_mA, enable=True)
        out = plant.step()
        out["hoist_speed_rpm"], plant.time_s
"""

from __future__ import annotations

import ctypes
import enum
import logging
import os
import shutil
import tempfile
from collections.abc import Iterator, Mapping
from pathlib import Path

import numpy as np

from fmu.build import BuildError, build_fmu, ensure_fmu
from fmu.variables import DISTURBANCE_INPUTS, REAL_OUTPUTS, parameter_values
from fmu.variables import STATUS_BITS as _STATUS_TABLE
from planner.errors import UserError

__all__ = ["ShovelPlant", "PlantError", "PlantOutputs", "build_fmu", "ensure_fmu", "BuildError",
           "OUTPUT_NAMES", "STATUS_BITS", "StatusBit", "DISTURBANCE_INPUTS"]

log = logging.getLogger(__name__)

# status_word bits: one IntFlag, generated (like the C header's ST_*) from fmu.variables.STATUS_BITS
StatusBit = enum.IntFlag("StatusBit", {name.upper(): 1 << bit for bit, (name, _d) in enumerate(_STATUS_TABLE)})
StatusBit.__doc__ = "The bits of the FMU's status_word (docs/fmu.md)."
STATUS_BITS = {name: int(StatusBit[name.upper()]) for name, _d in _STATUS_TABLE}
globals().update({b.name: int(b) for b in StatusBit})  # ENABLED, BRAKED, ... as plain ints

# Real outputs in FMU order; the plant contract is the first 18 plus status_word.
REAL_OUTPUT_NAMES: tuple[str, ...] = tuple(n for n, _u, _d in REAL_OUTPUTS)
OUTPUT_NAMES: tuple[str, ...] = REAL_OUTPUT_NAMES[:18] + ("status_word",)
_INDEX = {n: i for i, n in enumerate(REAL_OUTPUT_NAMES)}


class PlantError(UserError, RuntimeError):
    """The plant cannot run: an unusable FMU, rejected parameters, a failed step."""


class PlantOutputs(Mapping):
    """The outputs after one communication step: `out["hoist_speed_rpm"]`, `out.hoist_speed_rpm`.

    Holds its own copy of the values; `status_word` is an int, the rest floats (SI, units in
    the names). Besides the contract names it carries the FMU's extra outputs (rope length,
    energies of the front end, resistance, ...), see `REAL_OUTPUT_NAMES`.
    """

    __slots__ = ("_values", "status_word", "time_s")

    def __init__(self, values: np.ndarray, status_word: int, time_s: float):
        self._values = values
        self.status_word = int(status_word)
        self.time_s = float(time_s)

    def __getitem__(self, name: str):
        if name == "status_word":
            return self.status_word
        try:
            return float(self._values[_INDEX[name]])
        except KeyError:
            raise KeyError(f"no plant output {name!r}") from None

    def __getattr__(self, name: str):
        if name.startswith("_"):
            raise AttributeError(name)
        try:
            return self[name]
        except KeyError:
            raise AttributeError(name) from None

    def __iter__(self) -> Iterator[str]:
        yield from REAL_OUTPUT_NAMES
        yield "status_word"

    def __len__(self) -> int:
        return len(REAL_OUTPUT_NAMES) + 1

    def array(self) -> np.ndarray:
        """All Real outputs in `REAL_OUTPUT_NAMES` order (a copy)."""
        return self._values.copy()

    def __repr__(self) -> str:
        return (f"PlantOutputs(t={self.time_s:.3f} s, hoist {self['hoist_speed_rpm']:.1f} rpm "
                f"{self['hoist_force_N']:.0f} N, crowd {self['crowd_speed_rpm']:.1f} rpm "
                f"{self['crowd_force_N']:.0f} N, status 0x{self.status_word:04x})")


_c_double_p = ctypes.POINTER(ctypes.c_double)
_c_uint_p = ctypes.POINTER(ctypes.c_uint)
_c_int_p = ctypes.POINTER(ctypes.c_int)


class ShovelPlant:
    """The ShovelDrive FMU with parameters from a rig file, stepped at `step_s`.

    `surface` is a `planner.surface.Surface` (None: no pile, no resistance); `start_yz_m` the
    teeth position at t = 0 (None: the rig's `dig.start_y_m`, `dig.start_z_m`). `step_s` must be
    a multiple of the rig's `fmu.internal_step_s`. `parameters` overrides FMU parameters by name
    after the rig's (for studies outside the rig's validated ranges). `boulders_yz`: the
    boulders the scan shows (`fmu.boulders.ScanBoulder`s as `boulders_from_scan` finds them, or
    (y, z[, radius]) in the dig plane); the machine set adds them to its seeded ones, the ideal
    set has none; `boulders()` says which the plant has. Raises PlantError if the FMU
    rejects a parameter; the message carries the FMU's own log lines.
    """

    def __init__(self, fmu_path, rig, surface=None, start_yz_m=None, step_s: float = 0.01,
                 instance_name: str = "plant", logging_on: bool = False, parameters: dict | None = None,
                 boulders_yz=None):
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import (
            FMU2Slave,
            fmi2CallbackAllocateMemoryTYPE,
            fmi2CallbackFreeMemoryTYPE,
            fmi2CallbackFunctions,
            fmi2CallbackLoggerTYPE,
        )

        self.fmu_path = Path(fmu_path)
        if not self.fmu_path.is_file():
            raise PlantError(f"{self.fmu_path}: FMU not found (build it with `hil fmu build`)")
        self.rig = rig
        self.step_s = float(step_s)
        internal = float(rig.fmu.internal_step_s)
        n_sub = self.step_s / internal
        if self.step_s <= 0 or abs(n_sub - round(n_sub)) > 1e-6 or round(n_sub) < 1:
            raise PlantError(f"step_s = {self.step_s} s is not a positive multiple of the internal step "
                             f"fmu.internal_step_s = {internal} s")
        self.messages: list[str] = []
        self._k = 0
        self._slave = None
        self._tmp = None
        self._initialized = False
        try:
            md = read_model_description(str(self.fmu_path))
        except Exception as exc:  # fmpy raises plain exceptions for unreadable files
            raise PlantError(f"{self.fmu_path}: not a readable FMU: {exc}") from None
        self.model_description = md
        self._vars = {v.name: v for v in md.modelVariables}
        missing = [n for n in REAL_OUTPUT_NAMES + ("status_word", "hoist_setpoint_mA", "enable") if n not in self._vars]
        if missing:
            raise PlantError(f"{self.fmu_path}: not a ShovelDrive FMU of this version (missing {', '.join(missing)})")
        self._tmp = tempfile.mkdtemp(prefix="shovel-plant-")
        try:
            unzipdir = extract(str(self.fmu_path), unzipdir=self._tmp)

            def _log(env, instance, status, category, message):
                text = message.decode("utf-8", "replace").replace("%%", "%") if message else ""
                self.messages.append(text)
                (log.error if status >= 3 else log.info)("%s: %s", instance.decode() if instance else "?", text)

            from fmpy import calloc, free

            self._callbacks = fmi2CallbackFunctions()
            self._callbacks.logger = fmi2CallbackLoggerTYPE(_log)
            self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
            self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
            # No fmpy logger proxy: it is a single process-wide slot that would outlive this plant.
            # ShovelDrive passes its messages preformatted ('%' doubled), so none is needed.
            cwd = os.getcwd()
            try:
                self._slave = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir,
                                        modelIdentifier=md.coSimulation.modelIdentifier, instanceName=instance_name)
                self._slave.instantiate(callbacks=self._callbacks, loggingOn=logging_on)
                self._bind()
                self._slave.setupExperiment(startTime=0.0)
                self._slave.enterInitializationMode()
            except Exception as exc:  # fmpy raises plain Exception / FMICallException for all of these
                # fmpy changes into the binary's directory to load it and stays there when that
                # fails; that directory is removed by close().
                os.chdir(cwd)
                raise PlantError(self._failure(f"the FMU could not be loaded and instantiated ({exc})")) from None
            self._scan_boulders = list(boulders_yz or [])
            self._boulders = None
            values = parameter_values(rig, surface, start_yz_m, boulders_yz)
            values.update(parameters or {})
            self._set_parameters(values)
            self._set_inputs_now(0.0, 0.0, True)
            status = self._exit_init()
            if status > 1:
                raise PlantError(self._failure("the FMU rejected its parameters"))
            self._initialized = True
            self._read()
        except BaseException:
            self.close()
            raise

    # -- raw fmi2 functions with preallocated arguments (the fast path) --------------------------

    def _bind(self) -> None:
        dll, c = self._slave.dll, self._slave.component
        self._c = c
        vp, n = ctypes.c_void_p, ctypes.c_size_t
        signatures = {  # attribute: (FMI 2 function, argument types); every one returns fmi2Status
            "_doStep": ("fmi2DoStep", [vp, ctypes.c_double, ctypes.c_double, ctypes.c_int]),
            "_setReal": ("fmi2SetReal", [vp, _c_uint_p, n, _c_double_p]),
            "_getReal": ("fmi2GetReal", [vp, _c_uint_p, n, _c_double_p]),
            "_setInteger": ("fmi2SetInteger", [vp, _c_uint_p, n, _c_int_p]),
            "_getInteger": ("fmi2GetInteger", [vp, _c_uint_p, n, _c_int_p]),
            "_setBoolean": ("fmi2SetBoolean", [vp, _c_uint_p, n, _c_int_p]),
            "_exitInit": ("fmi2ExitInitializationMode", [vp]),
        }
        # run()'s variants take the value array as a plain address (a row of its result array)
        signatures["_getReal_at"] = ("fmi2GetReal", [vp, _c_uint_p, n, vp])
        signatures["_getInteger_at"] = ("fmi2GetInteger", [vp, _c_uint_p, n, vp])
        for attr, (name, argtypes) in signatures.items():
            fn = dll[name]  # a function object of its own: its argtypes do not touch another's
            fn.argtypes, fn.restype = argtypes, ctypes.c_int
            setattr(self, attr, fn)

        vr = lambda n: self._vars[n].valueReference  # noqa: E731
        self._in_vr = (ctypes.c_uint * 2)(vr("hoist_setpoint_mA"), vr("crowd_setpoint_mA"))
        self._in_val = (ctypes.c_double * 2)()
        self._en_vr = (ctypes.c_uint * 1)(vr("enable"))
        self._en_val = (ctypes.c_int * 1)(1)
        n = len(REAL_OUTPUT_NAMES)
        self._out_vr = (ctypes.c_uint * n)(*(vr(name) for name in REAL_OUTPUT_NAMES))
        self._out = np.zeros(n)
        self._out_ptr = self._out.ctypes.data_as(_c_double_p)
        self._st_vr = (ctypes.c_uint * 1)(vr("status_word"))
        self._st_val = (ctypes.c_int * 1)()
        self._enable = True
        self._enable_dirty = False

    def _failure(self, what: str) -> str:
        detail = "\n".join(f"  {m}" for m in self.messages if m) or "  (the FMU logged nothing)"
        return f"{self.fmu_path.name}: {what}:\n{detail}"

    def _set_parameters(self, values: dict) -> None:
        reals, ints, bools = [], [], []
        for name, value in values.items():
            v = self._vars.get(name)
            if v is None:
                raise PlantError(f"{self.fmu_path}: the FMU has no parameter {name!r} (rebuild it with `hil fmu build`)")
            if v.type == "Integer" and not -(2**31) <= int(value) < 2**31:  # ctypes would wrap it silently
                raise PlantError(f"parameter {name} = {value} does not fit the FMU's 32-bit Integer")
            {"Real": reals, "Integer": ints, "Boolean": bools}[v.type].append((v.valueReference, value))
        for items, arr_t, fn in ((reals, ctypes.c_double, self._setReal), (ints, ctypes.c_int, self._setInteger),
                                 (bools, ctypes.c_int, self._setBoolean)):
            if not items:
                continue
            vrs = (ctypes.c_uint * len(items))(*(i[0] for i in items))
            vals = (arr_t * len(items))(*(arr_t(int(i[1]) if arr_t is ctypes.c_int else float(i[1])) for i in items))
            if fn(self._c, vrs, len(items), vals) > 1:
                raise PlantError(self._failure("setting parameters failed"))

    def _set_inputs_now(self, hoist_mA: float, crowd_mA: float, enable: bool) -> None:
        self._in_val[0] = hoist_mA
        self._in_val[1] = crowd_mA
        self._setReal(self._c, self._in_vr, 2, self._in_val)
        self._en_val[0] = 1 if enable else 0
        self._setBoolean(self._c, self._en_vr, 1, self._en_val)
        self._enable = bool(enable)

    def _exit_init(self) -> int:
        return self._exitInit(self._c)

    def _read(self) -> PlantOutputs:
        if self._getReal(self._c, self._out_vr, len(self._out), self._out_ptr) > 1 or \
                self._getInteger(self._c, self._st_vr, 1, self._st_val) > 1:
            raise PlantError(self._failure("reading the outputs failed"))
        self._outputs = PlantOutputs(self._out.copy(), self._st_val[0], self._k * self.step_s)
        return self._outputs

    # -- public API --------------------------------------------------------------------------------

    def set_inputs(self, hoist_setpoint_mA: float, crowd_setpoint_mA: float, enable: bool = True) -> None:
        """The two analog references (mA) and the enable line for the next step."""
        self._in_val[0] = hoist_setpoint_mA
        self._in_val[1] = crowd_setpoint_mA
        if bool(enable) != self._enable:
            self._enable = bool(enable)
            self._en_val[0] = 1 if enable else 0
            self._enable_dirty = True

    def set_disturbances(self, values: Mapping[str, float]) -> None:
        """Set disturbance inputs by name (DISTURBANCE_INPUTS: `resistance_factor`,
        `hoist_jam_torque_Nm`, `crowd_jam_torque_Nm`); they hold until set again. Fault injection
        (hil/faults.py) switches them on and off on a run's timeline."""
        if not self._initialized:
            raise PlantError("the plant is closed")
        unknown = [n for n in values if n not in DISTURBANCE_INPUTS]
        if unknown:
            raise PlantError(f"no disturbance input {unknown[0]!r}; the plant has: {', '.join(DISTURBANCE_INPUTS)}")
        missing = [n for n in values if n not in self._vars]
        if missing:
            raise PlantError(f"{self.fmu_path}: the FMU has no input {missing[0]!r} (rebuild it with `hil fmu build`)")
        if not values:
            return
        vrs = (ctypes.c_uint * len(values))(*(self._vars[n].valueReference for n in values))
        vals = (ctypes.c_double * len(values))(*(float(v) for v in values.values()))
        if self._setReal(self._c, vrs, len(values), vals) > 1:
            raise PlantError(self._failure("setting the disturbance inputs failed"))

    def step(self) -> PlantOutputs:
        """Advance one communication step (k h -> (k+1) h) and return the outputs."""
        if not self._initialized:
            raise PlantError("the plant is closed")
        c = self._c
        if self._setReal(c, self._in_vr, 2, self._in_val) > 1:
            raise PlantError(self._failure("fmi2SetReal failed"))
        if self._enable_dirty:
            self._setBoolean(c, self._en_vr, 1, self._en_val)
            self._enable_dirty = False
        # the communication point is k * h, never a running sum (no drift)
        if self._doStep(c, self._k * self.step_s, self.step_s, 1) > 1:
            raise PlantError(self._failure(f"fmi2DoStep failed at t = {self._k * self.step_s:.3f} s"))
        self._k += 1
        return self._read()

    def run(self, hoist_setpoint_mA, crowd_setpoint_mA, enable=True,
            names: tuple[str, ...] = OUTPUT_NAMES) -> dict[str, np.ndarray]:
        """Step once per element of the setpoint arrays; returns the named outputs as arrays
        (row i = the outputs after step i). The batch fast path: no per-step Python objects."""
        h = np.asarray(hoist_setpoint_mA, dtype=float)
        c_mA = np.asarray(crowd_setpoint_mA, dtype=float)
        if h.shape != c_mA.shape or h.ndim != 1:
            raise PlantError("run: hoist and crowd setpoints must be 1-D arrays of one length")
        en = np.broadcast_to(np.asarray(enable, dtype=bool), h.shape)
        if not self._initialized:
            raise PlantError("the plant is closed")  # the freed instance must not be called
        if self._enable_dirty:  # an enable change from set_inputs() that no step() has sent yet
            self._setBoolean(self._c, self._en_vr, 1, self._en_val)
            self._enable_dirty = False
        n = len(h)
        unknown = [nm for nm in names if nm != "status_word" and nm not in _INDEX]
        if unknown:
            raise PlantError(f"run: no plant output {unknown[0]!r}")
        # Only the outputs asked for, written by fmi2GetReal straight into their row of `real`
        # (an address per step, no copy): per step the Python side is the pace, not the model.
        real_names = [nm for nm in dict.fromkeys(names) if nm != "status_word"]
        m = len(real_names)
        rowvr = (ctypes.c_uint * max(m, 1))(*(self._vars[nm].valueReference for nm in real_names))
        real = np.empty((n, max(m, 1)))
        status = np.empty(n, dtype=np.int32)
        row0, stride, st0 = real.ctypes.data, real.strides[0], status.ctypes.data
        cf, inv, inval, doStep = self._c, self._in_vr, self._in_val, self._doStep
        getReal, getInt, st_vr = self._getReal_at, self._getInteger_at, self._st_vr
        setReal, hstep = self._setReal, self.step_s
        k0 = self._k
        enable = self._enable
        # plain Python floats and bools: indexing numpy scalars per step costs more than the model
        for i, (hm, cm, e) in enumerate(zip(h.tolist(), c_mA.tolist(), en.tolist())):
            inval[0] = hm
            inval[1] = cm
            setReal(cf, inv, 2, inval)
            if e != enable:
                enable = self._enable = e
                self._en_val[0] = int(e)
                self._setBoolean(cf, self._en_vr, 1, self._en_val)
            if doStep(cf, (k0 + i) * hstep, hstep, 1) > 1:
                self._k = k0 + i
                raise PlantError(self._failure(f"fmi2DoStep failed at t = {(k0 + i) * hstep:.3f} s"))
            if m:
                getReal(cf, rowvr, m, row0 + i * stride)
            getInt(cf, st_vr, 1, st0 + 4 * i)
        self._k = k0 + n
        self._read()  # the latest outputs, all of them, for `outputs`
        out = {"time_s": (k0 + 1 + np.arange(n)) * hstep}
        col = {nm: j for j, nm in enumerate(real_names)}
        for name in names:
            out[name] = status.astype(np.int64) if name == "status_word" else real[:, col[name]]
        return out

    @property
    def time_s(self) -> float:
        return self._k * self.step_s

    def boulders(self) -> list[dict]:
        """The boulders the plant has, fixed at initialisation: centre (y_m, z_m) in the dig plane,
        radius_m, and source: "seeded" (`[plant] boulder_count`, `boulder_seed`: buried ones the
        scan cannot show) or "scan" (`boulders_yz`, with the bump's height_m when given)."""
        if self._boulders is None:
            vr = lambda n: self._vars[n].valueReference  # noqa: E731
            total, seeded = self._slave.getInteger([vr("boulder_total"), vr("boulder_seeded")])
            out = []
            for i in range(total):
                y, z, r = self._slave.getReal([vr(f"boulder_{i}_{c}") for c in ("y_m", "z_m", "radius_m")])
                b = {"y_m": y, "z_m": z, "radius_m": r, "source": "seeded" if i < seeded else "scan"}
                given = self._scan_boulders[i - seeded] if seeded <= i < seeded + len(self._scan_boulders) else None
                height = given.get("height_m") if isinstance(given, dict) else getattr(given, "height_m", None)
                if height is not None:
                    b["height_m"] = float(height)
                out.append(b)
            self._boulders = out
        return [dict(b) for b in self._boulders]

    @property
    def outputs(self) -> PlantOutputs:
        """The latest outputs (the initial values before the first step)."""
        return self._outputs

    def close(self) -> None:
        """Terminate and free the instance, remove the extracted FMU. Safe to call twice."""
        slave, self._slave = self._slave, None
        try:
            if slave is not None:
                try:
                    if self._initialized:
                        slave.terminate()
                except Exception as exc:  # the instance is freed regardless
                    log.warning("fmi2Terminate failed: %s", exc)
                finally:
                    slave.freeInstance()
                    try:
                        slave.freeLibrary()
                    except Exception:  # pragma: no cover
                        pass
        finally:
            self._initialized = False
            if self._tmp:
                shutil.rmtree(self._tmp, ignore_errors=True)
                self._tmp = None

    def __enter__(self) -> ShovelPlant:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):  # pragma: no cover - a safety net; close() is the contract
        try:
            self.close()
        except Exception:
            pass

    def __repr__(self) -> str:
        return f"ShovelPlant({self.fmu_path.name}, t={self.time_s:.3f} s, step {self.step_s} s)"


def status_names(status_word: int) -> list[str]:
    """The names of the bits set in a status word."""
    return [name for name, bit in STATUS_BITS.items() if status_word & bit]
