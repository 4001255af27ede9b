"""The machine plant set's effects, one at a time, and the energy audit over a dig with every
effect on. What each effect is and where it comes from: docs/fmu.md."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fmu.plant import BOULDER, SPILLING, ShovelPlant
from hil.rig import parse_rig
from planner.cloud import load_sample_pile
from planner.plan import plan_dig
from planner.surface import Surface

RPM = 2.0 * math.pi / 60.0
MACHINE = parse_rig('[plant]\nset = "machine"\n')
PAPER = parse_rig('[bounds]\npreset = "paper"\n[limits]\nfill_min = 1.08\n')  # the paper's setup planning an overfull dig (>= 108 %); the plant set is given per run
IDEAL = parse_rig('[plant]\nset = "ideal"\n')


@pytest.fixture(scope="module")
def plan():
    # the paper's setup (Table 3's box, one start): a long, overfilling dig these checks were built on
    return plan_dig(load_sample_pile(), PAPER, check=False)


def dig(fmu_path, plan, rig, names, **parameters):
    prof = plan.profile
    with ShovelPlant(fmu_path, rig, surface=plan.surface, start_yz_m=plan.start_yz_m, step_s=prof.cycle_s,
                     parameters=parameters) as p:
        first = p.outputs
        out = p.run(prof["hoist_setpoint_mA"], prof["crowd_setpoint_mA"], names=names)
    return first, out


AUDIT = ("hoist_shaft_energy_J", "crowd_shaft_energy_J", "kinetic_energy_J", "potential_energy_J",
         "resistance_work_J", "hoist_gear_loss_J", "crowd_gear_loss_J", "motor_kinetic_energy_J",
         "material_energy_J", "hoist_energy_J", "crowd_energy_J", "crowd_rack_moment_work_J",
         "hoist_electrical_energy_J", "crowd_electrical_energy_J", "volume_m3", "spilled_volume_m3", "status_word")


def test_energy_audit_over_a_dig_with_every_effect_on(fmu_path, plan):
    # motor shaft energy = dPE + dKE (front end and motors) + resistance work + gear losses
    #                      - the energy the material brought with it (its PE at the dipper)
    o0, out = dig(fmu_path, plan, MACHINE, AUDIT)
    motor = out["hoist_shaft_energy_J"][-1] + out["crowd_shaft_energy_J"][-1]
    parts = {
        "dPE": out["potential_energy_J"][-1] - o0["potential_energy_J"],
        "dKE": out["kinetic_energy_J"][-1] - o0["kinetic_energy_J"] + out["motor_kinetic_energy_J"][-1],
        "resistance": out["resistance_work_J"][-1],
        "losses": out["hoist_gear_loss_J"][-1] + out["crowd_gear_loss_J"][-1],
        "material": -out["material_energy_J"][-1],
    }
    assert out["volume_m3"][-1] > 0.1 and parts["losses"] > 0.05 * motor and parts["resistance"] > 0.2 * motor
    assert abs(parts["material"]) > 0.002 * motor  # the material's PE is in the balance, and matters at 0.5 %
    assert sum(parts.values()) == pytest.approx(motor, rel=0.005)
    # the load side of the gears is the same balance without the losses and the motors' KE
    load = out["hoist_energy_J"][-1] + out["crowd_energy_J"][-1] + out["crowd_rack_moment_work_J"][-1]
    assert load == pytest.approx(motor - parts["losses"] - out["motor_kinetic_energy_J"][-1], rel=0.005)
    # and the electrical energy exceeds the shaft's by the motors' losses (IE2 efficiencies)
    el = out["hoist_electrical_energy_J"][-1] + out["crowd_electrical_energy_J"][-1]
    assert motor < el < motor / 0.8


def test_the_audit_can_fail_without_the_material_term(fmu_path, plan):
    o0, out = dig(fmu_path, plan, MACHINE, AUDIT)
    motor = out["hoist_shaft_energy_J"][-1] + out["crowd_shaft_energy_J"][-1]
    without = (out["potential_energy_J"][-1] - o0["potential_energy_J"] + out["kinetic_energy_J"][-1]
               - o0["kinetic_energy_J"] + out["motor_kinetic_energy_J"][-1] + out["resistance_work_J"][-1])
    assert without != pytest.approx(motor, rel=0.005)  # the losses alone are > 5 %


def test_friction_and_back_driven_efficiency_cost_energy(fmu_path, plan):
    names = ("hoist_shaft_energy_J", "crowd_shaft_energy_J", "hoist_gear_loss_J")
    _, base = dig(fmu_path, plan, MACHINE, names)
    _, stiff = dig(fmu_path, plan, MACHINE, names, hoist_coulomb_friction_Nm=3.0, crowd_coulomb_friction_Nm=1.5)
    assert stiff["hoist_gear_loss_J"][-1] > base["hoist_gear_loss_J"][-1] + 1000.0
    assert stiff["hoist_shaft_energy_J"][-1] > base["hoist_shaft_energy_J"][-1]


def test_a_dipper_tilted_down_spills_and_an_overfull_one_stops_taking_in(fmu_path, plan):
    names = ("volume_m3", "swept_volume_m3", "spilled_volume_m3", "status_word")
    _, base = dig(fmu_path, plan, MACHINE, names)
    # a dipper that only holds V_n with the handle 30 degrees above horizontal spills at the end
    _, tilt = dig(fmu_path, plan, MACHINE, names, spill_elevation_deg=30.0, heaped_elevation_deg=60.0)
    assert tilt["spilled_volume_m3"][-1] > 0.005 and np.any(tilt["status_word"] & SPILLING)
    assert tilt["volume_m3"][-1] == pytest.approx(base["volume_m3"][-1] - tilt["spilled_volume_m3"][-1], abs=0.02)
    # no hindrance, full efficiency, a small heap: the dipper fills to its heaped capacity, spills the rest
    _, full = dig(fmu_path, plan, MACHINE, names, fill_efficiency=1.0, fill_hindrance_exponent=0.0, heap_factor=1.0)
    assert full["volume_m3"][-1] <= 0.16 * 1.0 + 0.005 < full["swept_volume_m3"][-1]


def test_boulders_raise_the_resistance_where_the_teeth_meet_them(fmu_path, plan):
    names = ("tangential_resistance_N", "status_word")
    _, base = dig(fmu_path, plan, MACHINE, names, boulder_count=0)
    _, rock = dig(fmu_path, plan, MACHINE, names, boulder_count=8, boulder_depth_m=0.3)
    hit = (rock["status_word"] & BOULDER) != 0
    assert hit.sum() > 10 and not np.any(base["status_word"] & BOULDER)
    assert rock["tangential_resistance_N"][hit].max() > 1.3 * base["tangential_resistance_N"][hit].max()


def test_machine_resistance_law_depends_on_depth_speed_and_angle(fmu_path, plan):
    names = ("tangential_resistance_N", "cut_depth_m", "cutting_angle_deg", "teeth_y_m")
    off = dict(resistance_field_enabled=False, boulder_count=0)
    _, law = dig(fmu_path, plan, MACHINE, names, **off)
    _, lin = dig(fmu_path, plan, MACHINE, names, **off, resistance_law=0)
    cut = law["cut_depth_m"] > 0.02
    ratio = law["tangential_resistance_N"][cut] / lin["tangential_resistance_N"][cut]
    h, delta = law["cut_depth_m"][cut], law["cutting_angle_deg"][cut]
    rig = MACHINE.plant
    expected = ((h / rig.resistance_reference_depth_m) ** (rig.resistance_depth_exponent - 1.0)
                * (1 + rig.resistance_angle_coeff_per_deg * delta) / (1 + rig.resistance_angle_coeff_per_deg * rig.resistance_reference_angle_deg))
    # the same path (the speed loops hold it) within a few %, plus the small inertial term
    assert np.median(ratio / expected) == pytest.approx(1.0, abs=0.05)
    assert ratio.max() / ratio.min() > 1.3  # it varies with depth and angle along the cut


def test_the_bench_reads_encoder_steps_adc_steps_and_delayed_references(fmu_path):
    h = 0.01
    n = 150
    mA = np.where(np.arange(n) * h > 0.3, 7.0, 0.0)
    quiet = dict(sensor_noise_rpm=0.0, sensor_noise_N=0.0)
    with ShovelPlant(fmu_path, MACHINE, step_s=h, parameters=quiet) as p:
        enc = p.run(mA, np.zeros(n), names=("hoist_speed_rpm",))["hoist_speed_rpm"]
    step_rpm = 60.0 / (4 * MACHINE.drives.hoist.encoder_ppr * h)  # one count in one cycle
    counts = enc / step_rpm
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)
    with ShovelPlant(fmu_path, MACHINE, step_s=0.001, parameters={**quiet, "hoist_encoder_ppr": 0}) as p:
        t = np.arange(600) * 0.001
        late = p.run(np.where(t >= 0.1, 7.0, 0.0), np.zeros(600), names=("hoist_reference_rpm",))["hoist_reference_rpm"]
    with ShovelPlant(fmu_path, MACHINE, step_s=0.001, parameters={**quiet, "hoist_encoder_ppr": 0, "analog_output_delay_s": 0.0}) as p:
        now = p.run(np.where(t >= 0.1, 7.0, 0.0), np.zeros(600), names=("hoist_reference_rpm",))["hoist_reference_rpm"]
    first = lambda x: int(np.argmax(x > 1.0))  # noqa: E731
    assert first(late) - first(now) == round(MACHINE.signal.analog_output_delay_s / 0.001)


def test_torque_based_forces_carry_friction_and_inertia_errors(fmu_path, plan):
    names = ("hoist_force_N", "hoist_load_cell_N", "hoist_torque_Nm", "hoist_speed_rpm")
    quiet = dict(sensor_noise_rpm=0.0, sensor_noise_N=0.0)
    _, est = dig(fmu_path, plan, MACHINE, names, **quiet)
    _, cell = dig(fmu_path, plan, MACHINE, names, **quiet, force_measurement=0)
    np.testing.assert_array_equal(cell["hoist_force_N"], cell["hoist_load_cell_N"])
    hd = MACHINE.drives.hoist
    np.testing.assert_allclose(est["hoist_force_N"], hd.efficiency * hd.gear_ratio / hd.radius_m * est["hoist_torque_Nm"],
                               rtol=1e-9)
    err = (est["hoist_force_N"] - est["hoist_load_cell_N"]) / np.abs(est["hoist_load_cell_N"]).max()
    assert 0.005 < np.sqrt(np.mean(err ** 2)) < 0.15


def test_the_drives_meet_table_2_by_one_rule():
    from fmu.sizing import sizing_rows

    rows = {r.quantity: r for r in sizing_rows(MACHINE)}
    for q in ("hoist force", "crowd force", "hoist speed", "hoist power", "crowd power"):
        assert abs(rows[q].error) < 0.005, q
    # 20 mA sits above v_ha by the theta coupling's allowance, no more
    assert 0.0 < rows["crowd speed"].error < 0.15
    # and a drive that does not meet the rule is seen: the notes' 1430 rpm crowd full scale
    slow = parse_rig("[signal]\ncrowd_full_scale_rpm = 1430.0\n")
    assert {r.quantity: r for r in sizing_rows(slow)}["crowd speed"].error > 0.5


def test_boulders_the_scan_shows_are_found_and_dug_into(fmu_path):
    from fmu.boulders import boulders_from_scan
    from fmu.plant import ShovelPlant
    from planner.pile_gen import generate_scan, pile_spec

    x0 = MACHINE.dig.plane_x_m
    spec = pile_spec(3, dig_x_m=x0, boulders=((x0, 0.5, 0.25, 0.15),))
    found = boulders_from_scan(generate_scan(spec).points, MACHINE)
    assert any(abs(b.y_m - (spec.toe_y_m + 0.5)) < 0.1 for b in found)
    # the plant puts a boulder where it is told, and the teeth meet it there
    face = Surface(np.array([[0.05, 1.2], [0.0, 0.0]]), 0.0, 1.0, 2.3, 1.0)
    names = ("status_word", "teeth_y_m", "teeth_z_m")
    run = lambda **kw: ShovelPlant(fmu_path, MACHINE, surface=face, parameters={"boulder_count": 0}, **kw)  # noqa: E731
    with run() as p:
        plain = p.run(np.full(300, 5.0), np.full(300, 6.0), names=names)
    i = 200  # a boulder centred where the teeth pass at step 200
    rock = (float(plain["teeth_y_m"][i]), float(plain["teeth_z_m"][i]))
    with run(boulders_yz=[rock]) as p:
        hit = p.run(np.full(300, 5.0), np.full(300, 6.0), names=names)
    assert not np.any(plain["status_word"] & BOULDER)
    assert np.any(hit["status_word"] & BOULDER)


def _segments(fmu_path, plan, rig, names, switches, **parameters):
    """The dig with disturbance inputs switched by name: switches = [(step, {name: value}), ...]."""
    prof = plan.profile
    h, c = np.asarray(prof["hoist_setpoint_mA"]), np.asarray(prof["crowd_setpoint_mA"])
    cuts = [k for k, _v in switches] + [len(h)]
    with ShovelPlant(fmu_path, rig, surface=plan.surface, start_yz_m=plan.start_yz_m, step_s=prof.cycle_s,
                     parameters=parameters) as p:
        first = p.outputs
        parts = [p.run(h[:cuts[0]], c[:cuts[0]], names=names)]
        for (a, values), b in zip(switches, cuts[1:]):
            p.set_disturbances(values)
            parts.append(p.run(h[a:b], c[a:b], names=names))
    return first, {n: np.concatenate([q[n] for q in parts]) for n in names}


QUIET = dict(sensor_noise_rpm=0.0, sensor_noise_N=0.0, resistance_field_enabled=False, boulder_count=0)


def test_the_disturbance_inputs_scale_the_resistance_and_jam_a_drive_by_name(fmu_path, plan):
    from fmu.plant import PlantError

    names = ("tangential_resistance_N", "hoist_speed_rpm", "hoist_torque_Nm")
    a, b = 450, 480  # steps: in the bank, the hoist at several hundred rpm
    _, base = _segments(fmu_path, plan, MACHINE, names, [], **QUIET)
    _, hard = _segments(fmu_path, plan, MACHINE, names, [(a, {"resistance_factor": 2.0}),
                                                         (b, {"resistance_factor": 1.0})], **QUIET)
    # the step the factor comes on: the same pose at its start, twice the resistance (the pose at
    # its end has moved a little less)
    assert hard["tangential_resistance_N"][a] / base["tangential_resistance_N"][a] == pytest.approx(2.0, rel=0.02)
    np.testing.assert_array_equal(hard["tangential_resistance_N"][:a], base["tangential_resistance_N"][:a])
    # a hoist jam above the torque limit: the motor stalls at its torque limit, and turns again after
    hd = MACHINE.drives.hoist
    limit = hd.overload * hd.rated_torque_Nm
    _, jam = _segments(fmu_path, plan, MACHINE, names, [(a, {"hoist_jam_torque_Nm": 2 * limit}),
                                                        (b, {"hoist_jam_torque_Nm": 0.0})], **QUIET)
    held = slice(a + 10, b)  # 0.1 s after the jam
    stall = MACHINE.plc.stall_speed_rpm
    assert np.all(np.abs(jam["hoist_speed_rpm"][held]) < stall)
    assert np.all(np.abs(jam["hoist_torque_Nm"][held]) >= 0.98 * limit)
    assert np.min(base["hoist_speed_rpm"][held]) > 5 * stall  # it would have turned
    assert np.max(jam["hoist_speed_rpm"][b:b + 50]) > 5 * stall
    # a drag below the torque limit: the speed loop carries it (more torque), the drive turns on
    _, drag = _segments(fmu_path, plan, MACHINE, names, [(a, {"hoist_jam_torque_Nm": 0.3 * limit}),
                                                         (b, {"hoist_jam_torque_Nm": 0.0})], **QUIET)
    assert np.min(drag["hoist_speed_rpm"][held]) > 5 * stall
    assert np.mean(drag["hoist_torque_Nm"][held] - base["hoist_torque_Nm"][held]) == pytest.approx(0.3 * limit, rel=0.2)
    with ShovelPlant(fmu_path, MACHINE) as p, pytest.raises(PlantError, match="no disturbance input 'enable'"):
        p.set_disturbances({"enable": 0.0})


def test_the_energy_audit_books_a_jam_and_a_resistance_spike(fmu_path, plan):
    on = {"resistance_factor": 3.0, "crowd_jam_torque_Nm": 10.0}
    o0, out = _segments(fmu_path, plan, MACHINE, AUDIT, [(400, on), (600, {"resistance_factor": 1.0,
                                                                           "crowd_jam_torque_Nm": 0.0})])
    _, ref = _segments(fmu_path, plan, MACHINE, AUDIT, [])
    motor = out["hoist_shaft_energy_J"][-1] + out["crowd_shaft_energy_J"][-1]
    parts = (out["potential_energy_J"][-1] - o0["potential_energy_J"] + out["kinetic_energy_J"][-1]
             - o0["kinetic_energy_J"] + out["motor_kinetic_energy_J"][-1] + out["resistance_work_J"][-1]
             + out["hoist_gear_loss_J"][-1] + out["crowd_gear_loss_J"][-1] - out["material_energy_J"][-1])
    assert parts == pytest.approx(motor, rel=0.005)
    # and they did something: more work against the resistance, more lost in the crowd gear
    assert out["resistance_work_J"][-1] > 1.1 * ref["resistance_work_J"][-1]
    assert out["crowd_gear_loss_J"][-1] > ref["crowd_gear_loss_J"][-1] + 100.0
