"""Parameter tables, validation and the ROS 2 parameter YAML reader of the core.

The tests walk the tables themselves (every spec with a minimum, every string spec with
choices), so a parameter added later is covered too.
"""
import math

import pytest

from r2r_control.core import parameters as P


def errors_of(params):
    with pytest.raises(P.ParameterError) as exc:
        P.validate(params)
    return exc.value


def with_value(name, value):
    flat = P.defaults()
    flat[name] = value
    return flat


def below(spec):
    """A value just below the minimum (or equal to it when the minimum is exclusive)."""
    lo = spec.minimum
    step = 1 if spec.type == P.INTEGER else max(1.0, abs(lo)) * 0.5
    value = lo - step
    return [float(value)] if spec.type == P.DOUBLE_ARRAY else value


NUMERIC_WITH_MIN = [p for p in P.ALL_PARAMS if p.minimum is not None
                    and p.type in (P.DOUBLE, P.INTEGER, P.DOUBLE_ARRAY)]
NUMERIC_WITH_MAX = [p for p in P.ALL_PARAMS if p.maximum is not None
                    and p.type in (P.DOUBLE, P.INTEGER, P.DOUBLE_ARRAY)]
DOUBLES = [p for p in P.ALL_PARAMS if p.type == P.DOUBLE]
STRING_CHOICES = [p for p in P.ALL_PARAMS if p.type == P.STRING and p.choices]


# ---------------------------------------------------------------------------------------
# 1. defaults, ranges, types
# ---------------------------------------------------------------------------------------

def test_defaults_validate_and_cover_every_spec():
    flat = P.validate(P.defaults())
    assert set(flat) == set(P.SPECS)
    for name, spec in P.SPECS.items():
        assert spec.check(flat[name]) is None
    assert len(P.SPECS) == len(P.ALL_PARAMS)             # no duplicated names


def test_node_tables_are_subsets_and_share_physics():
    for node in P.NODE_GROUPS:
        names = [p.name for p in P.node_table(node)]
        assert len(names) == len(set(names))
        assert set(names) <= set(P.SPECS)
        P.validate(P.defaults(P.node_table(node)), P.node_table(node))
    # controller and observer use the plant's physical parameters as the nominal model
    physics = {p.name for p in P.GROUPS["web"] + P.GROUPS["rolls"]}
    for node in ("plant", "observer", "controller"):
        assert physics <= {p.name for p in P.node_table(node)}


def test_paper_values_are_the_defaults():
    """Section 5 values where the paper gives them."""
    d = P.defaults()
    expected = {"unwinder.initial_radius": 0.1, "rewinder.initial_radius": 0.05,
                "unwinder.core_inertia": 1.5, "rewinder.core_inertia": 1.0,
                "web.span_length": 0.3, "web.width": 0.3, "unwinder.friction": 2.533e-5,
                "rewinder.friction": 2.533e-5, "web.youngs_modulus": 2.5e9,
                "controller.k_T1": 5.0, "controller.k_T2": 100.0, "controller.k_u1": 5.0,
                "controller.k_u2": 100.0, "controller.k_r1": 5.0, "controller.k_r2": 100.0,
                "observer.hgdob.eps_tension": 1e-3, "observer.hgdob.eps_unwinder": 1e-3,
                "observer.hgdob.eps_rewinder": 1e-3, "disturbance.tension.amplitude": 0.9,
                "disturbance.unwinder.amplitude": 0.3, "disturbance.rewinder.amplitude": 0.6,
                "disturbance.tension.frequency": 3.0}
    for name, value in expected.items():
        assert d[name] == value, name


@pytest.mark.parametrize("spec", NUMERIC_WITH_MIN, ids=[p.name for p in NUMERIC_WITH_MIN])
def test_value_below_minimum_refused_with_clear_message(spec):
    value = below(spec)
    err = errors_of(with_value(spec.name, value))
    line = next((e for e in err.errors if e.startswith(spec.name + " =")), None)
    assert line is not None, err.errors
    assert repr(value) in line                            # the value
    assert spec.range_text() in line                      # the allowed range
    assert f"{spec.minimum:g}" in line
    if spec.exclusive_minimum:
        value = [float(spec.minimum)] if spec.type == P.DOUBLE_ARRAY else spec.minimum
        err = errors_of(with_value(spec.name, value))
        assert any(e.startswith(spec.name + " =") for e in err.errors)
    else:                                                 # the minimum itself is allowed
        value = [float(spec.minimum)] if spec.type == P.DOUBLE_ARRAY else spec.minimum
        assert spec.check(spec.coerce(value)) is None


@pytest.mark.parametrize("spec", NUMERIC_WITH_MAX, ids=[p.name for p in NUMERIC_WITH_MAX])
def test_value_above_maximum_refused(spec):
    step = 1 if spec.type == P.INTEGER else max(1.0, abs(spec.maximum))
    value = spec.maximum + step
    if spec.type == P.DOUBLE_ARRAY:
        value = [float(value)]
    err = errors_of(with_value(spec.name, value))
    line = next(e for e in err.errors if e.startswith(spec.name + " ="))
    assert spec.range_text() in line


@pytest.mark.parametrize("spec", DOUBLES, ids=[p.name for p in DOUBLES])
def test_nan_and_inf_refused(spec):
    for bad in (float("nan"), float("inf"), -float("inf")):
        err = errors_of(with_value(spec.name, bad))
        line = next(e for e in err.errors if e.startswith(spec.name + " ="))
        assert "not finite" in line
        assert spec.range_text() in line


def test_nan_in_array_refused():
    err = errors_of(with_value("setpoint.tension.values", [50.0, float("nan")]))
    assert any("setpoint.tension.values" in e and "element 1" in e for e in err.errors)


@pytest.mark.parametrize("spec", STRING_CHOICES, ids=[p.name for p in STRING_CHOICES])
def test_string_choice_refused(spec):
    err = errors_of(with_value(spec.name, "no-such-choice"))
    line = next(e for e in err.errors if e.startswith(spec.name + " ="))
    assert "'no-such-choice'" in line
    for choice in spec.choices:
        assert repr(choice) in line
        P.validate(with_value(spec.name, choice))


def test_integer_for_double_accepted_as_float():
    out = P.validate({**P.defaults(), "controller.k_T2": 100, "web.youngs_modulus": 2500000000,
                      "setpoint.tension.values": [50, 60], "setpoint.tension.times": [0, 1]})
    for name in ("controller.k_T2", "web.youngs_modulus"):
        assert type(out[name]) is float
    assert out["controller.k_T2"] == 100.0
    assert all(type(v) is float for v in out["setpoint.tension.values"])
    assert all(type(v) is float for v in out["setpoint.tension.times"])


def test_wrong_types_refused():
    # a float for an integer is not silently truncated
    err = errors_of(with_value("plant.substeps", 4.5))
    assert any(e.startswith("plant.substeps =") and "integer" in e for e in err.errors)
    err = errors_of(with_value("plant.substeps", 4.0))
    assert any(e.startswith("plant.substeps =") for e in err.errors)
    # bool is not a number, even though bool is an int in Python
    err = errors_of(with_value("controller.k_T2", True))
    assert any(e.startswith("controller.k_T2 =") and "number" in e for e in err.errors)
    # strings for numbers, numbers for strings
    err = errors_of(with_value("controller.k_T2", "fast"))
    assert any(e.startswith("controller.k_T2 =") for e in err.errors)
    err = errors_of(with_value("controller.switching", 1))
    assert any(e.startswith("controller.switching =") for e in err.errors)
    err = errors_of(with_value("setpoint.tension.values", 50.0))
    assert any(e.startswith("setpoint.tension.values =") for e in err.errors)
    err = errors_of(with_value("setpoint.tension.values", []))
    assert any(e.startswith("setpoint.tension.values =") for e in err.errors)


def test_every_error_is_reported_at_once():
    flat = P.defaults()
    flat["web.width"] = -1.0
    flat["controller.k_T2"] = 0.0
    flat["observer.type"] = "kalman"
    err = errors_of(flat)
    assert len(err.errors) >= 3
    text = str(err)
    for name in ("web.width", "controller.k_T2", "observer.type"):
        assert name in text


def test_validate_does_not_modify_its_input():
    flat = P.defaults()
    flat["controller.k_T2"] = 100
    P.validate(flat)
    assert type(flat["controller.k_T2"]) is int


# ---------------------------------------------------------------------------------------
# 2. cross-parameter checks
# ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("roll", ["unwinder", "rewinder"])
@pytest.mark.parametrize("core", [0.1, 0.2])
def test_core_not_below_initial_radius_refused(roll, core):
    flat = P.defaults()
    flat[f"{roll}.initial_radius"] = 0.1
    flat[f"{roll}.core_radius"] = core
    err = errors_of(flat)
    assert any(f"{roll}.initial_radius" in e and f"{roll}.core_radius" in e
               for e in err.errors)
    assert P.cross_check({f"{roll}.initial_radius": 0.1, f"{roll}.core_radius": core})
    assert not P.cross_check({f"{roll}.initial_radius": 0.1, f"{roll}.core_radius": 0.099})


@pytest.mark.parametrize("prefix", ["setpoint.tension", "setpoint.line_speed"])
def test_setpoint_profile_checks(prefix):
    flat = P.defaults()
    flat[f"{prefix}.times"] = [0.0, 1.0]
    flat[f"{prefix}.values"] = [1.0]
    err = errors_of(flat)
    assert any(f"{prefix}.times" in e and "2 elements" in e and "1" in e for e in err.errors)
    for times in ([0.0, 2.0, 1.0], [0.0, 1.0, 1.0]):
        flat[f"{prefix}.times"] = times
        flat[f"{prefix}.values"] = [1.0, 1.0, 1.0]
        err = errors_of(flat)
        assert any(f"{prefix}.times" in e and "increasing" in e for e in err.errors)
    flat[f"{prefix}.times"] = [0.0, 1.0, 1.5]
    P.validate(flat)


def test_entry_tension_must_be_below_stiffness():
    flat = P.defaults()          # E S = 2.5e9 * 0.3 * 50e-6 = 37500 N
    flat["web.entry_tension"] = 37500.0
    err = errors_of(flat)
    assert any("web.entry_tension" in e and "37500" in e for e in err.errors)
    flat["web.entry_tension"] = 37499.0
    P.validate(flat)
    flat["plant.mismatch.modulus_scale"] = 0.8     # the true web: E S = 30000 N
    err = errors_of(flat)
    assert any("true web's E S = 30000 N" in e for e in err.errors), err.errors
    flat["web.entry_tension"] = 29999.0
    P.validate(flat)


def test_hgdob_eps_checks():
    flat = P.defaults()
    flat["observer.hgdob.eps_tension"] = 0.05e-3          # below a tenth of 1 ms
    err = errors_of(flat)
    assert any("observer.hgdob.eps_tension" in e and "tenth" in e for e in err.errors)
    flat["observer.hgdob.eps_tension"] = 0.11e-3
    P.validate(flat)
    flat["observer.hgdob.discretization"] = "euler"
    errors_of(flat)                                       # unstable for Euler
    flat["observer.hgdob.eps_tension"] = 0.51e-3
    P.validate(flat)
    # a faster loop makes the same eps acceptable
    flat["observer.hgdob.eps_tension"] = 0.4e-3
    flat["loop.rate_hz"] = 5000.0
    P.validate(flat)
    # eps checks only apply when the HGDOB is selected
    flat = P.defaults()
    flat["observer.hgdob.eps_tension"] = 0.01e-3
    flat["observer.type"] = "fuzzy"
    P.validate(flat)


def test_cross_check_skips_missing_names():
    assert P.cross_check({}) == []
    assert P.cross_check({"unwinder.initial_radius": 0.01}) == []


# ---------------------------------------------------------------------------------------
# 3. parameter YAML files
# ---------------------------------------------------------------------------------------

NESTED = """
/**:
  ros__parameters:
    web:
      thickness: 4.0e-5
      width: 0.25
    controller:
      k_T2: 120          # integer-looking double
      boundary_layer:
        tension: 0.1
controller:
  ros__parameters:
    controller:
      switching: saturation
    setpoint:
      tension:
        times: [0.0, 2.0]
        values: [50.0, 55.0]
/plant:
  ros__parameters:
    use_sim_time: false
    plant:
      mismatch:
        inertia_scale: 1.2
"""


def test_nested_yaml_flattens():
    flat = P.parse_parameter_yaml(NESTED)
    assert flat == {
        "web.thickness": 4.0e-5, "web.width": 0.25, "controller.k_T2": 120,
        "controller.boundary_layer.tension": 0.1, "controller.switching": "saturation",
        "setpoint.tension.times": [0.0, 2.0], "setpoint.tension.values": [50.0, 55.0],
        "plant.mismatch.inertia_scale": 1.2}


def test_load_parameter_file_fills_defaults_and_coerces(tmp_path):
    path = tmp_path / "params.yaml"
    path.write_text(NESTED)
    flat = P.load_parameter_file(str(path))
    assert set(flat) == set(P.SPECS)
    assert flat["controller.k_T2"] == 120.0 and type(flat["controller.k_T2"]) is float
    assert flat["web.thickness"] == 4.0e-5
    assert flat["loop.rate_hz"] == P.SPECS["loop.rate_hz"].default


def test_exponent_without_dot_read_as_double(tmp_path):
    """PyYAML (YAML 1.1) reads ``5e-05`` as a string; ROS 2 reads it as a double, and
    so must the in-process loader."""
    path = tmp_path / "exp.yaml"
    path.write_text("/**:\n  ros__parameters:\n    web: {thickness: 5e-05, youngs_modulus: 3e9}\n")
    flat = P.load_parameter_file(str(path))
    assert flat["web.thickness"] == 5e-05 and type(flat["web.thickness"]) is float
    assert flat["web.youngs_modulus"] == 3e9


def test_later_section_overrides_earlier():
    text = """
/**:
  ros__parameters:
    controller: {k_T2: 100.0}
controller:
  ros__parameters:
    controller: {k_T2: 150.0}
"""
    assert P.parse_parameter_yaml(text)["controller.k_T2"] == 150.0


def test_unknown_key_refused_naming_it():
    text = """
/**:
  ros__parameters:
    web:
      thicknes: 5.0e-5
controller:
  ros__parameters:
    controller: {k_T9: 1.0}
"""
    with pytest.raises(P.ParameterError) as exc:
        P.parse_parameter_yaml(text, source="my.yaml")
    msg = str(exc.value)
    assert "web.thicknes" in msg and "controller.k_T9" in msg
    assert "my.yaml" in msg


def test_unknown_node_section_refused():
    text = """
/recorder_typo:
  ros__parameters:
    web: {width: 0.3}
"""
    with pytest.raises(P.ParameterError) as exc:
        P.parse_parameter_yaml(text)
    assert "/recorder_typo" in str(exc.value)
    # but a section is accepted when its node is one of node_names
    P.parse_parameter_yaml("observer:\n  ros__parameters:\n    web: {width: 0.3}\n",
                           node_names=("observer",))
    with pytest.raises(P.ParameterError):
        P.parse_parameter_yaml("observer:\n  ros__parameters:\n    web: {width: 0.3}\n",
                               node_names=("plant",))


def test_section_without_ros_parameters_refused():
    with pytest.raises(P.ParameterError) as exc:
        P.parse_parameter_yaml("/**:\n  web: {width: 0.3}\n")
    assert "ros__parameters" in str(exc.value)
    with pytest.raises(P.ParameterError):
        P.parse_parameter_yaml("- just\n- a list\n")


def test_invalid_yaml_names_the_file(tmp_path):
    path = tmp_path / "broken.yaml"
    path.write_text("/**:\n  ros__parameters:\n    web: {width: [0.3\n")
    with pytest.raises(P.ParameterError) as exc:
        P.load_parameter_file(str(path))
    assert str(path) in str(exc.value)
    assert "YAML" in str(exc.value)


def test_missing_file_names_the_file(tmp_path):
    path = tmp_path / "nope.yaml"
    with pytest.raises(P.ParameterError) as exc:
        P.load_parameter_file(str(path))
    assert str(path) in str(exc.value)


def test_out_of_range_value_in_file_names_the_file(tmp_path):
    path = tmp_path / "bad_value.yaml"
    path.write_text("/**:\n  ros__parameters:\n    web: {width: -0.3}\n")
    with pytest.raises(P.ParameterError) as exc:
        P.load_parameter_file(str(path))
    assert str(path) in str(exc.value) and "web.width" in str(exc.value)


def test_empty_file_gives_defaults(tmp_path):
    path = tmp_path / "empty.yaml"
    path.write_text("")
    assert P.load_parameter_file(str(path)) == P.validate(P.defaults())


def test_range_text_examples():
    """What an operator reads in the error message."""
    assert P.SPECS["web.thickness"].range_text() == "(0, 0.01] m"
    assert P.SPECS["unwinder.friction"].range_text() == "[0, 100] N m s"
    assert P.SPECS["observer.type"].range_text().startswith("one of ")
    assert math.isfinite(P.SPECS["loop.rate_hz"].minimum)


# ---------------------------------------------------------------------------------------
# the shipped paper configuration
# ---------------------------------------------------------------------------------------

CONFIG = __import__("pathlib").Path(__file__).resolve().parent.parent / "config"


def test_paper_scenario_file_states_the_defaults():
    """config/paper_scenario.yaml and the tables must not drift apart."""
    text = (CONFIG / "paper_scenario.yaml").read_text()
    flat = P.parse_parameter_yaml(text, source="paper_scenario.yaml")
    assert len(flat) > 30
    defaults = P.defaults()
    for name, value in flat.items():
        assert P.SPECS[name].coerce(value) == defaults[name], name


@pytest.mark.parametrize("name, observer", [("paper_smc_sat", "none"), ("paper_hgdob", "hgdob"),
                                            ("paper_fuzzy", "fuzzy")])
def test_paper_variant_files_select_observer(name, observer):
    flat = P.load_parameter_file(str(CONFIG / f"{name}.yaml"))
    assert flat["observer.type"] == observer
    assert flat["controller.switching"] == "saturation"
