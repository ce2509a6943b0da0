"""The observation pipeline shared by the environments and the hardware bridge."""

from __future__ import annotations

import math

import numpy as np
import pytest

from prs3_env.observation import ObservationBuilder, ObsLayout, VelocityEstimator
from prs3_env.robot import kinematics, sensors


def test_layout_is_contiguous_and_round_trips(robot):
    lay = ObsLayout(robot)
    assert lay.size == 57
    starts = [f.start for f in lay.fields]
    sizes = [f.size for f in lay.fields]
    assert starts == list(np.cumsum([0] + sizes[:-1]))
    rng = np.random.default_rng(0)
    values = {f.name: rng.normal(size=f.size) for f in lay.fields}
    obs = lay.encode(values)
    decoded = lay.decode(obs)
    for name, v in values.items():
        assert decoded[name] == pytest.approx(v, rel=1e-6, abs=1e-6 * lay.field(name).scale.max())
    with pytest.raises(KeyError, match="no observation field 'qq'"):
        lay.get(obs, "qq")
    assert "| 45-47 | `q_error` | m |" in lay.table()


def test_velocity_estimator_follows_a_ramp_and_filters_quantisation(robot):
    dt = robot.control_period
    est = VelocityEstimator(dt)  # 20 Hz
    speed = 0.0123  # m/s
    t = np.arange(400) * dt
    wobble = 2e-6 * np.random.default_rng(4).normal(size=(400, 1))  # sub-count jitter
    q_true = 0.1 + speed * t[:, None] + wobble + np.zeros((1, 3))
    q_meas = sensors.encoder_reading(robot, q_true, np.full(3, 0.1))
    est.reset(q_meas[0])
    v = np.array([est.update(q) for q in q_meas[1:]])
    # after the transient (a = 0.285: gone within a few periods) the mean is the true speed and
    # white position noise (quantisation + jitter) reaches the estimate with
    # (1 - a) / sqrt(1 + a) = 63 % of the RMS it has in plain differences
    settled = v[50:]
    assert np.mean(settled) == pytest.approx(speed, rel=2e-3)
    raw = np.diff(q_meas[49:, 0]) / dt
    a = est.alpha
    assert a == pytest.approx(math.exp(-2 * math.pi * 20.0 * dt))
    ratio = np.std(settled[:, 0]) / np.std(raw)
    assert ratio == pytest.approx((1 - a) / math.sqrt(1 + a), abs=0.05)
    with pytest.raises(ValueError):
        VelocityEstimator(0.0)


def test_builder_gives_encoder_positions_kinematics_and_errors(robot):
    builder = ObservationBuilder(robot)
    lay = builder.layout
    home = np.array(robot.home_pose)
    poses = home + np.array([[0.0, 0.0, 0.0], [0.01, 0.05, -0.02], [0.02, 0.1, -0.04]])
    q_ref = kinematics.inverse(robot, poses)
    zeros = np.zeros_like(q_ref)
    builder.set_reference(q_ref, zeros, zeros, poses)
    offset = q_ref[0]
    q_meas = sensors.encoder_reading(robot, q_ref[0], offset)
    builder.reset(q_meas, home)
    obs0 = builder.observe(q_meas, 0, np.zeros(3), first=True)
    assert obs0.dtype == np.float32 and obs0.shape == (lay.size,)
    q_true = kinematics.inverse(robot, home + [0.005, 0.02, 0.01])
    q_meas = sensors.encoder_reading(robot, q_true, offset)
    obs = builder.observe(q_meas, 1, np.array([0.1, -0.2, 0.3]))
    d = lay.decode(obs)
    assert d["q"] == pytest.approx(q_meas, abs=1e-9)
    assert d["pose"] == pytest.approx(kinematics.forward(robot, q_meas), abs=1e-7)
    assert d["q_error"] == pytest.approx(q_meas - q_ref[1], abs=1e-8)
    assert d["pose_error"] == pytest.approx(d["pose"] - poses[1], abs=1e-7)
    q_meas0 = sensors.encoder_reading(robot, q_ref[0], offset)
    assert d["qd"] == pytest.approx((1 - builder.velocity.alpha) * (q_meas - q_meas0)
                                    / robot.control_period, rel=1e-5)
    # preview rows 1, 2, 5, 10 ahead of row 1, clamped to the last row (2)
    assert d["q_ref_preview"] == pytest.approx(np.concatenate([q_ref[2]] * 4), abs=1e-8)
    assert d["last_action"] == pytest.approx([0.1, -0.2, 0.3], abs=1e-6)


def test_the_tracking_solver_follows_a_trajectory_like_the_cold_solve(robot):
    """The compiled warm-started forward kinematics (what every observation runs) gives the
    cold Newton solve's poses along a fast trajectory, and its errors."""
    t = np.arange(1500) * robot.control_period
    poses = np.array(robot.home_pose) + np.array([0.04, 0.12, 0.12]) * np.sin(
        2 * np.pi * np.array([0.7, 1.9, 1.3]) * t[:, None])
    qs = kinematics.inverse(robot, poses)
    solver = kinematics.ForwardSolver(robot)
    solver.reset(poses[0])
    tracked = np.array([solver.solve(q) for q in qs])
    assert np.max(np.abs(tracked - poses)) < 1e-12
    assert np.max(np.abs(tracked - kinematics.forward(robot, qs))) < 1e-12
    assert solver.iterations <= 3
    before = solver.rod_elevation
    with pytest.raises(kinematics.KinematicsError, match="did not converge in 30 iterations"):
        solver.solve(np.array([0.9, 0.1, 0.1]))
    np.testing.assert_array_equal(solver.rod_elevation, before)  # a failure moves nothing
    with pytest.raises(kinematics.KinematicsError, match="three finite values"):
        solver.solve(np.array([0.2, np.nan, 0.2]))
