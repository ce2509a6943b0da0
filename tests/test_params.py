"""The robot parameters against the paper's numbers, their round trip and their validation."""

from __future__ import annotations

import math
import re

import pytest

from prs3_env.robot import params
from prs3_env.robot.params import (
    ParamMeta,
    RobotParams,
    RobotParamsError,
    RobotRangeWarning,
    as_built_fields,
    physical_fields,
)

P = RobotParams.default()
TEXT = P.to_toml_string()

# Values printed in Valles et al. (2012), SI units.
PAPER_VALUES = {
    "motor_continuous_torque": 2.86,        # N m, BMS465 AH
    "motor_peak_torque": 11.43,             # N m
    "motor_max_speed": 2000.0 * 2.0 * math.pi / 60.0,  # 2000 rpm = 209.44 rad/s
    "amplifier_peak_current": 10.0,         # A, BA10
    "amplifier_continuous_current": 5.0,    # A
    "dac_bits": 12,                         # PCI-1720
    "dac_range": 10.0,                      # V
    "control_period": 0.01,                 # s
    "first_leg_angle": math.pi / 6.0,       # rad, D-H table
}


def _edit(text: str, name: str, old: str, new: str) -> str:
    """Replace ``old`` by ``new`` in the single line that defines field ``name``."""
    pattern = re.compile(rf"^{re.escape(name)} = \{{.*$", re.MULTILINE)
    (line,) = pattern.findall(text)
    assert old in line, (old, line)
    return text.replace(line, line.replace(old, new, 1))


def _set_value(text: str, name: str, value: str) -> str:
    pattern = re.compile(rf"^({re.escape(name)} = \{{ value = )(\[[^\]]*\]|[^,\[]+)(, .*)$",
                         re.MULTILINE)
    new, n = pattern.subn(rf"\g<1>{value}\g<3>", text)
    assert n == 1
    return new


def _load_error(text: str) -> RobotParamsError:
    with pytest.raises(RobotParamsError) as info:
        RobotParams.from_toml_string(text)
    return info.value


# --- defaults ------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", sorted(PAPER_VALUES))
def test_default_paper_values(name: str) -> None:
    value = getattr(P, name)
    expected = PAPER_VALUES[name]
    assert value == pytest.approx(expected, rel=1e-12, abs=0.0)
    assert P.meta[name].source == "paper"


def test_default_spot_values() -> None:
    assert P.motor_max_speed == pytest.approx(209.44, abs=5e-3)       # rad/s
    assert isinstance(P.dac_bits, int) and P.dac_bits == 12
    assert P.first_leg_angle == pytest.approx(math.pi / 6, abs=1e-15)


def test_every_physical_field_has_meta_with_known_source() -> None:
    optional = {f.name for f in as_built_fields()}
    names = [f.name for f in physical_fields() if f.name not in optional]
    # 41 physical values and the 3 [tolerance] bands the bundled file gives
    assert len(names) == 44 and len(optional) == 14
    missing = [n for n in names if n not in P.meta]
    assert missing == []
    bad = {n: P.meta[n].source for n in names if P.meta[n].source not in params.SOURCES}
    assert bad == {}


def test_paper_sources_are_exactly_the_printed_values() -> None:
    paper = {n for n, m in P.meta.items() if m.source == "paper"}
    assert paper == set(PAPER_VALUES)
    # Everything the paper does not print is marked as such (geometry, inertia, friction).
    for name in ("base_radius", "platform_radius", "rod_length", "platform_mass",
                 "viscous_friction", "motor_torque_constant"):
        assert P.meta[name].source == "estimate", name
    assert P.meta["encoder_counter_bits"].source == "datasheet"
    assert P.encoder_counter_bits == 24


def test_default_values_lie_in_their_typical_ranges() -> None:
    outside = {}
    for f in physical_fields():
        if f.name not in P.meta:  # an [as_built] deviation the drawing leaves neutral
            continue
        rng = P.meta[f.name].range
        if rng is not None and not rng[0] <= getattr(P, f.name) <= rng[1]:
            outside[f.name] = (getattr(P, f.name), rng)
    assert outside == {}
    # Ranges are converted to SI with their value: 30..60 deg in rad.
    assert P.meta["rod_elevation_min"].range == pytest.approx(
        (math.radians(30.0), math.radians(60.0)), abs=1e-15)


def test_home_rod_elevation_is_about_two_fifths_pi() -> None:
    err = abs(P.home_rod_elevation - 2.0 * math.pi / 5.0)
    assert err < math.radians(3.0)
    assert P.home_rod_elevation == pytest.approx(math.acos(0.10 / 0.32), abs=1e-15)


# --- round trip ----------------------------------------------------------------------------------

@pytest.mark.parametrize("changes", [{}, {"platform_radius": 0.1, "rod_length": 0.4},
                                     {"first_leg_angle": 1.0, "screw_lead": 0.005,
                                      "platform_com": (0.001, -0.002, 0.02)}],
                         ids=["default", "geometry", "drive"])
def test_round_trip_through_file(tmp_path, changes) -> None:
    robot = P.replace(**changes)
    for name, value in changes.items():
        assert getattr(robot, name) == value
    path = tmp_path / "robot.toml"
    robot.to_toml(path)
    loaded = RobotParams.from_toml(path)
    assert loaded == robot
    assert loaded.name == robot.name
    for f in physical_fields():
        a, b = getattr(loaded, f.name), getattr(robot, f.name)
        assert a == b and type(a) is type(b), f.name
        if f.name not in robot.meta:  # a neutral [as_built] deviation: not written
            assert f.name not in loaded.meta
            continue
        if "default" in f.metadata and a == f.metadata["default"]:
            # a [tolerance] band at its default is not written back (nor hashed)
            assert f.name not in loaded.meta
            continue
        assert loaded.meta[f.name] == robot.meta[f.name], f.name
        m = loaded.meta[f.name]
        assert (m.source, m.range, m.note) == (robot.meta[f.name].source,
                                               robot.meta[f.name].range,
                                               robot.meta[f.name].note)
    if changes:
        assert loaded != P


def test_replace_keeps_meta_and_code_made_robot_round_trips(tmp_path) -> None:
    robot = P.replace(rod_length=0.4)
    assert robot.meta["rod_length"] == P.meta["rod_length"]
    bare = RobotParams(**{f.name: getattr(P, f.name) for f in physical_fields()})
    assert bare == P
    path = tmp_path / "bare.toml"
    bare.to_toml(path)
    loaded = RobotParams.from_toml(path)
    assert loaded == P
    assert loaded.meta["rod_length"] == ParamMeta(source="estimate", note="set in code")


def test_units_are_converted_on_loading() -> None:
    text = _edit(TEXT, "stroke", 'unit = "m"', 'unit = "mm"')
    text = _set_value(text, "stroke", "250.0")
    text = _edit(text, "stroke", "range = [0.2, 0.3]", "range = [200.0, 300.0]")
    text = _edit(text, "first_leg_angle", 'unit = "rad"', 'unit = "deg"')
    text = _set_value(text, "first_leg_angle", "30.0")
    text = _edit(text, "rotor_inertia", 'unit = "kg m^2"', 'unit = "kg cm^2"')
    text = _edit(text, "rotor_inertia", "range = [3e-05, 0.0005]", "range = [0.3, 5.0]")
    text = _set_value(text, "rotor_inertia", "1.0")
    text = _edit(text, "motor_max_speed", 'unit = "rad/s"', 'unit = "rpm"')
    text = _set_value(text, "motor_max_speed", "3000.0")
    robot = RobotParams.from_toml_string(text)
    assert robot.stroke == pytest.approx(0.25, abs=1e-15)
    assert robot.meta["stroke"].range == pytest.approx((0.2, 0.3), abs=1e-15)
    assert robot.first_leg_angle == pytest.approx(math.pi / 6.0, abs=1e-15)
    assert robot.rotor_inertia == pytest.approx(1e-4, rel=1e-14)
    assert robot.meta["rotor_inertia"].range == pytest.approx((3e-5, 5e-4), rel=1e-14)
    assert robot.motor_max_speed == pytest.approx(314.159265, abs=1e-6)
    assert robot.slider_max == pytest.approx(0.30, abs=1e-15)


# --- errors --------------------------------------------------------------------------------------

def _check(err: RobotParamsError, field: str, *words: str) -> str:
    msg = str(err)
    assert err.field == field
    assert field in msg
    for w in words:
        assert w in msg, (w, msg)
    return msg


def test_missing_field() -> None:
    text = re.sub(r"^rod_length = .*\n", "", TEXT, flags=re.MULTILINE)
    assert "rod_length" not in text.split("[inertia]")[0]
    _check(_load_error(text), "rod_length", "missing", "[geometry]", "'m'")


def test_a_value_outside_its_declared_range_is_refused_unless_allowed() -> None:
    """A platform of 45 t in a file that declares 2-10 kg: refused, naming the field, the
    value, the range and the way round; allowed, it loads with a warning saying the same."""
    text = _set_value(TEXT, "platform_mass", "45000.0")
    _check(_load_error(text), "platform_mass", "45000.0 kg", "[2, 10] kg",
           "allow_out_of_range=True", "--allow-out-of-range")
    with pytest.warns(RobotRangeWarning, match=r"platform_mass: 45000.0 kg lies outside"):
        robot = RobotParams.from_toml_string(text, allow_out_of_range=True)
    assert robot.platform_mass == 45000.0
    # the bounds belong to the range, compared in SI (the file's 30-60 deg as radians)
    assert RobotParams.from_toml_string(_set_value(TEXT, "platform_mass", "10.0")) \
        .platform_mass == 10.0
    low = P.meta["rod_elevation_min"].range[0]
    assert low == pytest.approx(math.radians(30.0), abs=1e-15)
    edge = _set_value(TEXT, "rod_elevation_min", repr(low))
    assert RobotParams.from_toml_string(edge).rod_elevation_min == low
    _check(_load_error(_set_value(TEXT, "rod_elevation_min", "0.5")), "rod_elevation_min",
           "0.5 rad lies outside its declared range [0.523599, 1.0472] rad")


def test_negative_value() -> None:
    err = _load_error(_set_value(TEXT, "rod_mass", "-1"))
    _check(err, "rod_mass", "positive", "-1")


def test_unknown_field_suggests_the_right_name() -> None:
    err = _load_error(TEXT.replace("\nbase_radius = ", "\nbase_raduis = "))
    _check(err, "base_raduis", "unknown", "did you mean 'base_radius'")


def test_field_in_wrong_section() -> None:
    line = re.search(r"^rod_mass = .*\n", TEXT, flags=re.MULTILINE).group(0)
    text = TEXT.replace(line, "").replace("[drive]\n", "[drive]\n" + line)
    _check(_load_error(text), "rod_mass", "[inertia]", "[drive]")


def test_unaccepted_unit() -> None:
    err = _load_error(_edit(TEXT, "rod_length", 'unit = "m"', 'unit = "inch"'))
    _check(err, "rod_length", "'inch'", "not accepted", "'mm'")


def test_missing_source() -> None:
    err = _load_error(_edit(TEXT, "rod_length", 'source = "estimate", ', ""))
    _check(err, "rod_length", "'source'")


def test_bad_source() -> None:
    err = _load_error(_edit(TEXT, "rod_length", 'source = "estimate"', 'source = "guess"'))
    _check(err, "rod_length", "'guess'", "paper", "identified")


def test_platform_wider_than_base() -> None:
    err = _load_error(_set_value(TEXT, "platform_radius", "0.3"))
    _check(err, "platform_radius", "0.3", "base_radius", "0.25")
    with pytest.raises(RobotParamsError) as info:
        P.replace(platform_radius=0.3)
    assert info.value.field == "platform_radius"


def test_rod_too_short_to_reach() -> None:
    err = _load_error(_set_value(TEXT, "rod_length", "0.05"))
    msg = _check(err, "rod_length", "too short", "0.05")
    assert re.search(r"0\.1\d* m", msg)          # g - h = 0.1 m


def test_nan_via_replace() -> None:
    with pytest.raises(RobotParamsError) as info:
        P.replace(rod_mass=float("nan"))
    _check(info.value, "rod_mass", "finite", "nan")


def test_non_integer_count() -> None:
    err = _load_error(_set_value(TEXT, "encoder_lines", "1000.5"))
    _check(err, "encoder_lines", "integer", "1000.5")


def test_wrong_vector_length() -> None:
    err = _load_error(_set_value(TEXT, "platform_com", "[0.0, 0.0]"))
    _check(err, "platform_com", "three")


def test_invalid_toml() -> None:
    err = _load_error(TEXT.replace("[geometry]", "[geometry", 1))
    _check(err, "robot file", "not valid TOML")


def test_nonexistent_path(tmp_path) -> None:
    path = tmp_path / "no_such_robot.toml"
    with pytest.raises(RobotParamsError) as info:
        RobotParams.from_toml(path)
    _check(info.value, "robot file", "cannot read", "no_such_robot.toml")


def test_errors_are_value_errors() -> None:
    assert issubclass(RobotParamsError, ValueError)


# --- derived values ------------------------------------------------------------------------------

def test_reflected_inertia() -> None:
    expected = P.rotor_inertia * (2.0 * math.pi / P.screw_lead) ** 2
    assert P.reflected_inertia == pytest.approx(expected, rel=1e-14)
    assert P.reflected_inertia == pytest.approx(39.48, abs=5e-3)    # kg


def test_force_per_current_and_volt() -> None:
    expected = P.motor_torque_constant * 2.0 * math.pi / P.screw_lead * P.screw_efficiency
    assert P.force_per_current == pytest.approx(expected, rel=1e-14)
    assert P.force_per_current == pytest.approx(418.5, abs=0.1)     # N/A
    assert P.force_per_volt == pytest.approx(expected * P.amplifier_gain, rel=1e-14)
    assert P.peak_force == pytest.approx(expected * 10.0, rel=1e-14)


def test_encoder_resolution_and_dac_lsb() -> None:
    assert P.encoder_resolution == pytest.approx(2.5e-6, rel=1e-14)   # m/count
    assert P.dac_lsb == pytest.approx(20.0 / 4096, rel=1e-15)          # V


def test_slider_limits_and_home_pose() -> None:
    assert P.slider_max == pytest.approx(P.slider_min + P.stroke, abs=1e-15)
    assert P.slider_max == pytest.approx(0.30, abs=1e-15)
    assert P.home_slider_position == pytest.approx(0.175, abs=1e-15)
    q_home = P.slider_min + P.stroke / 2.0
    g, h, la = P.base_radius, P.platform_radius, P.rod_length
    z, roll, pitch = P.home_pose
    assert z == pytest.approx(q_home + math.sqrt(la**2 - (g - h) ** 2), abs=1e-15)
    assert z == pytest.approx(0.47897, abs=1e-5)
    assert (roll, pitch) == (0.0, 0.0)
    assert P.screw_ratio == pytest.approx(628.3185, abs=1e-4)


def test_round_trip_with_newline_in_name_and_note(tmp_path) -> None:
    meta = dict(P.meta)
    meta["rod_length"] = ParamMeta(source="measured", range=(0.3, 0.34),
                                   note="measured twice:\ncaliper and CMM")
    robot = P.replace(name="lab robot\nsecond line", meta=meta)
    path = tmp_path / "robot.toml"
    robot.to_toml(path)
    loaded = RobotParams.from_toml(path)
    assert loaded == robot
    assert loaded.name == "lab robot\nsecond line"
    assert loaded.meta["rod_length"].note == "measured twice:\ncaliper and CMM"
