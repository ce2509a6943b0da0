"""Task-space references: exact derivatives, the built-in shapes, tables, joint-space sampling."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from prs3_env.references import (
    HeaveSine,
    MultiSine,
    PointToPoint,
    RandomSmooth,
    Reference,
    SampledTable,
    paper_fig10_periods,
    sample_reference,
)
from prs3_env.robot import kinematics as kin
from prs3_env.robot.params import RobotParams

PARAMS = RobotParams.default()
HOME = np.array(PARAMS.home_pose)


def _table() -> SampledTable:
    t = np.linspace(0.0, 2.0, 21)
    z = HOME[0] + 0.02 * np.sin(math.pi * t) ** 2
    roll = 0.1 * np.sin(math.pi * t) * np.cos(0.5 * t)
    pitch = -0.05 * (1.0 - np.cos(math.pi * t))
    return SampledTable(np.column_stack([t, z, roll, pitch]))


def _references() -> dict[str, Reference]:
    return {
        "heave_sine": HeaveSine.about_home(PARAMS, 0.03, 0.8, 4.0, phase=0.4),
        "multi_sine": MultiSine.about_home(PARAMS, (0.02, 0.1, 0.08), (1.1, 1.7, 0.9),
                                           (0.0, 1.0, 2.0), 5.0),
        "point_to_point": PointToPoint(
            [HOME + (0.03, 0.0, 0.0), HOME + (-0.02, 0.1, -0.05), HOME + (0.0, -0.08, 0.12)],
            hold=(0.4, 0.5, 0.3), transition=0.6, start=HOME),
        "random_smooth": RandomSmooth.about_home(PARAMS, (0.03, 0.1, 0.1), 1.5, 6.0, seed=7),
        "sampled_table": _table(),
    }


REFS = _references()


@pytest.fixture(params=list(REFS), ids=list(REFS))
def ref(request) -> Reference:
    return REFS[request.param]


# --- the interface, for every reference ---------------------------------------------------------

def test_derivatives_are_exact_against_finite_differences(ref: Reference) -> None:
    h = 1e-5
    t = np.random.default_rng(3).uniform(h, ref.duration - h, 400)
    pose, vel, acc = ref.evaluate(t)
    p_plus, v_plus, _ = ref.evaluate(t + h)
    p_minus, v_minus, _ = ref.evaluate(t - h)
    fd_vel = (p_plus - p_minus) / (2.0 * h)
    fd_acc = (v_plus - v_minus) / (2.0 * h)
    assert np.max(np.abs(vel)) > 0.01                       # the motion is not trivial
    np.testing.assert_allclose(fd_vel, vel, rtol=1e-6, atol=1e-7 * np.max(np.abs(vel)))
    np.testing.assert_allclose(fd_acc, acc, rtol=1e-5, atol=1e-6 * np.max(np.abs(acc)))


def test_vectorised_evaluation_equals_scalar(ref: Reference) -> None:
    t = np.linspace(0.0, ref.duration, 37)
    pose, vel, acc = ref.evaluate(t)
    assert pose.shape == vel.shape == acc.shape == (37, 3)
    for k, tk in enumerate(t):
        p1, v1, a1 = ref.evaluate(float(tk))
        assert p1.shape == v1.shape == a1.shape == (3,)
        np.testing.assert_allclose(p1, pose[k], rtol=1e-15, atol=1e-15)
        np.testing.assert_allclose(v1, vel[k], rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(a1, acc[k], rtol=1e-14, atol=1e-13)
    np.testing.assert_array_equal(ref.initial_pose(), ref.evaluate(0.0)[0])


def test_times_outside_the_duration_are_rejected(ref: Reference) -> None:
    d = ref.duration
    for bad in (-0.01, d + 0.25, math.nan):
        with pytest.raises(ValueError, match="outside the reference's time range") as info:
            ref.evaluate(np.array([0.0, bad]))
        assert f"{bad!r}" in str(info.value) and "index 1" in str(info.value)
    with pytest.raises(ValueError, match="shape"):
        ref.evaluate(np.zeros((2, 2)))
    # A time grid that overshoots the duration by rounding is clipped onto it.
    np.testing.assert_array_equal(ref.evaluate(d * (1.0 + 1e-13))[0], ref.evaluate(d)[0])


# --- sines --------------------------------------------------------------------------------------

def test_heave_sine_amplitude_and_period_measured_from_samples() -> None:
    ref = HeaveSine.about_home(PARAMS, 0.02, 0.8, 4.0, phase=0.3)
    t = np.linspace(0.0, 4.0, 40001)
    pose, _, _ = ref.evaluate(t)
    z = pose[:, 0] - HOME[0]
    assert 0.5 * (z.max() - z.min()) == pytest.approx(0.02, abs=1e-9)
    up = np.flatnonzero((z[:-1] < 0.0) & (z[1:] >= 0.0))
    crossings = t[up] - z[up] * (t[up + 1] - t[up]) / (z[up + 1] - z[up])
    assert len(crossings) == 5
    assert crossings[0] == pytest.approx(0.8 * (1.0 - 0.3 / (2 * math.pi)), abs=1e-9)
    np.testing.assert_allclose(np.diff(crossings), 0.8, atol=1e-9)
    np.testing.assert_array_equal(pose[:, 1:], 0.0)
    assert ref.frequency == pytest.approx(1.25)
    assert ref.evaluate(0.0)[1][0] == pytest.approx(2 * math.pi * 0.02 / 0.8 * math.cos(0.3))


def test_heave_sine_equals_multi_sine_with_still_angles() -> None:
    center = (0.45, 0.05, -0.02)
    heave = HeaveSine(0.01, 0.7, 3.0, center, phase=0.3)
    multi = MultiSine(center, (0.01, 0.0, 0.0), (0.7, 1.0, 1.0), (0.3, 0.0, 0.0), 3.0)
    t = np.linspace(0.0, 3.0, 101)
    for a, b in zip(heave.evaluate(t), multi.evaluate(t), strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-15)
    pose = multi.evaluate(t)[0]
    np.testing.assert_array_equal(pose[:, 1], 0.05)          # amplitude 0: constant
    np.testing.assert_array_equal(pose[:, 2], -0.02)


def test_paper_fig10_periods() -> None:
    periods = paper_fig10_periods()
    assert periods.shape == (10,)
    assert periods[0] == pytest.approx(1.3) and periods[-1] == pytest.approx(0.5)
    np.testing.assert_allclose(np.diff(periods), -0.8 / 9.0, rtol=1e-12)
    np.testing.assert_allclose(1.0 / periods[[0, -1]], [1.0 / 1.3, 2.0])


def test_multi_sine_per_coordinate_amplitudes_and_periods() -> None:
    ref = MultiSine(HOME, (0.02, 0.1, 0.05), (1.0, 2.0, 0.5), (0.0, 0.0, 0.0), 4.0)
    t = np.linspace(0.0, 4.0, 8001)
    dev = ref.evaluate(t)[0] - HOME
    np.testing.assert_allclose(0.5 * (dev.max(axis=0) - dev.min(axis=0)), [0.02, 0.1, 0.05],
                               rtol=1e-6)
    np.testing.assert_allclose(ref.evaluate(0.5)[0] - HOME, [0.0, 0.1, 0.0], atol=1e-15)


# --- point to point -----------------------------------------------------------------------------

def test_point_to_point_reaches_and_holds_each_set_point() -> None:
    ref = REFS["point_to_point"]
    assert isinstance(ref, PointToPoint)
    assert ref.duration == pytest.approx(3 * 0.6 + 0.4 + 0.5 + 0.3)
    np.testing.assert_allclose(ref.switching_times, [0.0, 1.0, 2.1])
    np.testing.assert_array_equal(ref.initial_pose(), HOME)
    for seg, target in zip(ref.segments, ref.set_points, strict=True):
        assert seg.t_reached - seg.t_start == pytest.approx(0.6)
        np.testing.assert_array_equal(seg.target, target)
        hold_t = np.linspace(seg.t_reached, seg.t_end, 50)
        pose, vel, acc = ref.evaluate(hold_t)
        np.testing.assert_array_equal(pose, np.broadcast_to(target, pose.shape))   # exactly
        np.testing.assert_array_equal(vel, 0.0)
        np.testing.assert_array_equal(acc, 0.0)
        np.testing.assert_array_equal(ref.target_at(hold_t[:-1]),
                                      np.broadcast_to(target, (49, 3)))
        # At t_end the next set point is already commanded (the last one holds to the end).
        following = ref.set_points[min(seg.index + 1, len(ref.segments) - 1)]
        np.testing.assert_array_equal(ref.target_at(seg.t_end), following)
        # Minimum-jerk peak velocity 1.875 delta / T at mid-transition.
        mid_vel = ref.evaluate(0.5 * (seg.t_start + seg.t_reached))[1]
        np.testing.assert_allclose(mid_vel, 1.875 * (np.array(seg.target) - seg.origin) / 0.6,
                                   rtol=1e-12, atol=1e-15)
        # The new set point is commanded from the switching time on.
        np.testing.assert_array_equal(ref.target_at(seg.t_start), target)
        assert ref.segment_index(seg.t_start) == seg.index


def test_point_to_point_velocity_and_acceleration_are_continuous() -> None:
    ref = REFS["point_to_point"]
    t = np.linspace(0.0, ref.duration, 20001)
    _, vel, acc = ref.evaluate(t)
    dt = t[1] - t[0]
    # No jumps: successive samples differ by at most max|acc| dt (resp. max|jerk| dt).
    assert np.max(np.abs(np.diff(vel, axis=0))) <= np.max(np.abs(acc)) * dt * 1.01
    jerk_bound = 60.0 * np.max(np.abs(np.diff(ref.set_points, axis=0, prepend=[HOME]))) / 0.6**3
    assert np.max(np.abs(np.diff(acc, axis=0))) <= jerk_bound * dt * 1.01
    for ts in ref.switching_times[1:]:
        before, after = ref.evaluate(np.array([ts - 1e-9, ts + 1e-9]))[1]
        np.testing.assert_allclose(before, after, atol=1e-12)
        np.testing.assert_allclose(before, 0.0, atol=1e-12)


def test_point_to_point_default_start_and_scalar_hold() -> None:
    poses = [HOME + (0.01, 0.0, 0.0), HOME + (0.02, 0.05, 0.0)]
    ref = PointToPoint(poses, hold=1.0, transition=0.5)
    assert ref.duration == pytest.approx(3.0)
    pose, vel, _ = ref.evaluate(np.linspace(0.0, 1.5, 31))    # first segment: a rest
    np.testing.assert_array_equal(pose, np.broadcast_to(poses[0], pose.shape))
    np.testing.assert_array_equal(vel, 0.0)
    np.testing.assert_array_equal(ref.evaluate(3.0)[0], poses[1])
    assert ref.segment_index(np.array([0.0, 1.49, 1.5, 3.0])).tolist() == [0, 0, 1, 1]


# --- random smooth ------------------------------------------------------------------------------

def test_random_smooth_is_determined_by_its_seed() -> None:
    t = np.linspace(0.0, 6.0, 301)
    a = RandomSmooth.about_home(PARAMS, (0.03, 0.1, 0.1), 1.5, 6.0, seed=7).evaluate(t)
    b = REFS["random_smooth"].evaluate(t)
    c = RandomSmooth.about_home(PARAMS, (0.03, 0.1, 0.1), 1.5, 6.0, seed=8).evaluate(t)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert np.max(np.abs(a[0] - c[0]), axis=0).min() > 0.01    # every coordinate differs
    assert REFS["random_smooth"] == RandomSmooth.about_home(PARAMS, (0.03, 0.1, 0.1), 1.5, 6.0,
                                                            seed=7)


def test_random_smooth_starts_at_the_center_at_rest_and_respects_its_amplitude() -> None:
    amplitude = np.array([0.04, 0.12, 0.0])
    for seed in range(5):
        ref = RandomSmooth(HOME, amplitude, 2.0, 30.0, seed=seed)
        pose0, vel0, acc0 = ref.evaluate(0.0)
        np.testing.assert_array_equal(pose0, HOME)
        np.testing.assert_array_equal(vel0, 0.0)
        np.testing.assert_array_equal(acc0, 0.0)
        freq = ref.frequencies
        assert freq.shape == (3, 6) and freq.min() > 0.05 and freq.max() <= 2.0
        dev = ref.evaluate(np.linspace(0.0, 30.0, 60001))[0] - HOME
        peak = np.max(np.abs(dev), axis=0)
        assert np.all(peak[:2] <= amplitude[:2]) and np.all(peak[:2] >= 0.99 * amplitude[:2])
        assert peak[2] == 0.0                                    # amplitude 0: constant


def test_random_smooth_peak_bound_is_the_exact_grid_peak_plus_its_error_bounds() -> None:
    """The compiled peak advances the sines by rotations; at every grid point it must equal the
    sines evaluated exactly (to its rounding allowance), and the bound must hold on a grid 100x
    finer."""
    from prs3_env.references import random_smooth as rs
    for seed, bandwidth, duration in ((0, 1.0, 10.0), (1, 2.0, 3.0), (2, 0.3, 20.0)):
        ref = RandomSmooth(HOME, (1.0, 1.0, 1.0), bandwidth, duration, seed=seed)
        weight = ref._weight  # scaled: the peak is at most 1
        dt = min(0.02 / bandwidth, ref.fade_in / 50.0)
        n = int(np.ceil(duration / dt)) + 1
        dt = duration / (n - 1)
        peak = np.zeros(3)
        rs._largest_deviation(n, dt, ref.fade_in, ref._omega, ref._phase, weight, peak)
        t = np.arange(n) * dt
        tau = np.clip(t / ref.fade_in, 0.0, 1.0)
        envelope = tau**3 * (10.0 + tau * (-15.0 + 6.0 * tau))
        exact = np.abs(envelope[:, None] * np.einsum(
            "jk,tjk->tj", weight, np.sin(t[:, None, None] * ref._omega + ref._phase))).max(axis=0)
        np.testing.assert_allclose(peak, exact, rtol=0.0,
                                   atol=rs.ROUNDING_ALLOWANCE * np.abs(weight).sum(axis=1).min())
        fine = np.abs(ref.evaluate(np.linspace(0.0, duration, 100 * n))[0] - HOME).max(axis=0)
        assert np.all(fine <= 1.0) and np.all(fine >= 0.99), fine


def test_random_smooth_has_no_content_above_its_bandwidth() -> None:
    bandwidth, dt = 1.0, 0.02
    ref = RandomSmooth(HOME, (0.05, 0.15, 0.15), bandwidth, 300.0, seed=11)
    t = np.arange(0.0, 300.0, dt)
    dev = (ref.evaluate(t)[0] - HOME) * np.hanning(len(t))[:, None]
    power = np.abs(np.fft.rfft(dev, axis=0)) ** 2
    freq = np.fft.rfftfreq(len(t), dt)
    above = power[freq > 1.5 * bandwidth].sum(axis=0) / power.sum(axis=0)
    assert np.all(above < 0.01), above


def test_random_smooth_stays_in_the_workspace_at_moderate_amplitude() -> None:
    t = np.arange(0.0, 20.0 + 1e-9, 0.01)
    for seed in range(20):
        ref = RandomSmooth.about_home(PARAMS, (0.05, 0.15, 0.15), 1.0, 20.0, seed=seed)
        samples = sample_reference(PARAMS, ref, t)          # raises if it leaves the workspace
        assert samples.q.min() >= PARAMS.slider_min and samples.q.max() <= PARAMS.slider_max
        assert np.max(np.abs(samples.pose[:, 0] - HOME[0])) <= 0.05


# --- sampled table ------------------------------------------------------------------------------

def test_sampled_table_reproduces_its_samples_and_starts_and_ends_at_rest() -> None:
    table = REFS["sampled_table"]
    assert isinstance(table, SampledTable)
    pose, vel, _ = table.evaluate(table.times)
    assert np.max(np.abs(pose - table.poses)) <= 1e-12
    np.testing.assert_allclose(vel[[0, -1]], 0.0, atol=1e-12)
    assert table.duration == 2.0
    with pytest.raises(ValueError, match="read-only"):
        table.rows[0, 1] = 1.0


def test_sampled_table_csv_round_trip(tmp_path) -> None:
    table = REFS["sampled_table"]
    path = tmp_path / "ref.csv"
    table.to_csv(path)
    assert path.read_text().splitlines()[0] == "t,z,roll,pitch"
    back = SampledTable.from_csv(path)
    np.testing.assert_array_equal(back.rows, table.rows)
    t = np.linspace(0.0, 2.0, 77)
    for a, b in zip(back.evaluate(t), table.evaluate(t), strict=True):
        np.testing.assert_array_equal(a, b)
    # Header with units, comments and blank lines are accepted.
    path.write_text("# my reference\nt [s], z [m], roll [rad], pitch [rad]\n\n"
                    "0, 0.5, 0, 0\n1.0, 0.51, 0.02, -0.01\n")
    np.testing.assert_array_equal(SampledTable.from_csv(path).rows,
                                  [[0.0, 0.5, 0.0, 0.0], [1.0, 0.51, 0.02, -0.01]])


@pytest.mark.parametrize(("rows", "message"), [
    ([[0.0, 0.5, 0, 0], [0.1, 0.5, 0, 0], [0.25, 0.5, 0, 0], [0.2, 0.5, 0, 0]],
     "row 3: time 0.2 is not after the previous 0.25"),
    ([[0.0, 0.5, 0, 0], [0.1, 0.5, 0, 0], [0.2, 0.5, math.nan, 0]], "row 2, roll is nan"),
    ([[0.0, 0.5, 0, 0], [math.inf, 0.5, 0, 0]], "row 1, time is inf"),
    ([[0.1, 0.5, 0, 0], [0.2, 0.5, 0, 0]], "row 0: time 0.1 s must be 0"),
    ([[0.0, 0.5, 0, 0]], "has 1 row"),
    ([[0.0, 0.5, 0], [1.0, 0.5, 0]], r"shape \(M, 4\)"),
])
def test_sampled_table_rejects_bad_rows(rows, message) -> None:
    with pytest.raises(ValueError, match=message):
        SampledTable(np.array(rows, dtype=float))


def test_sampled_table_csv_errors_name_the_line(tmp_path) -> None:
    path = tmp_path / "bad.csv"
    path.write_text("t,z,roll,pitch\n0,0.5,0,0\n0.1,0.5,nan,0\n")
    with pytest.raises(ValueError, match=r"bad.csv, line 3: SampledTable: row 1, roll is nan"):
        SampledTable.from_csv(path)
    path.write_text("t,z,roll,pitch\n0,0.5,0,0\n0.1,0.5,x,0\n")
    with pytest.raises(ValueError, match="line 3: not a number"):
        SampledTable.from_csv(path)
    path.write_text("t,pitch,roll,z\n0,0.5,0,0\n0.1,0.5,0,0\n")
    with pytest.raises(ValueError, match="column 1 of the header is 'pitch'"):
        SampledTable.from_csv(path)
    path.write_text("0,0.5,0\n")
    with pytest.raises(ValueError, match="line 1: expected 4"):
        SampledTable.from_csv(path)


# --- construction checks ------------------------------------------------------------------------

@pytest.mark.parametrize(("build", "message"), [
    (lambda: HeaveSine(0.01, 0.0, 1.0, HOME), "HeaveSine.period must be positive"),
    (lambda: HeaveSine(-0.01, 1.0, 1.0, HOME), "HeaveSine.amplitude must not be negative"),
    (lambda: HeaveSine(0.01, 1.0, math.inf, HOME), "HeaveSine.duration must be finite"),
    (lambda: HeaveSine(0.01, 1.0, 1.0, (0.5, 0.0)), "HeaveSine.center must have three"),
    (lambda: MultiSine(HOME, (0.01, -0.1, 0), (1, 1, 1), (0, 0, 0), 1.0),
     "MultiSine.amplitude: roll must not be negative"),
    (lambda: MultiSine(HOME, (0.01, 0.1, 0), (1, 1, 0), (0, 0, 0), 1.0),
     "MultiSine.period: pitch must be positive"),
    (lambda: PointToPoint([HOME, HOME], hold=(1.0,), transition=1.0), "PointToPoint.hold has 1"),
    (lambda: PointToPoint([HOME], hold=-1.0, transition=1.0), "PointToPoint.hold must not be"),
    (lambda: PointToPoint([HOME], hold=1.0, transition=-0.1),
     "PointToPoint.transition must not be negative"),
    (lambda: PointToPoint([HOME, (0.5, math.nan, 0)], hold=1.0, transition=1.0),
     r"PointToPoint.poses\[1\]: roll must be finite"),
    (lambda: RandomSmooth(HOME, (0.01, 0.1, 0.1), 0.05, 10.0, seed=0),
     "RandomSmooth.bandwidth must exceed 0.05"),
    (lambda: RandomSmooth(HOME, (0.01, 0.1, 0.1), 1.0, 10.0, seed=-1), "RandomSmooth.seed"),
    (lambda: RandomSmooth(HOME, (0.01, 0.1, 0.1), 1.0, 10.0, seed=0, n_components=0),
     "RandomSmooth.n_components"),
    (lambda: RandomSmooth(HOME, (0.01, 0.1, 0.1), 1.0, 0.2, seed=0), "RandomSmooth.fade_in"),
])
def test_invalid_fields_are_named(build, message) -> None:
    with pytest.raises(ValueError, match=message):
        build()


def test_references_are_frozen_values() -> None:
    ref = HeaveSine(0.01, 1.0, 2.0, [0.5, 0, 0])
    assert ref.center == (0.5, 0.0, 0.0) and isinstance(ref.center, tuple)
    assert ref == HeaveSine(0.01, 1.0, 2.0, (0.5, 0.0, 0.0)) and hash(ref) == hash(
        HeaveSine(0.01, 1.0, 2.0, (0.5, 0.0, 0.0)))
    with pytest.raises(dataclasses.FrozenInstanceError):
        ref.amplitude = 0.02  # type: ignore[misc]
    longer = dataclasses.replace(REFS["random_smooth"], duration=8.0)
    assert longer.duration == 8.0 and longer.seed == 7


# --- sampling in joint space --------------------------------------------------------------------

def test_sample_reference_maps_to_the_sliders() -> None:
    ref = REFS["multi_sine"]
    t = np.linspace(0.0, ref.duration, 1001)
    s = sample_reference(PARAMS, ref, t)
    assert len(s) == 1001 and s.q.shape == s.qd.shape == s.qdd.shape == (1001, 3)
    np.testing.assert_array_equal(s.t, t)
    for k in range(0, 1001, 100):
        np.testing.assert_allclose(s.q[k], kin.inverse(PARAMS, s.pose[k]), rtol=0, atol=1e-14)
    jac = kin.jacobian(PARAMS, s.pose)
    np.testing.assert_allclose(s.qd, np.einsum("nij,nj->ni", jac, s.pose_d), rtol=0, atol=1e-13)
    # qdd is the time derivative of qd along the reference.
    h = 1e-5
    tm = t[1:-1]
    plus, minus = (sample_reference(PARAMS, ref, tm + d) for d in (h, -h))
    np.testing.assert_allclose((plus.qd - minus.qd) / (2 * h), s.qdd[1:-1], rtol=0,
                               atol=1e-6 * np.max(np.abs(s.qdd)))
    np.testing.assert_allclose((plus.q - minus.q) / (2 * h), s.qd[1:-1], rtol=0,
                               atol=1e-7 * np.max(np.abs(s.qd)))
    assert not s.q.flags.writeable


def test_heave_sine_beyond_the_stroke_is_rejected_at_the_right_time() -> None:
    ref = HeaveSine.about_home(PARAMS, 0.2, 1.0, 2.0)
    t = np.arange(0.0, 2.0 + 1e-9, 0.001)
    # Pure heave moves every slider alike: slider_max is passed when 0.2 sin(2 pi t) > 0.125.
    t_first = t[np.argmax(0.2 * np.sin(2 * np.pi * t) > 0.5 * PARAMS.stroke)]
    assert t_first == pytest.approx(math.asin(0.625) / (2 * math.pi), abs=1e-3)
    with pytest.raises(ValueError) as info:
        sample_reference(PARAMS, ref, t)
    msg = str(info.value)
    assert f"at t = {t_first:.3f} s" in msg and "slider 0" in msg and "above its stroke" in msg
    assert "[0.05, 0.3] m" in msg and "(pose: heave" in msg
    below = HeaveSine.about_home(PARAMS, 0.2, 1.0, 2.0, phase=math.pi)
    with pytest.raises(ValueError, match=f"at t = {t_first:.3f} s: slider 0 .* below"):
        sample_reference(PARAMS, below, t)


def _first_outside(params: RobotParams, ref: Reference, t: np.ndarray) -> tuple[float, str]:
    """Reference answer, slowly: the first sample that workspace_check rejects."""
    for tk in t:
        status = kin.workspace_check(params, ref.evaluate(tk)[0])
        if not status.inside:
            return float(tk), status.violations[0]
    raise AssertionError("the reference stays inside the workspace")


@pytest.mark.parametrize(("changes", "amplitude", "limit", "leg"), [
    ({}, (0.0, 0.6, 0.0), "spherical_joint_max_angle", "spherical joint 2"),
    ({"rod_elevation_min": 1.18, "spherical_joint_max_angle": 1.4}, (0.0, 0.6, 0.0),
     "rod_elevation_min", "rod 2"),
    ({"rod_elevation_max": 1.26, "spherical_joint_max_angle": 1.4}, (0.0, 0.0, 0.4),
     "rod_elevation_max", "rod 2"),
])
def test_tilts_past_the_joint_limits_are_rejected(changes, amplitude, limit, leg) -> None:
    params = PARAMS.replace(**changes)
    ref = MultiSine.about_home(params, amplitude, (4.0, 4.0, 4.0), (0.0, 0.0, 0.0), 4.0)
    t = np.arange(0.0, 4.0 + 1e-9, 0.005)
    t_first, reason = _first_outside(params, ref, t)
    assert 0.2 < t_first < 1.0
    with pytest.raises(ValueError) as info:
        sample_reference(params, ref, t)
    msg = str(info.value)
    assert f"at t = {t_first:.3f} s: {leg}" in msg and limit in msg
    assert reason.split()[:2] == leg.split()[:2] or reason.startswith(leg)


def test_unreachable_pose_is_rejected() -> None:
    short = PARAMS.replace(rod_length=0.12, rod_com_distance=0.06, rod_elevation_min=0.2,
                           spherical_joint_max_angle=1.5)
    pose = (short.home_pose[0], 0.6, 0.0)
    with pytest.raises(kin.KinematicsError, match="out of reach"):
        kin.inverse(short, pose)
    ref = PointToPoint([pose], hold=1.0, transition=1.0, start=short.home_pose)
    t = np.linspace(0.0, 2.0, 201)
    with pytest.raises(ValueError, match=r"rod 2 cannot reach its sphere") as info:
        sample_reference(short, ref, t[::50])       # 0, 0.5, 1.0, ...: jumps past psi = 0
    # Mid-transition (t = 0.5 s, roll 0.3 rad) is inside; the set point itself is out of reach.
    assert kin.workspace_check(short, ref.evaluate(0.5)[0]).inside
    assert "at t = 1.000 s" in str(info.value) and "roll 0.6000 rad" in str(info.value)


def test_validation_agrees_with_workspace_check() -> None:
    rng = np.random.default_rng(2012)
    poses = np.column_stack([HOME[0] + rng.uniform(-0.15, 0.15, 300),
                             rng.uniform(-0.6, 0.6, 300), rng.uniform(-0.6, 0.6, 300)])
    inside = 0
    for pose in poses:
        status = kin.workspace_check(PARAMS, pose)
        ref = MultiSine(pose, (0, 0, 0), (1, 1, 1), (0, 0, 0), 1.0)
        try:
            sample_reference(PARAMS, ref, [0.0])
            accepted = True
        except ValueError as exc:
            accepted = False
            kind = status.violations[0].split()[0]           # slider / rod / spherical / near
            assert f"t = 0.000 s: {kind}" in str(exc)
        assert accepted == status.inside
        inside += accepted
    assert 30 < inside < 270                                 # both outcomes were exercised


@dataclasses.dataclass(frozen=True)
class _Broken(Reference):
    """A reference whose roll rate becomes NaN at t >= 0.5 s and pitch NaN at t >= 0.7 s."""

    duration: float = 1.0

    def evaluate(self, t):
        ts, scalar = self._times(t)
        pose = np.tile(HOME, (len(ts), 1))
        vel = np.zeros_like(pose)
        vel[ts >= 0.5, 1] = np.nan
        pose[ts >= 0.7, 2] = np.inf
        return self._shaped(scalar, pose, vel, np.zeros_like(pose))


def test_non_finite_reference_values_name_the_time_and_coordinate() -> None:
    with pytest.raises(ValueError, match=r"not finite at t = 0\.500 s: roll rate is nan"):
        sample_reference(PARAMS, _Broken(), np.linspace(0.0, 1.0, 11))
    with pytest.raises(ValueError, match=r"not finite at t = 0\.800 s: pitch is inf"):
        sample_reference(PARAMS, _Broken(), [0.8, 0.9])
    with pytest.raises(ValueError, match="shape"):
        sample_reference(PARAMS, _Broken(), np.zeros((2, 2)))


def test_point_to_point_with_zero_transition_is_a_sequence_of_steps() -> None:
    a, b = np.array(HOME), np.array(HOME) + np.array([0.02, 0.05, -0.05])
    ref = PointToPoint([tuple(a), tuple(b)], hold=1.0, transition=0.0)
    assert ref.duration == pytest.approx(2.0)
    t = np.array([0.0, 0.999, 1.0, 1.5, 2.0])
    pose, vel, acc = ref.evaluate(t)
    assert pose == pytest.approx(np.array([a, a, b, b, b]), abs=0.0)
    assert np.all(vel == 0.0) and np.all(acc == 0.0)


def test_the_lazy_sampler_gives_the_eager_samples_block_by_block() -> None:
    """A reference sampled in blocks as an episode reaches them is the reference sampled at
    once, and refuses a trajectory that leaves the workspace at the same time with the same
    message, when it reaches that block (not before)."""
    from prs3_env.references import ReferenceSampler

    ref = RandomSmooth.about_home(PARAMS, (0.04, 0.12, 0.12), 1.0, 10.0, seed=4)
    eager = sample_reference(PARAMS, ref, np.arange(1001) * 0.01)
    lazy = ReferenceSampler(PARAMS, ref, 0.01)
    lazy.ensure(1)
    assert lazy.ready == ReferenceSampler.FIRST_BLOCK
    lazy.ensure(300)
    assert lazy.ready == 16 + 32 + 64 + 128 + 256
    samples = lazy.samples()
    for name in ("t", "pose", "pose_d", "pose_dd", "q", "qd", "qdd"):
        np.testing.assert_array_equal(getattr(samples, name), getattr(eager, name), name)
    assert samples.q.flags.writeable is False
    too_high = HeaveSine(amplitude=0.1, period=4.0, duration=6.0,
                         center=(PARAMS.home_pose[0] + 0.05, 0.0, 0.0))
    with pytest.raises(ValueError) as eager_error:
        sample_reference(PARAMS, too_high, np.arange(601) * 0.01)
    sampler = ReferenceSampler(PARAMS, too_high, 0.01)
    sampler.ensure(16)  # the first 0.16 s are inside
    with pytest.raises(ValueError) as lazy_error:
        sampler.ensure(601)
    assert str(lazy_error.value) == str(eager_error.value)
    assert "leaves the workspace at t =" in str(lazy_error.value)
