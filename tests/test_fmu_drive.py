"""Behaviour of the ShovelDrive plant a bench engineer relies on: speed loops, deadband, limits,
brakes, wire break, energy bookkeeping, rope kinematics, parameter checks. Bands: docs/fmu.md."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fmu.plant import (
    BRAKED,
    CROWD_DEADBAND,
    CUTTING,
    ENABLED,
    HOIST_DEADBAND,
    HOIST_POWER_LIMIT,
    HOIST_TORQUE_LIMIT,
    HOIST_WIRE_BREAK,
    PlantError,
    ShovelPlant,
)
from hil.rig import load_rig, parse_rig
from planner.surface import Surface

RPM = 2.0 * math.pi / 60.0
# The inverter chain is tested on the ideal plant set: no noise, no encoder, no friction, no ADC
# steps, so each behaviour is seen alone (the machine set's effects: tests/test_fmu_machine.py).
IDEAL = '[plant]\nset = "ideal"\n'
RIG = parse_rig(IDEAL)
FS = {"hoist": RIG.signal.hoist_full_scale_rpm, "crowd": RIG.signal.crowd_full_scale_rpm}
NO_RAMP = parse_rig(IDEAL + "[drives.hoist]\nramp_rpm_s = 1e6\nanalog_filter_s = 0.0\n"
                    "[drives.crowd]\nramp_rpm_s = 1e6\nanalog_filter_s = 0.0\n")
# a straight pile face rising 1.2 m per m from the default start pose (y = 2.3 m, z = 0.05 m)
FACE = Surface(np.array([[0.05, 1.2], [0.0, 0.0]]), 0.0, 1.0, 2.3, 1.0)


def mA_for(rpm, full_scale_rpm):
    return 20.0 * rpm / full_scale_rpm


def step_response(fmu_path, rig, drive, mA, t_end=1.5, t_step=0.1, h=0.001):
    n = int(round(t_end / h))
    t = (np.arange(n) + 1) * h
    cmd = np.where(t > t_step + 1e-9, mA, 0.0)
    zero = np.zeros(n)
    with ShovelPlant(fmu_path, rig, step_s=h) as p:
        out = p.run(cmd if drive == "hoist" else zero, cmd if drive == "crowd" else zero)
    return out


def rise_and_overshoot(t, w, target):
    t10 = t[np.argmax(w >= 0.1 * target)]
    t90 = t[np.argmax(w >= 0.9 * target)]
    return t90 - t10, (w.max() - target) / target


@pytest.mark.parametrize("drive", ["hoist", "crowd"])
def test_speed_loop_step_response(fmu_path, drive):
    fs = FS[drive]
    # The bare PI loop (ramp and filter off): K_p = J w_c, K_i = J w_c^2/4 put a double pole at
    # w_c/2 and a zero at w_c/4: 13.5 % overshoot, 10-90 % rise 24 ms for w_c = 60 rad/s; the
    # 3 ms current-loop lag adds phase lag: measured 21 ms and 16 %.
    target = 200.0
    out = step_response(fmu_path, NO_RAMP, drive, mA_for(target, fs))
    rise, over = rise_and_overshoot(out["time_s"], out[f"{drive}_speed_rpm"], target)
    assert 0.017 <= rise <= 0.028
    assert 0.12 <= over <= 0.20
    assert out[f"{drive}_speed_rpm"][-1] == pytest.approx(target, rel=0.01)
    # With the default 3000 rpm/s ramp and 4 ms input smoothing the ramp sets the rise
    # (10-90 % of a 67 ms ramp: 53 ms).
    out = step_response(fmu_path, RIG, drive, mA_for(target, fs))
    rise, over = rise_and_overshoot(out["time_s"], out[f"{drive}_speed_rpm"], target)
    assert 0.040 <= rise <= 0.065
    assert 0.08 <= over <= 0.18
    assert out[f"{drive}_speed_rpm"][-1] == pytest.approx(target, rel=0.01)


def test_commands_below_the_deadband_do_not_move_the_motor(fmu_path):
    n = 100
    with ShovelPlant(fmu_path, RIG) as p:
        out = p.run(np.full(n, mA_for(45.0, FS["hoist"])), np.full(n, mA_for(45.0, FS["crowd"])))
        assert np.abs(out["hoist_speed_rpm"]).max() < 0.5
        assert np.abs(out["crowd_speed_rpm"]).max() < 0.5
        assert np.all(out["status_word"][5:] & HOIST_DEADBAND) and np.all(out["status_word"][5:] & CROWD_DEADBAND)
        out = p.run(np.full(n, mA_for(60.0, FS["hoist"])), np.full(n, mA_for(60.0, FS["crowd"])))
    assert out["hoist_speed_rpm"][-1] == pytest.approx(60.0, abs=1.0)
    assert out["crowd_speed_rpm"][-1] == pytest.approx(60.0, abs=1.0)
    assert not out["status_word"][-1] & HOIST_DEADBAND


def test_torque_limit_saturates_at_overload_times_rated_torque(fmu_path):
    for overload in (1.5, 1.2):
        rig = parse_rig(IDEAL + f"[drives.hoist]\nramp_rpm_s = 1e6\noverload = {overload}\n")
        out = step_response(fmu_path, rig, "hoist", 15.0, t_end=0.6)
        T_max = overload * rig.drives.hoist.rated_torque_Nm
        torque = out["hoist_torque_Nm"]
        assert torque.max() <= T_max * (1 + 1e-9)
        assert torque.max() >= 0.995 * T_max
        saturated = out["status_word"] & HOIST_TORQUE_LIMIT != 0
        assert saturated.sum() >= 10  # the limit held for a while, then the loop recovered
        assert not saturated[-1]
        assert out["hoist_speed_rpm"][-1] == pytest.approx(15.0 / 20.0 * FS["hoist"], rel=0.02)


def test_power_limit_caps_torque_times_speed(fmu_path):
    # a 1.5 kW hoist motor: the power limit 1.5 * 1.5 kW binds above 2250 W / 73.65 N m = 292 rpm
    rig = parse_rig(IDEAL + "[drives.hoist]\nramp_rpm_s = 1e6\nrated_power_W = 1500.0\npower_limit_W = 0.0\n")
    out = step_response(fmu_path, rig, "hoist", 15.0, t_end=1.5)
    P_max = 1.5 * 1500.0
    power = out["hoist_power_W"]
    # the limit uses the speed sampled at the start of each 1 ms step; the motor accelerates at
    # ~1300 rad/s^2 within it, so torque * end-of-step speed may exceed it by w_dot dt / w < 5 %
    assert power.max() <= P_max * 1.05
    limited = out["status_word"] & HOIST_POWER_LIMIT != 0
    assert limited.sum() >= 20
    assert np.median(power[limited]) == pytest.approx(P_max, rel=0.03)
    np.testing.assert_allclose(power, out["hoist_torque_Nm"] * out["hoist_speed_rpm"] * RPM, rtol=1e-9, atol=1e-9)


def test_energy_bookkeeping(fmu_path):
    # Ideal set, constant mass: work in = change of mechanical energy + work against the pile,
    # sum_k eta_k (E_shaft,k - J_k w_k^2/2) = dKE + dPE + W_res, and the load-side energies of
    # Eq. 15-16 (+ the rack moment's work, which Eq. 16 leaves out) are the same sum.
    n = 5000
    h = 0.001
    t = np.arange(n) * h
    hoist = np.where(t > 0.2, 5.0, 0.0)
    crowd = np.where(t > 0.5, 6.0, 0.0)
    crowd[t > 4.0] = 1.0
    with ShovelPlant(fmu_path, RIG, surface=FACE, step_s=h, parameters={"density_kg_m3": 0.0}) as p:
        o0 = p.outputs
        out = p.run(hoist, crowd, names=("hoist_speed_rpm", "crowd_speed_rpm", "hoist_power_W", "crowd_power_W",
                                         "hoist_shaft_energy_J", "crowd_shaft_energy_J", "hoist_energy_J",
                                         "crowd_energy_J", "crowd_rack_moment_work_J", "kinetic_energy_J",
                                         "potential_energy_J", "resistance_work_J", "status_word"))
    hd, cd = RIG.drives.hoist, RIG.drives.crowd
    work_in = (hd.efficiency * (out["hoist_shaft_energy_J"] - 0.5 * hd.inertia_kgm2 * (out["hoist_speed_rpm"] * RPM) ** 2)
               + cd.efficiency * (out["crowd_shaft_energy_J"] - 0.5 * cd.inertia_kgm2 * (out["crowd_speed_rpm"] * RPM) ** 2))
    stored = (out["kinetic_energy_J"] - o0["kinetic_energy_J"] + out["potential_energy_J"] - o0["potential_energy_J"]
              + out["resistance_work_J"])
    assert out["resistance_work_J"][-1] > 1000.0 and np.any(out["status_word"] & CUTTING)
    np.testing.assert_allclose(work_in, stored, rtol=0, atol=1e-6 * np.abs(stored).max())
    load_side = out["hoist_energy_J"] + out["crowd_energy_J"] + out["crowd_rack_moment_work_J"]
    np.testing.assert_allclose(load_side, stored, rtol=0, atol=1e-6 * np.abs(stored).max())
    for d in ("hoist", "crowd"):
        integral = np.concatenate([[0.0], np.cumsum(0.5 * (out[f"{d}_power_W"][1:] + out[f"{d}_power_W"][:-1]) * h)])
        integral += 0.5 * out[f"{d}_power_W"][0] * h
        scale = np.abs(out[f"{d}_shaft_energy_J"]).max()
        assert np.abs(integral - out[f"{d}_shaft_energy_J"]).max() < 0.01 * scale


def test_rope_speed_is_the_rate_of_rope_reeled_in(fmu_path):
    h = 0.001
    with ShovelPlant(fmu_path, RIG, step_s=h) as p:
        out = p.run(np.full(2000, 7.0), np.full(2000, 5.0), names=("rope_length_m", "rope_speed_m_s",
                                                                    "hoist_speed_rpm"))
    dL = -np.gradient(out["rope_length_m"], h)
    assert out["rope_speed_m_s"].max() > 0.05
    np.testing.assert_allclose(dL[2:-2], out["rope_speed_m_s"][2:-2], atol=1e-4)
    # motor speed = i v_r / r_drum
    hd = RIG.drives.hoist
    np.testing.assert_allclose(out["hoist_speed_rpm"] * RPM, hd.gear_ratio * out["rope_speed_m_s"] / hd.radius_m,
                               rtol=1e-9, atol=1e-9)


def test_disable_applies_the_brakes_and_release_does_not_sag(fmu_path):
    with ShovelPlant(fmu_path, RIG) as p:
        assert p.outputs.status_word & BRAKED  # before the first step
        p.run(np.full(100, 6.0), np.full(100, 5.0))
        pose = (p.outputs["teeth_y_m"], p.outputs["teeth_z_m"])
        off = p.run(np.full(100, 6.0), np.full(100, 5.0), enable=False)
        assert np.all(off["status_word"] & BRAKED) and not np.any(off["status_word"] & ENABLED)
        assert np.all(off["hoist_speed_rpm"] == 0.0) and np.all(off["crowd_speed_rpm"] == 0.0)
        assert np.all(off["hoist_force_N"] > 1000.0)  # the brake holds the rope tension
        held = (p.outputs["teeth_y_m"], p.outputs["teeth_z_m"])
        assert abs(held[0] - pose[0]) < 5e-3 and abs(held[1] - pose[1]) < 5e-3
        on = p.run(np.zeros(100), np.zeros(100), enable=True, names=("teeth_z_m", "teeth_y_m", "status_word"))
    assert np.all(on["status_word"] & ENABLED)
    assert np.abs(on["teeth_z_m"] - held[1]).max() < 1e-3  # torque proving: no drop at brake release
    assert np.abs(on["teeth_y_m"] - held[0]).max() < 1e-3


def test_ne43_wire_break_trips_the_drives(fmu_path):
    rig = parse_rig(IDEAL + '[signal]\nrange = "4-20mA"\n')
    with ShovelPlant(fmu_path, rig, logging_on=True) as p:
        out = p.run(np.full(50, 4.0), np.full(50, 4.0))
        assert not np.any(out["status_word"] & HOIST_WIRE_BREAK) and np.all(out["status_word"][1:] & ENABLED)
        assert abs(out["hoist_speed_rpm"][-1]) < 0.5  # 4 mA is zero speed
        out = p.run(np.full(150, 12.0), np.full(150, 4.0))
        assert out["hoist_speed_rpm"][-1] == pytest.approx(0.5 * FS["hoist"], rel=0.02)
        out = p.run(np.full(50, 1.0), np.full(50, 4.0))  # broken wire: below 3.6 mA
        assert np.all(out["status_word"] & HOIST_WIRE_BREAK) and np.all(out["status_word"] & BRAKED)
        assert any("hoist reference 1 mA" in m and "wire break" in m for m in p.messages)  # logged once
        assert np.all(out["hoist_speed_rpm"] == 0.0)
        out = p.run(np.full(50, 4.0), np.full(50, 4.0))  # latched until enable is removed
        assert np.all(out["status_word"] & HOIST_WIRE_BREAK)
        p.run(np.full(2, 4.0), np.full(2, 4.0), enable=False)
        out = p.run(np.full(10, 4.0), np.full(10, 4.0), enable=True)
        assert not np.any(out["status_word"] & HOIST_WIRE_BREAK) and out["status_word"][-1] & ENABLED
    with ShovelPlant(fmu_path, RIG) as p:  # 0-20 mA: zero current is zero speed, no fault
        out = p.run(np.zeros(20), np.zeros(20))
        assert not np.any(out["status_word"] & HOIST_WIRE_BREAK) and out["status_word"][-1] & ENABLED


@pytest.mark.parametrize("params,needle", [
    ({"hoist_gear_ratio": -60.0}, "hoist_gear_ratio"),
    ({"crowd_efficiency": 1.5}, "crowd_efficiency"),
    ({"internal_step_s": 0.5}, "internal_step_s"),
    ({"surface_k": 11}, "surface_k"),
    ({"ne43_valid_low_mA": 3.0}, "ne43"),
    ({"start_teeth_y_m": 9.0}, "start pose"),
])
def test_invalid_parameters_fail_initialisation_with_a_message(fmu_path, params, needle):
    with pytest.raises(PlantError, match=needle) as err:
        ShovelPlant(fmu_path, RIG, parameters=params)
    assert "rejected" in str(err.value)


def test_sensor_noise_is_seeded_and_off_in_the_ideal_set(fmu_path):
    assert load_rig().fmu.sensor_noise_rpm > 0 and load_rig().plant.set == "machine"  # on in rehearsal
    def run(**params):
        with ShovelPlant(fmu_path, RIG, parameters=params) as p:
            return p.run(np.full(300, 6.0), np.full(300, 6.0))

    clean = run()
    noisy = run(sensor_noise_rpm=3.0, sensor_noise_N=200.0)
    again = run(sensor_noise_rpm=3.0, sensor_noise_N=200.0)
    other = run(sensor_noise_rpm=3.0, sensor_noise_N=200.0, noise_seed=99)
    np.testing.assert_array_equal(noisy["hoist_speed_rpm"], again["hoist_speed_rpm"])
    assert np.abs(noisy["hoist_speed_rpm"] - other["hoist_speed_rpm"]).max() > 0.1
    d = noisy["hoist_speed_rpm"][100:] - clean["hoist_speed_rpm"][100:]
    assert 2.4 < d.std() < 3.6 and abs(d.mean()) < 0.6
    f = noisy["crowd_force_N"][100:] - clean["crowd_force_N"][100:]
    assert 160.0 < f.std() < 240.0


def test_resistance_field_is_bounded_seeded_and_off_in_the_ideal_set(fmu_path):
    assert load_rig().material.resistance_field_enabled  # on in the machine set
    names = ("tangential_resistance_N", "cut_depth_m", "teeth_y_m", "teeth_z_m", "theta_dot_rad_s", "handle_speed_m_s",
             "r_m")

    def run(**params):
        with ShovelPlant(fmu_path, RIG, surface=FACE, parameters=params) as p:
            return p.run(np.full(300, 5.0), np.full(300, 6.0), names=names)

    base = run()
    field = run(resistance_field_enabled=True)
    again = run(resistance_field_enabled=True)
    np.testing.assert_array_equal(field["tangential_resistance_N"], again["tangential_resistance_N"])
    cut = base["cut_depth_m"] > 0.01
    assert cut.sum() > 50
    m = RIG.material
    v = np.hypot(field["handle_speed_m_s"], (field["r_m"] + RIG.structure.L_d_m) * field["theta_dot_rad_s"])
    nominal = m.K1_Pa * m.dipper_width_m * field["cut_depth_m"] * np.tanh(v / m.v_smooth_m_s)
    cut_f = field["cut_depth_m"] > 0.01
    ratio = field["tangential_resistance_N"][cut_f] / nominal[cut_f]
    A = m.resistance_field_amplitude
    assert ratio.min() >= 1 - A - 1e-9 and ratio.max() <= 1 + A + 1e-9
    assert ratio.max() - ratio.min() > 0.2 * A  # it varies along the cut
    v0 = np.hypot(base["handle_speed_m_s"], (base["r_m"] + RIG.structure.L_d_m) * base["theta_dot_rad_s"])
    nominal0 = m.K1_Pa * m.dipper_width_m * base["cut_depth_m"] * np.tanh(v0 / m.v_smooth_m_s)
    np.testing.assert_allclose(base["tangential_resistance_N"][cut], nominal0[cut], rtol=1e-9)


def test_run_sends_an_enable_change_left_by_set_inputs(fmu_path):
    with ShovelPlant(fmu_path, RIG) as p:
        p.run(np.full(50, 6.0), np.full(50, 5.0))
        assert p.outputs.status_word & ENABLED
        p.set_inputs(6.0, 5.0, enable=False)  # no step() follows: run() must still disable
        off = p.run(np.full(20, 6.0), np.full(20, 5.0), enable=False)
    assert np.all(off["status_word"] & BRAKED) and not np.any(off["status_word"] & ENABLED)


def test_a_closed_plant_refuses_to_step(fmu_path):
    p = ShovelPlant(fmu_path, RIG)
    p.close()
    with pytest.raises(PlantError, match="closed"):
        p.step()
    with pytest.raises(PlantError, match="closed"):  # before the fix: a call into the freed instance
        p.run(np.full(3, 6.0), np.full(3, 5.0))


def test_a_seed_beyond_32_bits_is_refused_by_name_not_wrapped(fmu_path):
    rig = parse_rig(IDEAL + "[fmu]\nnoise_seed = 3000000000\n")
    with pytest.raises(PlantError, match=r"noise_seed = 3000000000 does not fit the FMU's 32-bit Integer"):
        ShovelPlant(fmu_path, rig)
