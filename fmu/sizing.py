"""The one rule the drives are sized by, and how the rig's drives meet Table 2 with it.

Each Table 2 limit is the matching inverter limit seen through the transmission (gear ratio i,
efficiency eta, drum or pinion radius r):

    force  F_a = T_lim eta i / r,   T_lim = overload * T_N          (inverter torque limit)
    speed  v_a = w_fs r / i,        w_fs = the speed at 20 mA       (analog full scale)
    power  P_a = eta P_lim,         P_lim = power_limit_W           (inverter power limit)

`sizing_rows(rig)` evaluates the rule on the rig's drives against Table 2 (rig `[limits]`);
docs/fmu.md lists the rows and says where Table 2 cannot agree with any rule.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

RPM = 2.0 * math.pi / 60.0


@dataclass(frozen=True)
class SizingRow:
    quantity: str  # "hoist force", ...
    rule: float  # what the rule gives for the rig's drive
    table2: float  # the Table 2 limit
    unit: str
    note: str = ""

    @property
    def error(self) -> float:
        """(rule - Table 2) / Table 2."""
        return (self.rule - self.table2) / self.table2


def sizing_rows(rig) -> list[SizingRow]:
    lim, sig = rig.limits, rig.signal
    rows = []
    for name, d, F_a, v_a, P_a, fs_rpm in (
            ("hoist", rig.drives.hoist, lim.F_ha_N, lim.v_ra_m_s, lim.P_ha_W, sig.hoist_full_scale_rpm),
            ("crowd", rig.drives.crowd, lim.F_ca_N, lim.v_ha_m_s, lim.P_ca_W, sig.crowd_full_scale_rpm)):
        k = d.gear_ratio / d.radius_m  # motor rad/s per m/s
        P_lim = d.power_limit_W or d.overload * d.rated_power_W
        rows.append(SizingRow(f"{name} force", d.overload * d.rated_torque_Nm * d.efficiency * k, F_a, "N"))
        note = ""
        if name == "crowd":  # the crowd motor also turns with the saddle (theta coupling)
            note = (f"v_ha is {v_a * k / RPM:.0f} rpm; 20 mA = {fs_rpm:.0f} rpm leaves "
                    f"{fs_rpm - v_a * k / RPM:.0f} rpm for the theta coupling")
        rows.append(SizingRow(f"{name} speed", fs_rpm * RPM / k, v_a, "m/s", note))
        rows.append(SizingRow(f"{name} power", d.efficiency * P_lim, P_a, "W",
                              f"F_a v_a = {F_a * v_a:.0f} W: " + ("the power limit binds above "
                              f"{P_a / F_a:.3f} m/s at full force" if F_a * v_a > P_a else "it cannot bind (C13)")))
    return rows
