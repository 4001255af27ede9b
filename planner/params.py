"""Rig-file sections the planner reads (validated by pydantic; composed by `hil.rig`).

Each model forbids unknown keys and checks ranges, so a typo or a wrong unit in a rig file is an
error naming the key. Units are in the key names; SI inside.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

# No physical quantity of a rig reaches 1e12 in SI units (a shovel's hoist power is ~1e6 W, its
# rope force ~1e6 N); a larger value is a typo or a wrong unit, and 1e300 would overflow the model.
MAGNITUDE_MAX = 1e12
Pos = Annotated[float, Field(gt=0, le=MAGNITUDE_MAX)]
NonNeg = Annotated[float, Field(ge=0, le=MAGNITUDE_MAX)]
Fraction = Annotated[float, Field(ge=0, le=1)]
# Dimensions of the machine: the largest rope shovels have ~20 m booms and handles; 100 m still
# passes a wrong unit of one step (dm), not a length in mm.
LENGTH_MAX_M = 100.0
Length = Annotated[float, Field(gt=0, le=LENGTH_MAX_M)]
NonNegLength = Annotated[float, Field(ge=0, le=LENGTH_MAX_M)]
Offset = Annotated[float, Field(ge=-LENGTH_MAX_M, le=LENGTH_MAX_M)]
# Positions in the pile's frame (a point cloud may sit at survey coordinates).
Coordinate = Annotated[float, Field(ge=-1e7, le=1e7)]
Mass = Annotated[float, Field(gt=0, le=1e7)]
Finite = Annotated[float, Field(ge=-MAGNITUDE_MAX, le=MAGNITUDE_MAX)]


def _arrays_as_tuples(value):
    if isinstance(value, list):
        return tuple(_arrays_as_tuples(v) for v in value)
    return value


class Section(BaseModel):
    """Base of every rig section: frozen values, unknown keys rejected, and no NaN or inf (TOML
    spells them nan and inf; they would pass gt/lt bounds unnoticed and poison the model)."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)

    # Strict types: `unit_id = true` is not 1 and `realtime = "yes"` is not true (lax parsing
    # would take both). TOML arrays arrive as lists; strict validation takes tuples, so they are
    # turned into tuples first.
    @model_validator(mode="before")
    @classmethod
    def _toml_arrays(cls, data):
        if isinstance(data, dict):
            return {k: _arrays_as_tuples(v) for k, v in data.items()}
        return data


def _ordered(name: str, pair: tuple[float, float]) -> None:
    if not pair[0] < pair[1]:
        raise ValueError(f"{name}: lower bound {pair[0]} must be below upper bound {pair[1]}")


class Range(Section):
    """Mixin check for [lower, upper] pairs."""

    @model_validator(mode="after")
    def _check_pairs(self):
        for name, value in self:
            if isinstance(value, tuple) and len(value) == 2 and all(
                isinstance(v, (int, float)) for v in value
            ):
                _ordered(name, value)
        return self


class Structure(Section):
    """Table 1 and the frame that places it (notes: docs/geometry.md)."""

    L_m1_m: Length
    L_m2_m: Length
    sheave_radius_m: Length
    L_h_m: Length
    L_d_m: Length
    H_m: Length
    m_h_kg: Mass
    m_0_kg: Mass
    boom_angle_deg: Annotated[float, Field(gt=0, lt=90)]
    EF_m: NonNegLength
    ED_m: NonNegLength
    PF_m: NonNegLength
    boom_foot_y_m: Offset
    dipper_bottom_offset_m: NonNegLength = 0.0
    gravity_m_s2: Annotated[float, Field(gt=0, le=100)] = 9.81


class Limits(Section):
    """Table 2: the values of constraints C1-C13."""

    h_e_m: NonNegLength
    V_n_m3: Annotated[float, Field(gt=0, le=1000)]
    fill_min: Pos
    fill_max: Pos
    r_a_m: Length
    v_ra_m_s: Pos
    v_ha_m_s: Pos
    F_ha_N: Pos
    F_ca_N: Pos
    P_ha_W: Pos
    P_ca_W: Pos
    v_r_min_m_s: Annotated[float, Field(le=0)] = 0.0
    crowd_motor_min_rpm: Annotated[float, Field(le=0)] = 0.0

    @model_validator(mode="after")
    def _fill(self):
        _ordered("fill_min/fill_max", (self.fill_min, self.fill_max))
        return self


class Bounds(Range):
    """The search box: with preset "machine" (default) derived from the machine and the pile
    (planner.search_box); with preset "paper", Table 3's bounds of the PTP decision vector
    [c_y6, c_z6, p_y(t_f), p_z(t_f), t_f] below, searched from one start as the paper does."""

    preset: Literal["machine", "paper"] = "machine"
    c_y6: tuple[Finite, Finite]
    c_z6: tuple[Finite, Finite]
    p_y_tf_m: tuple[Coordinate, Coordinate]
    p_z_tf_m: tuple[Coordinate, Coordinate]
    t_f_s: tuple[Pos, Pos]
    # the baselines (the paper gives no bounds for them; docs/deviations.md)
    tvp_switch_1_frac: tuple[Annotated[float, Field(gt=0, lt=1)], Annotated[float, Field(gt=0, lt=1)]] = (0.05, 0.45)
    tvp_switch_2_frac: tuple[Annotated[float, Field(gt=0, lt=1)], Annotated[float, Field(gt=0, lt=1)]] = (0.55, 0.95)
    ls_rho0_frac: tuple[Pos, Pos] = (0.5, 1.0)
    ls_sweep_deg: tuple[Pos, Pos] = (30.0, 120.0)
    ls_cutting_angle_deg: tuple[Annotated[float, Field(gt=0, lt=90)], Annotated[float, Field(gt=0, lt=90)]] = (45.0, 89.0)

    @model_validator(mode="after")
    def _tvp_order(self):
        if self.tvp_switch_1_frac[1] >= self.tvp_switch_2_frac[0]:
            raise ValueError("tvp_switch_1_frac must end below the start of tvp_switch_2_frac "
                             "(acceleration ends before deceleration starts)")
        return self


class Objective(Range):
    """Eq. 17 weights and the Table 4 min-max normalisation bounds (Eq. 27)."""

    weights: tuple[NonNeg, NonNeg, NonNeg]
    J1_s: tuple[NonNeg, NonNeg]
    J2: tuple[NonNeg, NonNeg]
    J3_kWh_m3: tuple[NonNeg, NonNeg]

    @model_validator(mode="after")
    def _weights(self):
        if sum(self.weights) <= 0:
            raise ValueError("weights: at least one weight must be positive")
        return self


class Optimizer(Section):
    """COBYLA settings (Section 5.2)."""

    max_evaluations: Annotated[int, Field(ge=10, le=100000)]
    constraint_tolerance: Annotated[float, Field(gt=0, lt=1)]
    rhobeg: Annotated[float, Field(gt=0, le=1)]
    samples: Annotated[int, Field(ge=20, le=100000)]
    starts: Annotated[int, Field(ge=1, le=256)] = 16
    seed: Annotated[int, Field(ge=0)] = 0
    workers: Annotated[int, Field(ge=1, le=64)] = 1
    backend: Literal["nlopt", "scipy"] = "nlopt"
    screen_samples: Annotated[int, Field(ge=0, le=100000)] = 150
    polish: Annotated[int, Field(ge=1, le=256)] = 2
    screen_xtol: Annotated[float, Field(gt=0, le=0.5)] = 0.02
    tvp_screen_xtol: Annotated[float, Field(gt=0, le=0.5)] = 0.005


class Material(Section):
    """Material, cutting resistance and the plant's resistance field."""

    density_kg_m3: Pos
    K1_Pa: NonNeg
    psi: NonNeg
    dipper_width_m: Pos
    v_smooth_m_s: Pos
    resistance_field_amplitude: Fraction
    resistance_field_enabled: bool
    resistance_field_seed: Annotated[int, Field(ge=0)]


class Dig(Section):
    """Where the dig is planned and where it starts."""

    plane_x_m: Coordinate
    start: Literal["toe", "fixed"]
    start_y_m: Coordinate
    start_z_m: Coordinate
    toe_tolerance_m: Pos


class SurfaceParams(Range):
    """PRS fit settings (Eq. 1-5, 26)."""

    crop_x_m: tuple[Coordinate, Coordinate]
    crop_y_m: tuple[Coordinate, Coordinate]
    crop_z_m: tuple[Coordinate, Coordinate]
    k_grid: Annotated[tuple[Annotated[int, Field(ge=1, le=16)], ...], Field(min_length=1)]
    holdout_fraction: Annotated[float, Field(gt=0, lt=1)]
    r2_gain_min: NonNeg
    default_k: Annotated[int, Field(ge=1, le=16)]


Angle = Annotated[float, Field(ge=-360, le=360)]


class LidarPose(Section):
    """Mounting pose of the LiDAR on the machine (planner/pose.py, docs/scans.md): the sensor's
    position in the machine frame (m), its axis convention, and its roll (about the forward axis,
    right side down), pitch (about the lateral axis, looking up) and yaw (about the vertical,
    turned left) in degrees: p_machine = Rz(yaw) Rx(pitch) Ry(roll) A p_sensor + t.
    All zero and "rfu": the cloud is already in the machine frame."""

    x_m: float = 0.0
    y_m: float = 0.0
    z_m: float = 0.0
    axes: Literal["rfu", "flu"] = "rfu"
    roll_deg: Angle = 0.0
    pitch_deg: Angle = 0.0
    yaw_deg: Angle = 0.0


class ScanSettings(Section):
    """Cleaning and checking scans before the fit: outlier removal, occlusion holes."""

    outlier_removal: bool = True
    outlier_k: Annotated[int, Field(ge=2, le=64)] = 8
    outlier_spacing_factor: Annotated[float, Field(gt=1, le=100)] = 3.0
    hole_cell_m: Annotated[float, Field(ge=0.01, le=2.0)] = 0.10
    hole_min_area_m2: NonNeg = 0.05
    hole_at_start: Literal["error", "warn"] = "error"


class Drive(Section):
    """One drive train: motor, inverter speed loop, gear and drum or pinion."""

    rated_power_W: Pos
    rated_speed_rpm: Pos
    rated_torque_Nm: Pos
    overload: Annotated[float, Field(ge=1, le=5)]
    gear_ratio: Pos
    efficiency: Annotated[float, Field(gt=0, le=1)]
    radius_m: Pos
    inertia_kgm2: Pos
    speed_loop_bandwidth_rad_s: Pos
    ramp_rpm_s: Pos
    current_lag_s: Pos
    analog_filter_s: NonNeg
    theta_coupling: Annotated[float, Field(ge=-1, le=1)]
    # The plant's drive train beyond the planner's constant efficiency (docs/fmu.md); the
    # defaults are an ideal gear and motor, so rig files written before these keys still load.
    power_limit_W: NonNeg = 0.0  # inverter power limit at the shaft; 0 = overload * rated_power_W
    coulomb_friction_Nm: NonNeg = 0.0  # gear friction referred to the motor shaft
    viscous_friction_Nms: NonNeg = 0.0
    backdriven_efficiency: Fraction = 0.0  # 0 = same as efficiency
    motor_efficiency: Annotated[float, Field(gt=0, le=1)] = 0.88
    encoder_ppr: Annotated[int, Field(ge=0, le=1 << 20)] = 0  # 0 = exact speed


class Drives(Section):
    hoist: Drive
    crowd: Drive


class Signal(Range):
    """PLC analog output -> inverter analog input: range, deadband, full scale, NE43 bands."""

    range: Literal["0-20mA", "4-20mA"]
    deadband_rpm: NonNeg
    hoist_full_scale_rpm: Pos
    crowd_full_scale_rpm: Pos
    counts_full_scale: Annotated[int, Field(gt=0, le=65535)]
    ne43_valid_mA: tuple[NonNeg, NonNeg]
    ne43_fault_mA: tuple[NonNeg, NonNeg]
    inverter_adc_bits: Annotated[int, Field(ge=0, le=24)] = 0  # 0 = exact
    analog_output_delay_s: Annotated[float, Field(ge=0, le=0.1)] = 0.0

    @property
    def zero_mA(self) -> float:
        """Current at zero speed: 0 mA or 4 mA."""
        return 4.0 if self.range == "4-20mA" else 0.0
