"""The one table of the ShovelDrive FMU's variables.

`modelDescription.xml` and the C header of value references (`shovel_variables.h`, written at
build time into the FMU's `sources/`) are both generated from `variable_table()`, so the model,
its description and the Python plant cannot disagree. Parameter defaults come from the rig file
(`hil.rig.load_rig()`): the FMU's start values are the embedded rig's numbers.

Value references are counted per type (Real, Integer, Boolean) from 0 in table order; the C code
keeps one array per type indexed by value reference.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Iterable
from dataclasses import dataclass
from xml.sax.saxutils import quoteattr

from planner.surface import Surface

MODEL_IDENTIFIER = "ShovelDrive"
MAX_K = 10  # largest PRS order the FMU carries (Eq. 2, k <= 10)
MAX_SCAN_BOULDERS = 8  # boulders the FMU takes from the scan (fmu.boulders)
MAX_SEEDED_BOULDERS = 16  # rig plant.boulder_count's upper bound
MAX_BOULDERS = MAX_SEEDED_BOULDERS + MAX_SCAN_BOULDERS
# FMI 3.0 value references are unique across types: Float64 keep their index, the others are offset
VR3_INT_BASE = 10000
VR3_BOOL_BASE = 20000
VR3_TIME = 30000  # FMI 3.0's independent variable "time"
INF = math.inf


@dataclass(frozen=True)
class Variable:
    """One FMU variable. `lo`/`hi` are the range the C code enforces at initialisation."""

    name: str
    type: str  # "Real" | "Integer" | "Boolean"
    causality: str  # "parameter" | "input" | "output"
    vr: int
    unit: str | None
    start: float | int | bool | None
    description: str
    lo: float = -INF
    hi: float = INF
    lo_open: bool = False
    hi_open: bool = False


# Units used by the variables: name -> (SI base-unit exponents, factor). FMI 2.0 section 2.2.2.
UNITS: dict[str, tuple[dict[str, int], float]] = {
    "1": ({}, 1.0),
    "m": ({"m": 1}, 1.0),
    "m2": ({"m": 2}, 1.0),
    "m3": ({"m": 3}, 1.0),
    "s": ({"s": 1}, 1.0),
    "kg": ({"kg": 1}, 1.0),
    "rad": ({"rad": 1}, 1.0),
    "deg": ({"rad": 1}, math.pi / 180.0),
    "N": ({"kg": 1, "m": 1, "s": -2}, 1.0),
    "N.m": ({"kg": 1, "m": 2, "s": -2}, 1.0),
    "N.m.s": ({"kg": 1, "m": 2, "s": -1}, 1.0),
    "W": ({"kg": 1, "m": 2, "s": -3}, 1.0),
    "J": ({"kg": 1, "m": 2, "s": -2}, 1.0),
    "Pa": ({"kg": 1, "m": -1, "s": -2}, 1.0),
    "kg/m3": ({"kg": 1, "m": -3}, 1.0),
    "kg.m2": ({"kg": 1, "m": 2}, 1.0),
    "m/s": ({"m": 1, "s": -1}, 1.0),
    "m/s2": ({"m": 1, "s": -2}, 1.0),
    "rad/s": ({"rad": 1, "s": -1}, 1.0),
    "rpm": ({"rad": 1, "s": -1}, 2.0 * math.pi / 60.0),
    "rpm/s": ({"rad": 1, "s": -2}, 2.0 * math.pi / 60.0),
    "mA": ({"A": 1}, 1e-3),
}

# Integer-coded choices of the rig's [plant] section (their index is the FMU parameter's value)
RESISTANCE_LAWS = ("planner", "machine")
FORCE_MEASUREMENTS = ("load_cell", "torque")

POS = {"lo": 0.0, "lo_open": True}
NONNEG = {"lo": 0.0}


# Parameters taken from the rig: (name, unit, getter, bounds, description).
# The drive rows, once per drive: (key of [drives.hoist] / [drives.crowd], unit, bounds,
# description with {d} for the drive, or one description per drive).
DRIVE_PARAMS: list[tuple] = [
    ("rated_power_W", "W", POS, "{d} motor rated power; limit = overload * rated power"),
    ("rated_torque_Nm", "N.m", POS, "{d} motor rated torque T_N"),
    ("overload", "1", {"lo": 1.0, "hi": 5.0}, "{d} inverter overload; torque limit = overload * T_N"),
    ("gear_ratio", "1", POS, "{d} gear ratio i (motor / drum or pinion)"),
    ("efficiency", "1", {"lo": 0.0, "lo_open": True, "hi": 1.0}, "{d} gear efficiency (constant torque factor)"),
    ("radius_m", "m", POS, {"hoist": "hoist drum radius", "crowd": "crowd pinion radius"}),
    ("inertia_kgm2", "kg.m2", POS, "{d} motor-side inertia"),
    ("speed_loop_bandwidth_rad_s", "rad/s", POS, "{d} speed-loop crossover w_c (K_p = J w_c, K_i = J w_c^2/4)"),
    ("ramp_rpm_s", "rpm/s", POS, "{d} inverter reference ramp"),
    ("current_lag_s", "s", POS, "{d} current-loop first-order lag"),
    ("analog_filter_s", "s", NONNEG, "{d} analog-input smoothing time constant (0 = off)"),
    ("theta_coupling", "1", {"lo": -1.0, "hi": 1.0}, "{d} motor speed = i (v / radius + coupling * theta_dot)"),
    ("power_limit_W", "W", NONNEG, "{d} inverter power limit at the motor shaft (0 = overload * rated power)"),
    ("coulomb_friction_Nm", "N.m", NONNEG, "{d} gear Coulomb friction, referred to the motor shaft"),
    ("viscous_friction_Nms", "N.m.s", NONNEG, "{d} gear viscous friction, referred to the motor shaft"),
    ("backdriven_efficiency", "1", {"lo": 0.0, "hi": 1.0}, "{d} gear efficiency when the load drives the motor (0 = same as {d}_efficiency)"),
    ("motor_efficiency", "1", {"lo": 0.0, "lo_open": True, "hi": 1.0}, "{d} motor efficiency at rated load (electrical energy: copper and iron losses)"),
]


def _drive_params(which: str) -> list[tuple]:
    # Runs once at import, before any test can see it (mutmut cannot mutate it usefully); the
    # rows it expands are checked by name in tests/test_fmu_parameters.py.
    def g(attr):  # pragma: no mutate
        return lambda rig: getattr(getattr(rig.drives, which), attr)  # pragma: no mutate

    return [(f"{which}_{key}", unit, g(key), bounds, desc[which] if isinstance(desc, dict) else desc.format(d=which))  # pragma: no mutate
            for key, unit, bounds, desc in DRIVE_PARAMS]  # pragma: no mutate


RIG_REAL_PARAMS: list[tuple] = [
    ("L_m1_m", "m", lambda r: r.structure.L_m1_m, POS, "boom foot -> crowd shaft O along the boom [T1]"),
    ("L_m2_m", "m", lambda r: r.structure.L_m2_m, POS, "O -> sheave centre B along the boom [T1]"),
    ("sheave_radius_m", "m", lambda r: r.structure.sheave_radius_m, POS, "sheave radius r_h [T1]"),
    ("L_h_m", "m", lambda r: r.structure.L_h_m, POS, "dipper handle length [T1]"),
    ("L_d_m", "m", lambda r: r.structure.L_d_m, POS, "dipper length E -> teeth [T1]"),
    ("H_m", "m", lambda r: r.structure.H_m, POS, "height of O above ground [T1]"),
    ("m_h_kg", "kg", lambda r: r.structure.m_h_kg, POS, "handle mass [T1]"),
    ("m_0_kg", "kg", lambda r: r.structure.m_0_kg, POS, "empty dipper mass [T1]"),
    ("boom_angle_deg", "deg", lambda r: r.structure.boom_angle_deg, {"lo": 0.0, "hi": 90.0, "lo_open": True, "hi_open": True}, "boom angle alpha_b [T1]"),
    ("boom_foot_y_m", "m", lambda r: r.structure.boom_foot_y_m, {}, "boom foot ahead of the slew axis [X]"),
    ("gravity_m_s2", "m/s2", lambda r: r.structure.gravity_m_s2, POS, "gravity"),
    ("density_kg_m3", "kg/m3", lambda r: r.material.density_kg_m3, NONNEG, "loose material density rho (0 = no load growth)"),
    ("K1_Pa", "Pa", lambda r: r.material.K1_Pa, NONNEG, "specific cutting resistance K1"),
    ("psi", "1", lambda r: r.material.psi, NONNEG, "F_n = psi * F_t"),
    ("dipper_width_m", "m", lambda r: r.material.dipper_width_m, POS, "cut width b"),
    ("v_smooth_m_s", "m/s", lambda r: r.material.v_smooth_m_s, POS, "F_t ramps in with tanh(|v_teeth| / v_smooth)"),
    ("resistance_field_amplitude", "1", lambda r: r.material.resistance_field_amplitude, {"lo": 0.0, "hi": 1.0}, "relative amplitude of the random field on K1"),
    ("resistance_depth_exponent", "1", lambda r: r.plant.resistance_depth_exponent, {"lo": 1.0, "hi": 2.0}, "machine law: F_t grows as h^n (Zelenin: n = 1.35)"),
    ("resistance_reference_depth_m", "m", lambda r: r.plant.resistance_reference_depth_m, POS, "machine law: depth at which the specific resistance is K1"),
    ("resistance_angle_coeff_per_deg", "1", lambda r: r.plant.resistance_angle_coeff_per_deg, {"lo": 0.0, "hi": 0.05}, "machine law: F_t ~ (1 + c delta), delta the cutting angle in degrees (Zelenin: 0.0075)"),
    ("resistance_reference_angle_deg", "deg", lambda r: r.plant.resistance_reference_angle_deg, {"lo": 0.0, "hi": 90.0}, "machine law: cutting angle at which the specific resistance is K1"),
    ("resistance_inertia_factor", "1", lambda r: r.plant.resistance_inertia_factor, {"lo": 0.0, "hi": 10.0}, "machine law: N_a of the inertial term rho v^2 b h N_a (Reece)"),
    ("fill_efficiency", "1", lambda r: r.plant.fill_efficiency, {"lo": 0.0, "lo_open": True, "hi": 1.0}, "share of the swept material that enters the empty dipper"),
    ("fill_hindrance_exponent", "1", lambda r: r.plant.fill_hindrance_exponent, {"lo": 0.0, "hi": 20.0}, "inflow * (1 - (V / V_heaped)^n): the fuller the dipper, the less enters (0 = off)"),
    ("heap_factor", "1", lambda r: r.plant.heap_factor, {"lo": 1.0, "hi": 3.0}, "heaped capacity / V_n"),
    ("spill_time_s", "s", lambda r: r.plant.spill_time_s, NONNEG, "material above the capacity spills with this time constant (0 = no spill)"),
    ("spill_elevation_deg", "deg", lambda r: r.plant.spill_elevation_deg, {"lo": -90.0, "hi": 90.0}, "handle elevation (theta - 90 deg) at which an uncut dipper holds only V_n"),
    ("heaped_elevation_deg", "deg", lambda r: r.plant.heaped_elevation_deg, {"lo": -90.0, "hi": 90.0}, "handle elevation at which an uncut dipper holds its heaped capacity"),
    ("load_start_frac", "1", lambda r: r.plant.load_start_frac, {"lo": 0.0, "hi": 1.0}, "the load lies on the dipper from r + load_start_frac L_d ..."),
    ("load_end_frac", "1", lambda r: r.plant.load_end_frac, {"lo": 0.0, "hi": 1.0}, "... to r + load_end_frac L_d (uniform)"),
    ("boulder_radius_m", "m", lambda r: r.plant.boulder_radius_m, POS, "radius of a boulder in the pile"),
    ("boulder_factor", "1", lambda r: r.plant.boulder_factor, {"lo": 1.0, "hi": 20.0}, "cutting resistance at a boulder's centre, in units of the surrounding material's"),
    ("boulder_depth_m", "m", lambda r: r.plant.boulder_depth_m, NONNEG, "boulders lie up to this depth below the surface"),
    ("boulder_y_min_m", "m", lambda r: r.plant.boulder_y_m[0], {}, "boulders lie between y = boulder_y_min_m ..."),
    ("boulder_y_max_m", "m", lambda r: r.plant.boulder_y_m[1], {}, "... and boulder_y_max_m"),
    *_drive_params("hoist"),
    *_drive_params("crowd"),
    ("deadband_rpm", "rpm", lambda r: r.signal.deadband_rpm, NONNEG, "speed commands below this do not move the motor [P]"),
    ("analog_output_delay_s", "s", lambda r: r.signal.analog_output_delay_s, {"lo": 0.0, "hi": 0.1}, "PLC analog-output update delay (transport delay of the references)"),
    ("hoist_full_scale_rpm", "rpm", lambda r: r.signal.hoist_full_scale_rpm, POS, "hoist speed at 20 mA"),
    ("crowd_full_scale_rpm", "rpm", lambda r: r.signal.crowd_full_scale_rpm, POS, "crowd speed at 20 mA"),
    ("ne43_valid_low_mA", "mA", lambda r: r.signal.ne43_valid_mA[0], NONNEG, "NAMUR NE43 lower end of the valid range (4-20 mA only)"),
    ("ne43_valid_high_mA", "mA", lambda r: r.signal.ne43_valid_mA[1], NONNEG, "NAMUR NE43 upper end of the valid range"),
    ("ne43_fault_low_mA", "mA", lambda r: r.signal.ne43_fault_mA[0], NONNEG, "NAMUR NE43: below this is a wire break"),
    ("ne43_fault_high_mA", "mA", lambda r: r.signal.ne43_fault_mA[1], NONNEG, "NAMUR NE43: above this is a short circuit"),
    ("internal_step_s", "s", lambda r: r.fmu.internal_step_s, {"lo": 1e-5, "hi": 0.01}, "fixed internal step; communication steps are multiples of it"),
    ("sensor_noise_rpm", "rpm", lambda r: r.fmu.sensor_noise_rpm, NONNEG, "white noise (std) on the speed outputs"),
    ("sensor_noise_N", "N", lambda r: r.fmu.sensor_noise_N, NONNEG, "white noise (std) on the force outputs"),
    ("V_n_m3", "m3", lambda r: r.limits.V_n_m3, POS, "nominal dipper capacity (fill factor = V / V_n) [T2]"),
    ("plane_x_m", "m", lambda r: r.dig.plane_x_m, {}, "the dig happens in the vertical plane x = plane_x_m"),
    ("start_teeth_y_m", "m", lambda r: r.dig.start_y_m, {}, "teeth y at t = 0 (start pose)"),
    ("start_teeth_z_m", "m", lambda r: r.dig.start_z_m, {}, "teeth z at t = 0 (start pose)"),
]

RIG_INT_PARAMS: list[tuple] = [
    ("resistance_field_seed", None, lambda r: r.material.resistance_field_seed, NONNEG, "seed of the resistance field"),
    ("noise_seed", None, lambda r: r.fmu.noise_seed, NONNEG, "seed of the sensor noise"),
    ("resistance_law", None, lambda r: RESISTANCE_LAWS.index(r.plant.resistance_law), {"lo": 0, "hi": len(RESISTANCE_LAWS) - 1}, "0: the planner's K1 b h; 1: the machine's (Zelenin depth and angle, Reece inertia)"),
    ("boulder_count", None, lambda r: r.plant.boulder_count, {"lo": 0, "hi": 16}, "boulders in the pile (0 = none)"),
    ("boulder_seed", None, lambda r: r.plant.boulder_seed, NONNEG, "seed of the boulders' positions"),
    ("inverter_adc_bits", None, lambda r: r.signal.inverter_adc_bits, {"lo": 0, "hi": 24}, "inverter analog-input resolution over 0-20 mA (0 = exact)"),
    ("hoist_encoder_ppr", None, lambda r: r.drives.hoist.encoder_ppr, {"lo": 0, "hi": 1 << 20}, "hoist encoder pulses per revolution, x4 decoded (0 = exact speed)"),
    ("crowd_encoder_ppr", None, lambda r: r.drives.crowd.encoder_ppr, {"lo": 0, "hi": 1 << 20}, "crowd encoder pulses per revolution, x4 decoded (0 = exact speed)"),
    ("force_measurement", None, lambda r: FORCE_MEASUREMENTS.index(r.plant.force_measurement), {"lo": 0, "hi": len(FORCE_MEASUREMENTS) - 1}, "hoist_force_N/crowd_force_N are 0: load cells; 1: the inverters' torque estimates"),
]

RIG_BOOL_PARAMS: list[tuple] = [
    ("resistance_field_enabled", lambda r: r.material.resistance_field_enabled, "random field on K1 on"),
    ("signal_4_20mA", lambda r: r.signal.range == "4-20mA", "4-20 mA live zero with NAMUR NE43 wire-break detection (else 0-20 mA)"),
]

SURFACE_REAL = [
    ("surface_x_c_m", "m", 0.0, {}, "surface centring x_c (u = (x - x_c) / x_s)"),
    ("surface_x_s_m", "m", 1.0, POS, "surface scaling x_s"),
    ("surface_y_c_m", "m", 0.0, {}, "surface centring y_c (w = (y - y_c) / y_s)"),
    ("surface_y_s_m", "m", 1.0, POS, "surface scaling y_s"),
]

# Boulders the scan shows (fmu.boulders.boulders_from_scan), set by ShovelPlant(boulders_yz=...)
SCAN_BOULDER_REAL = [v for i in range(MAX_SCAN_BOULDERS) for v in (
    (f"scan_boulder_{i}_y_m", "m", 0.0, {}, f"boulder {i} from the scan: centre y"),
    (f"scan_boulder_{i}_z_m", "m", 0.0, {}, f"boulder {i} from the scan: centre z"),
    (f"scan_boulder_{i}_radius_m", "m", 0.0, NONNEG, f"boulder {i} from the scan: radius (0 = boulder_radius_m)"))]

# The boulders the plant has (seeded first, then the scan's), fixed at initialisation: what a
# recording and a report say the plant dug into (fmu.plant.ShovelPlant.boulders()). Not among
# REAL_OUTPUTS: they do not change, so the per-step paths do not read them.
BOULDER_OUTPUTS = [v for i in range(MAX_BOULDERS) for v in (
    (f"boulder_{i}_y_m", "m", f"boulder {i} of the plant: centre y (0 past boulder_total)"),
    (f"boulder_{i}_z_m", "m", f"boulder {i} of the plant: centre z"),
    (f"boulder_{i}_radius_m", "m", f"boulder {i} of the plant: radius"))]
BOULDER_INT_OUTPUTS = [
    ("boulder_total", "boulders the plant has: boulder_seeded of them seeded, then those from the scan"),
    ("boulder_seeded", "boulders seeded by boulder_count and boulder_seed (the first boulder_seeded of boulder_*)"),
]

INPUTS = [
    ("hoist_setpoint_mA", "Real", "mA", 0.0, "hoist inverter analog speed reference"),
    ("crowd_setpoint_mA", "Real", "mA", 0.0, "crowd inverter analog speed reference"),
    ("enable", "Boolean", None, True, "drives enabled; false applies the brakes (motors held at zero speed)"),
    # disturbances a test switches on at a time (hil/faults.py: resistance_spike, motor_stall)
    ("resistance_factor", "Real", "1", 1.0, "multiplier on the digging resistance F_t and F_n (hard rock, a boulder; 1 = the pile's own)"),
    ("hoist_jam_torque_Nm", "Real", "N.m", 0.0, "load torque at the hoist motor shaft against its rotation (a jammed drum or gear; above the torque limit the motor stalls)"),
    ("crowd_jam_torque_Nm", "Real", "N.m", 0.0, "load torque at the crowd motor shaft against its rotation (a jammed pinion or gear)"),
]

# The inputs fault injection sets by name (fmu.plant.ShovelPlant.set_disturbances)
DISTURBANCE_INPUTS: tuple[str, ...] = ("resistance_factor", "hoist_jam_torque_Nm", "crowd_jam_torque_Nm")
assert set(DISTURBANCE_INPUTS) <= {i[0] for i in INPUTS}

# Outputs; the first 18 Reals and status_word are the plant's contract (fmu.plant.OUTPUT_NAMES).
REAL_OUTPUTS = [
    ("hoist_speed_rpm", "rpm", "hoist motor speed (reeling in positive)"),
    ("crowd_speed_rpm", "rpm", "crowd motor speed (crowding out positive)"),
    ("hoist_force_N", "N", "rope tension at the handle end"),
    ("crowd_force_N", "N", "rack force along the handle"),
    ("hoist_torque_Nm", "N.m", "hoist motor torque"),
    ("crowd_torque_Nm", "N.m", "crowd motor torque"),
    ("hoist_power_W", "W", "hoist motor shaft power (torque * speed)"),
    ("crowd_power_W", "W", "crowd motor shaft power (torque * speed)"),
    ("rope_speed_m_s", "m/s", "rope speed v_r (reeling in positive)"),
    ("handle_speed_m_s", "m/s", "handle speed r_dot (crowding out positive)"),
    ("teeth_y_m", "m", "teeth y"),
    ("teeth_z_m", "m", "teeth z"),
    ("r_m", "m", "handle extension r (O -> handle end E)"),
    ("theta_rad", "rad", "handle angle from the downward vertical"),
    ("volume_m3", "m3", "loaded volume V"),
    ("fill_factor", "1", "V / V_n"),
    ("hoist_energy_J", "J", "E_h of Eq. 15: integral of rope tension times rope speed (load side)"),
    ("crowd_energy_J", "J", "E_c of Eq. 16: integral of rack force times handle speed (load side)"),
    ("theta_dot_rad_s", "rad/s", "handle angular speed"),
    ("rope_length_m", "m", "rope length from the sheave reference point to E"),
    ("rope_angle_rad", "rad", "angle between rope and handle (varpi)"),
    ("cut_depth_m", "m", "cut depth h = (f_s - z_teeth)+"),
    ("tangential_resistance_N", "N", "tangential digging resistance F_t"),
    ("normal_resistance_N", "N", "normal digging resistance F_n"),
    ("hoist_reference_rpm", "rpm", "hoist inverter speed reference after deadband and ramp"),
    ("crowd_reference_rpm", "rpm", "crowd inverter speed reference after deadband and ramp"),
    ("kinetic_energy_J", "J", "kinetic energy of handle and dipper (without the motors)"),
    ("potential_energy_J", "J", "potential energy of handle and dipper relative to O"),
    ("resistance_work_J", "J", "work done against the digging resistance"),
    ("hoist_shaft_energy_J", "J", "integral of the hoist motor shaft power (torque * speed)"),
    ("crowd_shaft_energy_J", "J", "integral of the crowd motor shaft power (torque * speed)"),
    ("hoist_electrical_energy_J", "J", "hoist motor electrical input: shaft energy + copper and iron losses"),
    ("crowd_electrical_energy_J", "J", "crowd motor electrical input: shaft energy + copper and iron losses"),
    ("hoist_gear_loss_J", "J", "energy lost in the hoist gear (efficiency, friction and a jam)"),
    ("crowd_gear_loss_J", "J", "energy lost in the crowd gear (efficiency, friction and a jam)"),
    ("crowd_rack_moment_work_J", "J", "work of the crowd rack's moment about O (kappa r_p F_c theta_dot), not in Eq. 16"),
    ("motor_kinetic_energy_J", "J", "kinetic energy of the two motors (J w^2 / 2)"),
    ("material_energy_J", "J", "kinetic + potential energy the material had when it entered the dipper (net of spill)"),
    ("hoist_load_cell_N", "N", "rope tension at the handle end (what a load cell reads, without noise)"),
    ("crowd_load_cell_N", "N", "rack force along the handle (what a load cell reads, without noise)"),
    ("swept_volume_m3", "m3", "volume swept by the teeth (2-D Eq. 11, what the planner calls V)"),
    ("spilled_volume_m3", "m3", "material spilled from the dipper so far"),
    ("load_mass_kg", "kg", "mass of the material in the dipper"),
    ("cutting_angle_deg", "deg", "angle between the dipper's axis and the teeth's path"),
]
INT_OUTPUTS = [("status_word", "status bits, see docs/fmu.md")]

# The status_word bits, in bit order: the C header's ST_* and fmu.plant's StatusBit are generated
# from this one list (docs/fmu.md lists them too).
STATUS_BITS: tuple[tuple[str, str], ...] = (
    ("enabled", "drives enabled and running (brakes open)"),
    ("braked", "brakes applied: disabled, faulted, or before the first step"),
    ("hoist_torque_limit", "the hoist speed loop hit its torque limit during the step"),
    ("crowd_torque_limit", "the crowd speed loop hit its torque limit during the step"),
    ("hoist_power_limit", "the hoist hit its power limit during the step"),
    ("crowd_power_limit", "the crowd hit its power limit during the step"),
    ("slack_rope", "rope tension below zero during the step"),
    ("hoist_wire_break", "NE43 fault on the hoist reference (latched)"),
    ("crowd_wire_break", "NE43 fault on the crowd reference (latched)"),
    ("cutting", "teeth below the pile surface"),
    ("geometry_fault", "the motion left the modelled envelope; brakes applied"),
    ("hoist_deadband", "a non-zero hoist command below the deadband was suppressed"),
    ("crowd_deadband", "a non-zero crowd command below the deadband was suppressed"),
    ("spilling", "material is spilling from the dipper"),
    ("boulder", "the teeth meet a seeded boulder, or the slice being cut holds one the scan shows"),
)


def surface_beta_name(i: int, j: int) -> str:
    return f"surface_beta_{i}{j}"


def variable_table(rig=None) -> tuple[Variable, ...]:
    """Every variable in ModelVariables order, start values from `rig` (default: embedded)."""
    if rig is None:
        from hil.rig import load_rig

        rig = load_rig()
    out: list[Variable] = []
    n = {"Real": 0, "Integer": 0, "Boolean": 0}

    def add(name, typ, causality, unit, start, desc, bounds=None):
        out.append(Variable(name, typ, causality, n[typ], unit, start, desc, **(bounds or {})))
        n[typ] += 1

    for name, typ, unit, start, desc in INPUTS:
        add(name, typ, "input", unit, start, desc)
    for name, unit, get, bounds, desc in RIG_REAL_PARAMS:
        add(name, "Real", "parameter", unit, float(get(rig)), desc, bounds)
    for name, unit, get, bounds, desc in SURFACE_REAL:
        add(name, "Real", "parameter", unit, float(get), desc, bounds)
    for i in range(MAX_K):
        for j in range(MAX_K):
            add(surface_beta_name(i, j), "Real", "parameter", "m", 0.0,
                f"PRS coefficient beta[{i},{j}] of u^{i} w^{j} (Eq. 2)")
    for name, unit, start, bounds, desc in SCAN_BOULDER_REAL:
        add(name, "Real", "parameter", unit, start, desc, bounds)
    add("surface_k", "Integer", "parameter", None, 0, "PRS order k (0 = no pile)", {"lo": 0, "hi": MAX_K})
    add("scan_boulder_count", "Integer", "parameter", None, 0, "boulders taken from the scan (scan_boulder_*)",
        {"lo": 0, "hi": MAX_SCAN_BOULDERS})
    for name, unit, get, bounds, desc in RIG_INT_PARAMS:
        add(name, "Integer", "parameter", unit, int(get(rig)), desc, bounds)
    for name, get, desc in RIG_BOOL_PARAMS:
        add(name, "Boolean", "parameter", None, bool(get(rig)), desc)
    for name, unit, desc in REAL_OUTPUTS:
        add(name, "Real", "output", unit, None, desc)
    for name, desc in INT_OUTPUTS:
        add(name, "Integer", "output", None, None, desc)
    for name, unit, desc in BOULDER_OUTPUTS:
        add(name, "Real", "output", unit, None, desc)
    for name, desc in BOULDER_INT_OUTPUTS:
        add(name, "Integer", "output", None, None, desc)
    return tuple(out)


# The `ideal` plant set: the FMU parameters that make the plant the planner's model (Eq. 10, the
# planner's resistance law and swept volume, ideal load cells). Everything else (structure,
# drives' speed loops and limits, signal chain up to the deadband) is the rig's, as for `machine`.
def ideal_overrides() -> dict[str, float | int | bool]:
    vals: dict[str, float | int | bool] = {
        "resistance_law": RESISTANCE_LAWS.index("planner"), "resistance_field_enabled": False,
        "boulder_count": 0, "scan_boulder_count": 0, "fill_efficiency": 1.0, "fill_hindrance_exponent": 0.0, "spill_time_s": 0.0,
        "load_start_frac": 0.0, "load_end_frac": 1.0,
        "force_measurement": FORCE_MEASUREMENTS.index("load_cell"),
        "sensor_noise_rpm": 0.0, "sensor_noise_N": 0.0, "inverter_adc_bits": 0, "analog_output_delay_s": 0.0,
    }
    for d in ("hoist", "crowd"):
        vals.update({f"{d}_coulomb_friction_Nm": 0.0, f"{d}_viscous_friction_Nms": 0.0,
                     f"{d}_backdriven_efficiency": 0.0, f"{d}_encoder_ppr": 0})
    return vals


PLANT_SETS = ("machine", "ideal")


def parameter_values(rig, surface: Surface | None = None,
                     start_yz_m: tuple[float, float] | None = None,
                     boulders_yz: list[tuple[float, float]] | None = None) -> dict[str, float | int | bool]:
    """Values of every parameter for `rig` (its `[plant] set`), `surface` (None = no pile), the
    start pose and the boulders the scan shows (`boulders_yz`, centres in the dig plane)."""
    vals: dict[str, float | int | bool] = {}
    for name, _u, get, _b, _d in RIG_REAL_PARAMS:
        vals[name] = float(get(rig))
    for name, _u, get, _b, _d in RIG_INT_PARAMS:
        vals[name] = int(get(rig))
    for name, get, _d in RIG_BOOL_PARAMS:
        vals[name] = bool(get(rig))
    if rig.plant.set == "ideal":
        vals.update(ideal_overrides())
    if start_yz_m is not None:
        vals["start_teeth_y_m"], vals["start_teeth_z_m"] = float(start_yz_m[0]), float(start_yz_m[1])
    vals.update(surface_values(surface))
    found = [scan_boulder_yzr(b) for b in list(boulders_yz or [])[:MAX_SCAN_BOULDERS]]
    vals["scan_boulder_count"] = len(found)
    for i in range(MAX_SCAN_BOULDERS):
        y, z, r = found[i] if i < len(found) else (0.0, 0.0, 0.0)
        vals[f"scan_boulder_{i}_y_m"], vals[f"scan_boulder_{i}_z_m"] = float(y), float(z)
        vals[f"scan_boulder_{i}_radius_m"] = float(r)
    if rig.plant.set == "ideal":
        vals["scan_boulder_count"] = 0
    return vals


def scan_boulder_yzr(b) -> tuple[float, float, float]:
    """(y, z, radius) of a boulder given as a `fmu.boulders.ScanBoulder`, a dict with y_m, z_m
    (radius_m), or a (y, z[, radius]) pair; radius 0 = the rig's boulder_radius_m."""
    if isinstance(b, dict):
        return float(b["y_m"]), float(b["z_m"]), float(b.get("radius_m", 0.0))
    if hasattr(b, "y_m"):
        return float(b.y_m), float(b.z_m), float(getattr(b, "radius_m", 0.0))
    y, z, *r = b
    return float(y), float(z), float(r[0]) if r else 0.0


def surface_values(surface: Surface | None) -> dict[str, float | int]:
    """The surface parameters of a PRS surface (Eq. 2, centred/scaled coordinates)."""
    vals: dict[str, float | int] = {surface_beta_name(i, j): 0.0 for i in range(MAX_K) for j in range(MAX_K)}
    if surface is None:
        vals.update(surface_k=0, surface_x_c_m=0.0, surface_x_s_m=1.0, surface_y_c_m=0.0, surface_y_s_m=1.0)
        return vals
    k = surface.k
    if k > MAX_K or surface.beta.shape != (k, k):
        from fmu.plant import PlantError

        raise PlantError(f"surface: the FMU carries PRS orders up to k = {MAX_K}, got beta of shape {surface.beta.shape}")
    for i in range(k):
        for j in range(k):
            vals[surface_beta_name(i, j)] = float(surface.beta[i, j])
    vals.update(surface_k=k, surface_x_c_m=float(surface.x_c), surface_x_s_m=float(surface.x_s),
                surface_y_c_m=float(surface.y_c), surface_y_s_m=float(surface.y_s))
    return vals


# ---------------------------------------------------------------------------------------------
# Generators


def _c_double(x: float) -> str:
    if x == INF:
        return "HUGE_VAL"
    if x == -INF:
        return "(-HUGE_VAL)"
    return repr(float(x))


def _by_type(table: Iterable[Variable], typ: str) -> list[Variable]:
    return [v for v in table if v.type == typ]


CAUSALITY_CODE = {"parameter": 0, "input": 1, "output": 2}


def c_header(table: tuple[Variable, ...], guid: str) -> str:
    """The C header `shovel_variables.h`: value references, start values, names and ranges."""
    lines = [
        "/* Generated by fmu/variables.py from the rig file. Do not edit. */",
        "#ifndef SHOVEL_VARIABLES_H",
        "#define SHOVEL_VARIABLES_H",
        "#include <math.h>",
        f'#define MODEL_GUID "{guid}"',
        f"#define MAX_K {MAX_K}",
        f"#define MAX_SCAN_BOULDERS {MAX_SCAN_BOULDERS}",
        f"#define MAX_SEEDED_BOULDERS {MAX_SEEDED_BOULDERS}",
        f"#define MAX_BOULDERS {MAX_BOULDERS}",
        f"#define VR3_INT_BASE {VR3_INT_BASE}u",
        f"#define VR3_BOOL_BASE {VR3_BOOL_BASE}u",
        f"#define VR3_TIME {VR3_TIME}u",
    ]
    # the boulders' value references by name, one array per coordinate (the C code indexes
    # these, never an offset from the first)
    for arr, fmt, n in (("R_SCAN_BOULDER", "scan_boulder_{i}_{c}", MAX_SCAN_BOULDERS), ("R_BOULDER", "boulder_{i}_{c}", MAX_BOULDERS)):
        for c in ("y_m", "z_m", "radius_m"):
            names = ", ".join("R_" + fmt.format(i=i, c=c) for i in range(n))
            lines.append(f"#define {arr}_{c.split('_')[0].upper()}_VRS {{{names}}}")
    lines += [f"#define ST_{name.upper()} (1u << {bit})  /* {desc} */" for bit, (name, desc) in enumerate(STATUS_BITS)]
    for typ, prefix, ctype in (("Real", "R", "double"), ("Integer", "I", "int"), ("Boolean", "B", "int")):
        vs = _by_type(table, typ)
        lines.append(f"#define N_{prefix} {len(vs)}")
        for v in vs:
            lines.append(f"#define {prefix}_{v.name} {v.vr}")

        def start(v, ctype=ctype):
            if v.start is None:
                return "0"
            if ctype == "double":
                return _c_double(v.start)
            return str(int(v.start))

        lines.append(f"static const {ctype} {prefix}_START[N_{prefix}] = {{{', '.join(start(v) for v in vs)}}};")
        lines.append(f"static const char *const {prefix}_NAME[N_{prefix}] = {{{', '.join(chr(34) + v.name + chr(34) for v in vs)}}};")
        lines.append(f"static const unsigned char {prefix}_CAUSALITY[N_{prefix}] = {{{', '.join(str(CAUSALITY_CODE[v.causality]) for v in vs)}}};")
        lines.append(f"static const double {prefix}_LO[N_{prefix}] = {{{', '.join(_c_double(v.lo) for v in vs)}}};")
        lines.append(f"static const double {prefix}_HI[N_{prefix}] = {{{', '.join(_c_double(v.hi) for v in vs)}}};")
        lines.append(f"static const unsigned char {prefix}_OPEN[N_{prefix}] = {{{', '.join(str(int(v.lo_open) | 2 * int(v.hi_open)) for v in vs)}}};")
    lines.append("#endif")
    return "\n".join(lines) + "\n"


def _start_attr(v: Variable) -> str:
    if v.start is None:
        return ""
    if v.type == "Boolean":
        return f' start="{"true" if v.start else "false"}"'
    if v.type == "Integer":
        return f' start="{int(v.start)}"'
    return f' start="{float(v.start)!r}"'


def model_description_xml(table: tuple[Variable, ...], guid: str, step_s: float = 0.01,
                          description: str = "Hoist and crowd drives of an electric rope shovel") -> str:
    """modelDescription.xml (FMI 2.0 co-simulation) for the variable table."""
    used_units = sorted({v.unit for v in table if v.unit})
    out = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        "<fmiModelDescription",
        '  fmiVersion="2.0"',
        f'  modelName="{MODEL_IDENTIFIER}"',
        f'  guid="{guid}"',
        f"  description={quoteattr(description)}",
        '  generationTool="shovel-hil fmu/build.py"',
        '  variableNamingConvention="flat">',
        f'  <CoSimulation modelIdentifier="{MODEL_IDENTIFIER}" canHandleVariableCommunicationStepSize="true"',
        '    canInterpolateInputs="false" maxOutputDerivativeOrder="0" canGetAndSetFMUstate="false"',
        '    canSerializeFMUstate="false" providesDirectionalDerivative="false"',
        '    canBeInstantiatedOnlyOncePerProcess="false" canNotUseMemoryManagementFunctions="false">',
        "    <SourceFiles>",
        '      <File name="model.c"/>',
        '      <File name="fmi_core.c"/>',
        '      <File name="fmi2Functions.c"/>',
        "    </SourceFiles>",
        "  </CoSimulation>",
        "  <UnitDefinitions>",
    ]
    out += _unit_definitions(used_units)
    out += [
        "  </UnitDefinitions>",
        "  <LogCategories>",
        '    <Category name="logStatusError" description="errors: rejected parameters, bad call sequences"/>',
        '    <Category name="logStatusWarning" description="warnings"/>',
        '    <Category name="logEvents" description="drive events: faults, brakes"/>',
        "  </LogCategories>",
        f'  <DefaultExperiment startTime="0.0" stopTime="14.0" stepSize="{step_s!r}"/>',
        "  <ModelVariables>",
    ]
    outputs = []
    for idx, v in enumerate(table, start=1):
        variability = {"parameter": "fixed", "input": "continuous" if v.type == "Real" else "discrete",
                       "output": "continuous" if v.type == "Real" else "discrete"}[v.causality]
        if v.causality == "output":
            outputs.append(idx)
        unit = f' unit="{v.unit}"' if (v.unit and v.type == "Real") else ""
        out.append(f'    <ScalarVariable name="{v.name}" valueReference="{v.vr}" causality="{v.causality}" '
                   f'variability="{variability}" description={quoteattr(v.description)}>')
        out.append(f"      <{v.type}{unit}{_start_attr(v)}/>")
        out.append("    </ScalarVariable>")
    out += ["  </ModelVariables>", "  <ModelStructure>", "    <Outputs>"]
    out += [f'      <Unknown index="{i}"/>' for i in outputs]
    out += ["    </Outputs>", "    <InitialUnknowns>"]
    out += [f'      <Unknown index="{i}"/>' for i in outputs]
    out += ["    </InitialUnknowns>", "  </ModelStructure>", "</fmiModelDescription>"]
    return "\n".join(out) + "\n"



def _unit_definitions(used_units) -> list[str]:
    """The <Unit> elements (same in FMI 2.0 and 3.0) for the units the variables use."""
    lines = []
    for u in used_units:
        exps, factor = UNITS[u]
        attrs = "".join(f' {k}="{e}"' for k, e in exps.items())
        if factor != 1.0:
            attrs += f' factor="{factor!r}"'
        lines.append(f'    <Unit name="{u}"><BaseUnit{attrs}/></Unit>')
    return lines

def vr3(v: Variable) -> int:
    """The variable's FMI 3.0 value reference."""
    return v.vr + {"Real": 0, "Integer": VR3_INT_BASE, "Boolean": VR3_BOOL_BASE}[v.type]


FMI3_TYPE = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean"}


def model_description_xml3(table: tuple[Variable, ...], token: str, step_s: float = 0.01, internal_step_s: float = 0.001,
                           description: str = "Hoist and crowd drives of an electric rope shovel") -> str:
    """modelDescription.xml (FMI 3.0 co-simulation) for the variable table."""
    used_units = sorted({v.unit for v in table if v.unit and v.type == "Real"} | {"s"})
    out = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        "<fmiModelDescription",
        '  fmiVersion="3.0"',
        f'  modelName="{MODEL_IDENTIFIER}"',
        f'  instantiationToken="{token}"',
        f"  description={quoteattr(description)}",
        '  generationTool="shovel-hil fmu/build.py"',
        '  variableNamingConvention="flat">',
        f'  <CoSimulation modelIdentifier="{MODEL_IDENTIFIER}" canHandleVariableCommunicationStepSize="true"',
        f'    fixedInternalStepSize="{internal_step_s!r}" hasEventMode="false" canGetAndSetFMUState="false"',
        '    canSerializeFMUState="false" providesDirectionalDerivatives="false" providesAdjointDerivatives="false"',
        '    canBeInstantiatedOnlyOncePerProcess="false"/>',
        "  <UnitDefinitions>",
    ]
    out += _unit_definitions(used_units)
    out += [
        "  </UnitDefinitions>",
        "  <LogCategories>",
        '    <Category name="logStatusError" description="errors: rejected parameters, bad call sequences"/>',
        '    <Category name="logEvents" description="drive events: faults, brakes"/>',
        "  </LogCategories>",
        f'  <DefaultExperiment startTime="0.0" stopTime="14.0" stepSize="{step_s!r}"/>',
        "  <ModelVariables>",
        f'    <Float64 name="time" valueReference="{VR3_TIME}" causality="independent" variability="continuous" '
        'unit="s" description="simulation time"/>',
    ]
    outputs = []
    for v in table:
        variability = "fixed" if v.causality == "parameter" else ("continuous" if v.type == "Real" else "discrete")
        if v.causality == "output":
            outputs.append(vr3(v))
        unit = f' unit="{v.unit}"' if (v.unit and v.type == "Real") else ""
        out.append(f'    <{FMI3_TYPE[v.type]} name="{v.name}" valueReference="{vr3(v)}" causality="{v.causality}" '
                   f'variability="{variability}"{unit}{_start_attr(v)} description={quoteattr(v.description)}/>')
    out += ["  </ModelVariables>", "  <ModelStructure>"]
    out += [f'    <Output valueReference="{r}"/>' for r in outputs]
    out += [f'    <InitialUnknown valueReference="{r}"/>' for r in outputs]
    out += ["  </ModelStructure>", "</fmiModelDescription>"]
    return "\n".join(out) + "\n"


def build_description_xml3(sources: tuple[str, ...]) -> str:
    """sources/buildDescription.xml of an FMI 3.0 source FMU."""
    files = "\n".join(f'      <SourceFile name="{f}"/>' for f in sources)
    return ('<?xml version="1.0" encoding="UTF-8"?>\n<fmiBuildDescription fmiVersion="3.0">\n'
            f'  <BuildConfiguration modelIdentifier="{MODEL_IDENTIFIER}">\n    <SourceFileSet language="C99">\n'
            f"{files}\n    </SourceFileSet>\n  </BuildConfiguration>\n</fmiBuildDescription>\n")


def table_digest(table: tuple[Variable, ...]) -> str:
    """A digest of the table (names, types, references, starts) for the GUID."""
    h = hashlib.sha256()
    for v in table:
        h.update(f"{v.name}|{v.type}|{v.causality}|{v.vr}|{v.unit}|{v.start!r}|{v.lo}|{v.hi};".encode())
    return h.hexdigest()


def by_name(table: tuple[Variable, ...]) -> dict[str, Variable]:
    return {v.name: v for v in table}


