"""The FMU's parameters checked by name against the rig, at the plant's boundary: every parameter
the FMU takes from the rig carries the value of the rig key of that name, the range the FMU
enforces is the rig's own, and the generated model description and C header say the same, by
name, as the one variable table. (tests/test_fmu_by_name.py shows the compiled model reads them
by name; these run without building it.)"""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET

import annotated_types as at
import numpy as np
import pytest
from fmpy import read_model_description

import fmu.variables as fv
from fmu.params import PlantParams
from fmu.plant import PlantError
from hil.rig import load_rig, parse_rig
from logs.limits import Comparison
from planner.surface import Surface

RIG = load_rig()
SECTIONS = ("structure", "material", "plant", "signal", "fmu", "limits", "dig")
# FMU names that are not the rig key's own name: (section, key, index into a pair or None)
ALIAS = {"start_teeth_y_m": ("dig", "start_y_m", None), "start_teeth_z_m": ("dig", "start_z_m", None),
         "boulder_y_min_m": ("plant", "boulder_y_m", 0), "boulder_y_max_m": ("plant", "boulder_y_m", 1),
         "ne43_valid_low_mA": ("signal", "ne43_valid_mA", 0), "ne43_valid_high_mA": ("signal", "ne43_valid_mA", 1),
         "ne43_fault_low_mA": ("signal", "ne43_fault_mA", 0), "ne43_fault_high_mA": ("signal", "ne43_fault_mA", 1)}
CHOICES = {"resistance_law": fv.RESISTANCE_LAWS, "force_measurement": fv.FORCE_MEASUREMENTS}
# The FMU accepts 0 here ("no load growth", for studies), the rig file asks for a positive density.
FMU_CLOSED_AT_ZERO = {"density_kg_m3"}
RIG_PARAMS = [r[0] for r in fv.RIG_REAL_PARAMS + fv.RIG_INT_PARAMS]
SANITY_CAP = 100.0  # the rig file's bounds from here on keep typos out; they are not the machine's
# Names carry units: the unit a name's suffix says (longest suffix first)
SUFFIX_UNIT = {"_per_deg": "1",  # a coefficient per degree: the FMU declares it dimensionless
               "_rpm_s": "rpm/s", "_rad_s": "rad/s", "_m_s2": "m/s2", "_m_s": "m/s", "_kg_m3": "kg/m3",
               "_kgm2": "kg.m2", "_Nms": "N.m.s", "_Nm": "N.m", "_rpm": "rpm", "_m3": "m3", "_mA": "mA",
               "_kg": "kg", "_Pa": "Pa", "_deg": "deg", "_rad": "rad", "_N": "N", "_W": "W", "_J": "J",
               "_m": "m", "_s": "s"}


def table():
    """The variable table, built in the test (not at import) so that what is tested is today's."""
    return fv.variable_table(RIG)


def by_name():
    return fv.by_name(table())


def locate(rig, name):
    """(section model, key, index) of the rig key an FMU parameter of this name comes from."""
    if name in ALIAS:
        s, key, i = ALIAS[name]
        return getattr(rig, s), key, i
    for d in ("hoist", "crowd"):
        key = name.removeprefix(f"{d}_")
        if key != name and key in type(rig.drives.hoist).model_fields:
            return getattr(rig.drives, d), key, None
    for s in SECTIONS:
        if name in type(getattr(rig, s)).model_fields:
            return getattr(rig, s), name, None
    raise AssertionError(f"{name}: no rig key of this name")


def rig_value(rig, name):
    m, key, i = locate(rig, name)
    v = getattr(m, key)
    v = v[i] if i is not None else v
    return CHOICES[name].index(v) if name in CHOICES else v


def rig_range(model, key):
    lo, hi, lo_open, hi_open = -math.inf, math.inf, False, False
    for c in type(model).model_fields[key].metadata:
        if isinstance(c, at.Gt):
            lo, lo_open = c.gt, True
        elif isinstance(c, at.Ge):
            lo = c.ge
        elif isinstance(c, at.Lt):
            hi, hi_open = c.lt, True
        elif isinstance(c, at.Le):
            hi = c.le
    return lo, hi, lo_open, hi_open


@pytest.mark.parametrize("name", RIG_PARAMS)
def test_each_parameter_starts_at_the_rig_key_of_its_name(name):
    v = by_name()[name]
    assert v.causality == "parameter" and v.type == ("Real" if name in [r[0] for r in fv.RIG_REAL_PARAMS] else "Integer")
    assert v.start == rig_value(RIG, name) and v.description
    assert v.unit is None if v.type == "Integer" else v.unit in fv.UNITS
    assert fv.parameter_values(RIG)[name] == rig_value(RIG, name)


def test_a_rig_with_every_drive_value_distinct_reaches_the_fmu_by_name():
    # distinct values per drive, so a hoist key read for the crowd (or one key for another) shows
    text = '[material]\nresistance_field_enabled = true\n[signal]\nrange = "4-20mA"\n' + "\n".join(f"[drives.{d}]\ncurrent_lag_s = {0.002 + i * 0.001}\nanalog_filter_s = {0.01 + i * 0.003}\n"
                     f"coulomb_friction_Nm = {0.5 + i}\nviscous_friction_Nms = {0.002 + i * 0.001}\n"
                     f"backdriven_efficiency = {0.5 + i * 0.1}\nencoder_ppr = {1024 * (i + 1)}"
                     for i, d in enumerate(("hoist", "crowd")))
    rig = parse_rig(text)
    vals = fv.parameter_values(rig)
    for name in RIG_PARAMS:
        assert vals[name] == rig_value(rig, name), name
    assert vals["hoist_encoder_ppr"] == 1024 and vals["crowd_encoder_ppr"] == 2048
    assert vals["signal_4_20mA"] is True and vals["resistance_field_enabled"] is True
    assert fv.by_name(fv.variable_table(rig))["signal_4_20mA"].start is True


@pytest.mark.parametrize("name", [n for n in RIG_PARAMS if n not in CHOICES and n not in ALIAS])
def test_the_range_the_fmu_enforces_is_the_rigs_on_every_side_it_bounds(name):
    v = by_name()[name]
    lo, hi, lo_open, hi_open = rig_range(*locate(RIG, name)[:2])
    # every value the rig accepts, the FMU accepts
    assert v.lo < lo or (v.lo == lo and (lo_open or not v.lo_open)), (v, lo, lo_open)
    assert v.hi > hi or (v.hi == hi and (hi_open or not v.hi_open)), (v, hi, hi_open)
    # and where the FMU bounds a side, it is the rig's bound (not a looser one)
    if math.isfinite(v.lo):
        assert (v.lo, v.lo_open or name in FMU_CLOSED_AT_ZERO) == (lo, lo_open)
    if math.isfinite(v.hi):
        assert (v.hi, v.hi_open) == (hi, hi_open)
    # and every physical bound of the rig (not its sanity caps of 100 and more) the FMU enforces too
    if abs(lo) < SANITY_CAP:
        assert v.lo == lo, (name, v.lo, lo)
    if abs(hi) < SANITY_CAP:
        assert v.hi == hi, (name, v.hi, hi)


def test_a_choice_is_an_integer_over_its_choices_and_the_scan_parameters_are_bounded():
    b = by_name()
    for name, choices in CHOICES.items():
        assert (b[name].lo, b[name].hi) == (0, len(choices) - 1)
    assert (b["surface_k"].lo, b["surface_k"].hi) == (0, fv.MAX_K)
    assert (b["scan_boulder_count"].lo, b["scan_boulder_count"].hi) == (0, fv.MAX_SCAN_BOULDERS)
    for scale in ("surface_x_s_m", "surface_y_s_m"):  # a zero scale would divide by zero in the model
        assert (b[scale].lo, b[scale].lo_open, b[scale].start) == (0.0, True, 1.0)
    assert b["surface_beta_37"].start == 0.0 and b["surface_beta_37"].unit == "m"
    assert b["scan_boulder_7_z_m"].causality == "parameter" and b["scan_boulder_7_z_m"].unit == "m"
    assert b["enable"].causality == "input" and b["enable"].start is True and b["enable"].type == "Boolean"
    assert b["hoist_setpoint_mA"].unit == "mA" and b["status_word"].type == "Integer"
    assert all(v.description for v in b.values())
    assert b["surface_k"].start == 0 and b["scan_boulder_count"].start == 0  # no pile, no boulders unless set
    for v in b.values():
        suffix = next((x for x in SUFFIX_UNIT if v.name.endswith(x)), None)
        if v.type == "Real" and suffix is not None:
            assert v.unit == SUFFIX_UNIT[suffix], v.name
    assert fv.variable_table() == fv.variable_table(load_rig())  # the embedded rig by default


def test_value_references_count_from_zero_per_type_in_table_order():
    TABLE = table()
    BY_NAME = fv.by_name(TABLE)
    names = [v.name for v in TABLE]
    assert len(set(names)) == len(names)
    for typ in ("Real", "Integer", "Boolean"):
        assert [v.vr for v in TABLE if v.type == typ] == list(range(sum(v.type == typ for v in TABLE)))
    assert fv.vr3(BY_NAME["hoist_speed_rpm"]) == BY_NAME["hoist_speed_rpm"].vr
    assert fv.vr3(BY_NAME["noise_seed"]) == fv.VR3_INT_BASE + BY_NAME["noise_seed"].vr
    assert fv.vr3(BY_NAME["enable"]) == fv.VR3_BOOL_BASE + BY_NAME["enable"].vr


def _parse_header(text):
    defines = dict(re.findall(r"#define (\w+) (\S+)", text))
    arrays = {m[1]: [x.strip().strip('"') for x in m[2].split(",")] if m[2].strip() else []
              for m in re.finditer(r"static const .*? (\w+)\[N_\w\] = \{(.*)\};", text)}
    return defines, arrays


def test_the_c_header_names_every_variable_with_its_reference_start_and_range():
    guid = "{abc}"
    TABLE = table()
    text = fv.c_header(TABLE, guid)
    lines = text.splitlines()
    assert lines[0].startswith("/* Generated by fmu/variables.py") and lines[0].endswith("Do not edit. */")
    assert lines[1:4] == ["#ifndef SHOVEL_VARIABLES_H", "#define SHOVEL_VARIABLES_H", "#include <math.h>"]
    for prefix, ctype in (("R", "double"), ("I", "int"), ("B", "int")):
        assert f"static const {ctype} {prefix}_START[N_{prefix}] = " in text
    defines, arrays = _parse_header(text)
    assert defines["MODEL_GUID"] == '"{abc}"' and defines["MAX_K"] == str(fv.MAX_K)
    assert defines["VR3_INT_BASE"] == f"{fv.VR3_INT_BASE}u" and defines["VR3_TIME"] == f"{fv.VR3_TIME}u"
    assert defines["MAX_SCAN_BOULDERS"] == str(fv.MAX_SCAN_BOULDERS) and defines["VR3_BOOL_BASE"] == f"{fv.VR3_BOOL_BASE}u"
    assert defines["ST_ENABLED"] == "(1u" and "#define ST_BOULDER (1u << 14)" in fv.c_header(TABLE, guid)
    c = {"inf": math.inf, "HUGE_VAL": math.inf, "(-HUGE_VAL)": -math.inf}
    for prefix, typ in (("R", "Real"), ("I", "Integer"), ("B", "Boolean")):
        vs = [v for v in TABLE if v.type == typ]
        assert defines[f"N_{prefix}"] == str(len(vs))
        for v in vs:
            i = int(defines[f"{prefix}_{v.name}"])
            assert i == v.vr and arrays[f"{prefix}_NAME"][i] == v.name
            start = arrays[f"{prefix}_START"][i]
            want = 0 if v.start is None else v.start
            assert (float(start) if prefix == "R" else int(start)) == want, v.name
            assert float(c.get(arrays[f"{prefix}_LO"][i], arrays[f"{prefix}_LO"][i])) == v.lo, v.name
            assert float(c.get(arrays[f"{prefix}_HI"][i], arrays[f"{prefix}_HI"][i])) == v.hi, v.name
            assert int(arrays[f"{prefix}_OPEN"][i]) == int(v.lo_open) + 2 * int(v.hi_open), v.name
            assert int(arrays[f"{prefix}_CAUSALITY"][i]) == ("parameter", "input", "output").index(v.causality)
    assert text.endswith("#endif\n")
    # the open-bounds flags: bit 0 the lower, bit 1 the upper end
    one = (fv.Variable("x", "Real", "parameter", 0, "m", 1.0, "d", 0.0, 2.0, False, True),
           fv.Variable("y", "Real", "parameter", 1, "m", 1.0, "d", 0.0, 2.0, True, False))
    assert "static const unsigned char R_OPEN[N_R] = {2, 1};" in fv.c_header(one, guid)


@pytest.mark.parametrize("version", ["2.0", "3.0"])
def test_the_model_description_is_valid_fmi_and_says_what_the_table_says(tmp_path, version):
    TABLE = table()
    if version == "2.0":
        xml = fv.model_description_xml(TABLE, "{guid-1}", step_s=0.02)
    else:
        xml = fv.model_description_xml3(TABLE, "{guid-1}", step_s=0.02, internal_step_s=0.0005)
    path = tmp_path / "modelDescription.xml"
    path.write_text(xml)
    md = read_model_description(str(path), validate=True)  # the FMI schema
    assert md.fmiVersion == version and md.modelName == fv.MODEL_IDENTIFIER
    assert md.coSimulation.modelIdentifier == fv.MODEL_IDENTIFIER
    assert (md.guid if version == "2.0" else md.instantiationToken) == "{guid-1}"
    assert md.defaultExperiment.stepSize == "0.02"
    assert md.generationTool == "shovel-hil fmu/build.py"
    assert md.description == "Hoist and crowd drives of an electric rope shovel"
    got = {v.name: v for v in md.modelVariables}
    if version == "3.0":
        assert got.pop("time").causality == "independent"
        assert float(md.coSimulation.fixedInternalStepSize) == 0.0005
    assert list(got) == [v.name for v in TABLE]
    for v in TABLE:
        g = got[v.name]
        assert g.valueReference == (v.vr if version == "2.0" else fv.vr3(v)), v.name
        assert g.causality == v.causality and g.description == v.description, v.name
        assert g.variability == ("fixed" if v.causality == "parameter" else
                                 "continuous" if v.type == "Real" else "discrete"), v.name
        assert (g.unit if v.type == "Real" else None) == (v.unit if v.type == "Real" else None), v.name
        if v.start is None:
            assert g.start is None
        elif v.type == "Boolean":
            assert g.start == ("true" if v.start else "false")
        else:
            assert float(g.start) == v.start and (v.type == "Real" or g.start == str(v.start)), v.name
    outputs = [v for v in TABLE if v.causality == "output"]
    assert [u.variable.name for u in md.outputs] == [v.name for v in outputs]
    assert [u.variable.name for u in md.initialUnknowns] == [v.name for v in outputs]
    units = {u.name: u for u in md.unitDefinitions}
    assert units["rpm"].baseUnit.rad == 1 and units["rpm"].baseUnit.s == -1
    assert units["rpm"].baseUnit.factor == pytest.approx(2 * math.pi / 60)
    assert units["N"].baseUnit.kg == 1 and units["N"].baseUnit.factor == 1.0
    assert "s" in units
    root = ET.fromstring(xml.encode())
    assert {c.get("name") for c in root.iter("Category")} >= {"logStatusError", "logEvents"}
    assert xml.startswith('<?xml version="1.0" encoding="UTF-8"?>')
    assert '<Unit name="N"><BaseUnit kg="1" m="1" s="-2"/></Unit>' in xml  # factor 1 is not written
    cs = root.find("CoSimulation")
    for flag in ("canHandleVariableCommunicationStepSize",):
        assert cs.get(flag) == "true"
    for flag in ("canSerializeFMUState" if version == "3.0" else "canSerializeFMUstate",
                 "canBeInstantiatedOnlyOncePerProcess",
                 "providesDirectionalDerivatives" if version == "3.0" else "providesDirectionalDerivative"):
        assert cs.get(flag) == "false", flag


@pytest.mark.parametrize("version", ["2.0", "3.0"])
def test_only_reals_carry_units_and_the_defaults_are_a_10_ms_step(tmp_path, version):
    t = (fv.Variable("speed", "Real", "output", 0, "rpm", None, "a speed"),
         fv.Variable("ratio", "Real", "parameter", 1, None, 2.0, "no unit"),
         fv.Variable("count", "Integer", "output", 0, "rpm", None, "an integer with a unit in the table"))
    xml = fv.model_description_xml(t, "{g}") if version == "2.0" else fv.model_description_xml3(t, "{g}")
    path = tmp_path / "modelDescription.xml"
    path.write_text(xml)
    md = read_model_description(str(path), validate=True)
    units = {v.name: v.unit for v in md.modelVariables}
    assert units["speed"] == "rpm" and units["ratio"] is None and units["count"] is None
    assert md.defaultExperiment.stepSize == "0.01"
    if version == "3.0":
        assert float(md.coSimulation.fixedInternalStepSize) == 0.001


def test_the_build_description_lists_the_sources():
    text = fv.build_description_xml3(("a.c", "b.c"))
    assert '<SourceFile name="a.c"/>\n      <SourceFile name="b.c"/>\n' in text
    root = ET.fromstring(text.encode())
    assert root.get("fmiVersion") == "3.0"
    assert root.find("BuildConfiguration").get("modelIdentifier") == fv.MODEL_IDENTIFIER
    assert root.find("BuildConfiguration/SourceFileSet").get("language") == "C99"
    assert [f.get("name") for f in root.iter("SourceFile")] == ["a.c", "b.c"]


def test_the_digest_changes_with_any_reference_start_or_range():
    TABLE = table()
    d = fv.table_digest(TABLE)
    assert d == fv.table_digest(fv.variable_table(RIG)) and len(d) == 64
    t = list(TABLE)
    i = next(i for i, v in enumerate(t) if v.name == "hoist_overload")
    for change in ({"start": 2.0}, {"hi": 6.0}, {"lo": 1.5}, {"vr": 999}, {"unit": "N"}, {"name": "x"},
                   {"causality": "input"}, {"type": "Integer"}):
        other = list(t)
        other[i] = fv.Variable(**{**t[i].__dict__, **change})
        assert fv.table_digest(tuple(other)) != d, change


# -- the plant set and the values handed to the FMU --------------------------------------------
def test_the_ideal_set_overrides_exactly_the_planner_model_parameters():
    ideal = parse_rig('[plant]\nset = "ideal"\n[fmu]\nsensor_noise_rpm = 3.0\n[signal]\ninverter_adc_bits = 10')
    vals = fv.parameter_values(ideal, boulders_yz=[(2.5, 0.3)])
    over = fv.ideal_overrides()
    assert {k: vals[k] for k in over} == over
    # the planner's model: all material enters, nothing spills, the load spread over the dipper,
    # exact signals and readings
    assert {k: over[k] for k in ("fill_efficiency", "fill_hindrance_exponent", "spill_time_s", "load_start_frac",
                                 "load_end_frac", "sensor_noise_N", "analog_output_delay_s")} == {
        "fill_efficiency": 1.0, "fill_hindrance_exponent": 0.0, "spill_time_s": 0.0, "load_start_frac": 0.0,
        "load_end_frac": 1.0, "sensor_noise_N": 0.0, "analog_output_delay_s": 0.0}
    assert over["resistance_law"] == fv.RESISTANCE_LAWS.index("planner")
    assert over["force_measurement"] == fv.FORCE_MEASUREMENTS.index("load_cell")
    assert vals["sensor_noise_rpm"] == 0.0 and vals["inverter_adc_bits"] == 0 and vals["scan_boulder_count"] == 0
    assert vals["resistance_field_enabled"] is False and vals["boulder_count"] == 0
    for d in ("hoist", "crowd"):
        assert vals[f"{d}_encoder_ppr"] == 0 and vals[f"{d}_coulomb_friction_Nm"] == 0.0
        assert vals[f"{d}_viscous_friction_Nms"] == 0.0 and vals[f"{d}_backdriven_efficiency"] == 0.0
    machine = fv.parameter_values(parse_rig('[plant]\nset = "machine"\n[fmu]\nsensor_noise_rpm = 3.0'))
    assert machine["sensor_noise_rpm"] == 3.0
    # everything else is the rig's in both sets
    assert all(vals[k] == machine[k] for k in vals if k not in over and k in RIG_PARAMS
               and k not in ("inverter_adc_bits", "sensor_noise_rpm"))
    assert set(over) <= set(by_name())


def test_start_pose_and_scan_boulders_reach_their_parameters():
    vals = fv.parameter_values(RIG, start_yz_m=(2.25, -0.5), boulders_yz=[(float(i), -float(i)) for i in range(1, 11)])
    assert (vals["start_teeth_y_m"], vals["start_teeth_z_m"]) == (2.25, -0.5)
    assert vals["scan_boulder_count"] == fv.MAX_SCAN_BOULDERS
    for i in range(fv.MAX_SCAN_BOULDERS):
        assert (vals[f"scan_boulder_{i}_y_m"], vals[f"scan_boulder_{i}_z_m"]) == (i + 1.0, -(i + 1.0))
    few = fv.parameter_values(RIG, boulders_yz=[(3.0, 0.2)])
    assert few["scan_boulder_count"] == 1 and few["scan_boulder_0_y_m"] == 3.0
    assert few["scan_boulder_1_y_m"] == 0.0 and few["scan_boulder_7_z_m"] == 0.0
    assert set(vals) == {v.name for v in table() if v.causality == "parameter"}
    assert vals["surface_k"] == 0
    pile = fv.parameter_values(RIG, surface=Surface(np.ones((2, 2)), 0.5, 2.0, 1.5, 3.0))
    assert pile["surface_k"] == 2 and pile["surface_beta_11"] == 1.0 and pile["surface_y_c_m"] == 1.5


def test_a_surface_reaches_the_fmu_coefficient_by_coefficient():
    beta = np.arange(1.0, 10.0).reshape(3, 3)
    vals = fv.surface_values(Surface(beta, 1.5, 2.0, 2.5, 3.0))
    assert vals["surface_k"] == 3
    assert (vals["surface_x_c_m"], vals["surface_x_s_m"], vals["surface_y_c_m"], vals["surface_y_s_m"]) == (
        1.5, 2.0, 2.5, 3.0)
    assert vals["surface_beta_12"] == 6.0 and vals["surface_beta_21"] == 8.0 and vals["surface_beta_33"] == 0.0
    none = fv.surface_values(None)
    assert none["surface_k"] == 0 and none["surface_x_s_m"] == 1.0 and none["surface_y_s_m"] == 1.0
    assert none["surface_x_c_m"] == 0.0 and none["surface_y_c_m"] == 0.0 and none["surface_beta_00"] == 0.0
    with pytest.raises(PlantError, match="up to k = 10"):
        fv.surface_values(Surface(np.zeros((11, 11)), 0.0, 1.0, 0.0, 1.0))
    with pytest.raises(PlantError, match=r"shape \(2, 3\)"):
        fv.surface_values(Surface(np.zeros((2, 3)), 0.0, 1.0, 0.0, 1.0))
    assert fv.surface_values(Surface(np.ones((10, 10)), 0.0, 1.0, 0.0, 1.0))["surface_beta_99"] == 1.0


def test_c_doubles():
    assert fv._c_double(math.inf) == "HUGE_VAL" and fv._c_double(-math.inf) == "(-HUGE_VAL)"
    assert fv._c_double(0.1) == "0.1" and fv._c_double(3) == "3.0"


# -- fmu/params.py ----------------------------------------------------------------------------
@pytest.mark.parametrize(("bad", "message"), [
    ({"load_start_frac": 0.5, "load_end_frac": 0.5}, "load_start_frac must be below load_end_frac"),
    ({"spill_elevation_deg": 10.0, "heaped_elevation_deg": 10.0}, "spill_elevation_deg must be below heaped"),
    ({"boulder_y_m": (3.0, 2.9)}, "boulder_y_m: lower end above the upper end"),
])
def test_plant_ranges_in_the_wrong_order_are_refused(bad, message):
    with pytest.raises(ValueError, match=message):
        PlantParams(**bad)
    PlantParams(boulder_y_m=(3.0, 3.0), load_start_frac=0.4, load_end_frac=0.41, spill_elevation_deg=9.9,
                heaped_elevation_deg=10.0)


def test_the_ideal_set_lays_its_limits_over_the_comparison_and_the_machine_set_keeps_it():
    base = RIG.comparison
    machine = PlantParams(set="machine", ideal_limits={"speed_rmse_pct_max": 0.5})
    assert machine.comparison(base) is base
    ideal = PlantParams(set="ideal", ideal_limits={"speed_rmse_pct_max": 0.5, "energy_error_pct_max": 2.0})
    got = ideal.comparison(base)
    assert isinstance(got, Comparison)
    assert got.speed_rmse_pct_max == 0.5 and got.energy_error_pct_max == 2.0
    assert got.model_dump() == {**base.model_dump(), "speed_rmse_pct_max": 0.5, "energy_error_pct_max": 2.0}


def test_a_scan_boulder_reaches_the_fmu_in_any_of_its_forms_with_its_radius():
    from types import SimpleNamespace

    from fmu.boulders import ScanBoulder

    forms = [ScanBoulder(1.5, -0.25, 0.3, 0.1), {"y_m": 1.5, "z_m": -0.25, "radius_m": 0.3}, (1.5, -0.25, 0.3),
             SimpleNamespace(y_m=1.5, z_m=-0.25, radius_m=0.3)]
    assert [fv.scan_boulder_yzr(b) for b in forms] == [(1.5, -0.25, 0.3)] * 4
    # no radius given: 0, which the FMU reads as the rig's boulder_radius_m
    for b in ({"y_m": 1.5, "z_m": -0.25}, (1.5, -0.25), SimpleNamespace(y_m=1.5, z_m=-0.25)):
        assert fv.scan_boulder_yzr(b) == (1.5, -0.25, 0.0)
    vals = fv.parameter_values(RIG, boulders_yz=[ScanBoulder(2.0, 0.5, 0.4, 0.1), (3.0, 0.25)])
    assert vals["scan_boulder_count"] == 2
    assert [vals[f"scan_boulder_{i}_radius_m"] for i in range(fv.MAX_SCAN_BOULDERS)] == \
        [0.4] + [0.0] * (fv.MAX_SCAN_BOULDERS - 1)  # the unused slots hold nothing


def test_the_c_header_lists_each_boulder_coordinates_references_in_boulder_order():
    TABLE = table()
    text = fv.c_header(TABLE, "{abc}")
    vr = {v.name: v.vr for v in TABLE if v.type == "Real"}
    for arr, fmt, n in (("R_SCAN_BOULDER", "scan_boulder_{i}_{c}", fv.MAX_SCAN_BOULDERS),
                        ("R_BOULDER", "boulder_{i}_{c}", fv.MAX_BOULDERS)):
        for c, suffix in (("y_m", "Y"), ("z_m", "Z"), ("radius_m", "RADIUS")):
            m = re.search(rf"^#define {arr}_{suffix}_VRS \{{(.*)\}}$", text, re.M)
            assert m, (arr, suffix)
            names = [fmt.format(i=i, c=c) for i in range(n)]
            assert m.group(1).split(", ") == [f"R_{name}" for name in names]
            for name in names:  # each element is the variable's value reference
                assert re.search(rf"^#define R_{name} {vr[name]}$", text, re.M), name
