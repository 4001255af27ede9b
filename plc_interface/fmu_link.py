"""The `fmu:` link: the plant in-process behind the same PLC logic as the emulated PLC.

Lock-step: `write()` fills the holding-register image, `heartbeat()` puts the counter in it,
`read()` runs one PLC scan, which steps the plant once (one PLC cycle of simulated time). The
setpoints pass through the register codec, so they are quantised to the register's resolution
exactly as over Modbus; the feedback comes back as float64 with every plant output in
`Feedback.extra` (teeth pose, volume, fill factor, torques, energies).

URLs: `fmu:` (the project's FMU, built on first use) or `fmu:PATH/TO/ShovelDrive.fmu`.
From the LinkContext: the plan's `surface` (planner.surface.Surface), `start_yz_m=(y, z)` and the
`boulders` the scan shows (fmu.boulders, added to the machine plant's seeded ones);
without a surface the plant has no pile (free motion, no resistance), without a start pose it
starts at the rig's dig.start_y_m/start_z_m. `cycle_s` sets the scan (= plant step) length
when the runner's cycle differs from plc.cycle_s; `plant_factory` replaces the FMU.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from planner.errors import UserError
from plc_interface.link import Control, Feedback, Link, LinkContext, LinkError, Setpoints, register_link
from plc_interface.plc_logic import PlcLogic
from plc_interface.regmap import RegisterCodec

if TYPE_CHECKING:
    from hil.rig import Rig


def fmu_fault_mask() -> int:
    """The FMU status bits the PLC treats as a plant fault (the geometry fault)."""
    from fmu.plant import GEOMETRY_FAULT

    return GEOMETRY_FAULT


def fmu_plant_factory(rig: Rig, fmu_path: str | None, surface, start_yz_m,
                      step_s: float | None = None, boulders=None) -> Callable[[], Any]:
    """A factory of the FMU plant (fmu.plant.ShovelPlant), imported only when needed. The plant
    steps `step_s` (default the PLC cycle, plc.cycle_s) per call: one step per PLC scan.
    `boulders`: the boulders the scan shows (fmu.boulders), added to the plant's seeded ones."""

    def make():
        from fmu.plant import ShovelPlant, ensure_fmu

        path = fmu_path or ensure_fmu()
        return ShovelPlant(path, rig, surface=surface, start_yz_m=start_yz_m, step_s=step_s or rig.plc.cycle_s,
                           boulders_yz=boulders)

    return make


@register_link("fmu")
class FmuLink(Link):
    """The FMU plant in-process, behind PlcLogic; one write+read = one scan = one plant step."""

    def __init__(self, rig: Rig, plant_factory: Callable[[], Any], *, url: str = "fmu:",
                 plant_fault_mask: int | None = None, cycle_s: float | None = None):
        super().__init__(rig)
        self.url = url
        self.codec = RegisterCodec.from_rig(rig)
        self.cycle_s = cycle_s or rig.plc.cycle_s
        self._plant_factory = plant_factory
        self._fault_mask = plant_fault_mask
        self._plant_cm = None
        self.plant = None
        self.logic: PlcLogic | None = None
        z = rig.signal.zero_mA
        self._command = Setpoints(z, z, Control.STOP)
        self.scans = 0

    @classmethod
    def from_url(cls, url: str, ctx: LinkContext) -> FmuLink:
        """`ctx.cycle_s`: the runner's cycle when it differs from plc.cycle_s (one scan = one
        plant step of this length). The URL's path, else ctx.fmu_path, names the FMU."""
        rest = url.split(":", 1)[1] if ":" in url else ""
        if rest.startswith("//"):
            rest = rest[2:]
        fmu_path = rest or ctx.fmu_path
        factory = ctx.plant_factory or fmu_plant_factory(ctx.rig, fmu_path, ctx.surface, ctx.start_yz_m,
                                                        step_s=ctx.cycle_s, boulders=ctx.boulders)
        return cls(ctx.rig, factory, url=url, cycle_s=ctx.cycle_s)

    # -- lifecycle ------------------------------------------------------------------------------
    def open(self) -> None:
        if self.logic is not None:
            return
        try:
            made = self._plant_factory()
        except LinkError:
            raise
        except FileNotFoundError as exc:
            raise LinkError(f"{self.url}: FMU not found: {exc}") from None
        except UserError as exc:  # PlantError, BuildError: say which link failed to open
            raise LinkError(f"{self.url}: {exc}") from None
        if hasattr(made, "__enter__"):
            self._plant_cm = made
            self.plant = made.__enter__()
        else:
            self.plant = made
        mask = fmu_fault_mask() if self._fault_mask is None else self._fault_mask
        self.logic = PlcLogic(self.rig, self.plant, plant_fault_mask=mask)

    def close(self) -> None:
        if self._plant_cm is not None:
            cm, self._plant_cm = self._plant_cm, None
            cm.__exit__(None, None, None)
        self.plant = None
        self.logic = None

    # -- per cycle ------------------------------------------------------------------------------
    def write(self, setpoints: Setpoints) -> None:
        t0 = time.perf_counter()
        # Through the register codec: the same range check and quantisation as over Modbus.
        image = self.codec.encode_setpoints(setpoints, self._heartbeat)
        self._command, _ = self.codec.decode_setpoints(image)
        self.last_write_rtt_s = time.perf_counter() - t0

    def _send_heartbeat(self, value: int) -> None:
        pass  # read() hands self._heartbeat to the scan

    def read(self) -> Feedback:
        if self.logic is None:
            raise LinkError(f"{self.url}: link is not open")
        t0 = time.perf_counter()
        result = self.logic.scan(self._command, self._heartbeat, self.scans * self.cycle_s)
        self.scans += 1
        self.last_read_rtt_s = time.perf_counter() - t0
        return result.feedback

    def stop(self) -> None:
        super().stop()
        if self.logic is not None:
            self.read()  # the stop takes effect in a scan, as it would on a PLC

    @property
    def lockstep(self) -> bool:
        return True
