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


def _one_observation(robot, layout, last_action):
    """An observation 5 mm, 20 mrad and 10 mrad off a reference at home, and its errors [SI]."""
    builder = ObservationBuilder(robot, layout)
    home = np.array(robot.home_pose)
    q_ref = kinematics.inverse(robot, np.stack([home, home]))
    zeros = np.zeros_like(q_ref)
    builder.set_reference(q_ref, zeros, zeros, np.stack([home, home]))
    offset = q_ref[0]
    builder.reset(sensors.encoder_reading(robot, q_ref[0], offset), home)
    builder.observe(sensors.encoder_reading(robot, q_ref[0], offset), 0, np.zeros(3), first=True)
    q_meas = sensors.encoder_reading(robot, kinematics.inverse(robot, home + [0.005, 0.02, 0.01]),
                                     offset)
    obs = builder.observe(q_meas, 1, last_action)
    return obs, q_meas - q_ref[1], builder


def test_error_fields_are_stored_compressed_by_the_compiled_observation(robot):
    """The compiled observation stores the errors as asinh(e / scale) (1 mm, 10 mm/s, (1 mm,
    5 mrad, 5 mrad)) and the last action over the span; get() inverts it exactly."""
    lay = ObsLayout(robot, action_span=0.25)
    volts = np.array([0.1, -0.2, 0.3])
    obs, q_error, builder = _one_observation(robot, lay, volts)
    stored = obs[lay.slice("q_error")]
    # 5 mm of heave off: 2-8 mm per slider, stored as 1-3 (linear at 1 mm: 2-8)
    assert stored == pytest.approx(np.arcsinh(q_error / 1e-3), rel=1e-6)
    assert np.all(np.abs(stored) > 1.0) and np.all(np.abs(stored) < 3.5)
    assert lay.get(obs, "q_error") == pytest.approx(q_error, abs=1e-9)
    assert obs[lay.slice("last_action")] == pytest.approx(volts / 0.25, rel=1e-6)
    pose_error = lay.get(obs, "pose_error")
    assert obs[lay.slice("pose_error")] == pytest.approx(
        np.arcsinh(pose_error / np.array([1e-3, 5e-3, 5e-3])), rel=1e-6)
    assert lay.field("q_error").compression == "asinh" and lay.field("q").compression == "linear"
    assert "| 45-47 | `q_error` | m | asinh((x - offset) / 0.001) |" in lay.table()
    # the legacy scaling: every field linear, the errors at 1 cm, the last action at 10 V
    old = ObsLayout(robot, scaling="legacy")
    obs_old, q_error_old, _ = _one_observation(robot, old, volts)
    assert q_error_old == pytest.approx(q_error)
    assert obs_old[old.slice("q_error")] == pytest.approx(q_error / 0.01, rel=1e-6)
    assert obs_old[old.slice("last_action")] == pytest.approx(volts / 10.0, rel=1e-6)


def test_layouts_round_trip_and_schema_1_files_read_as_legacy(robot):
    lay = ObsLayout(robot, (1, 3), action_span=0.3)
    data = lay.to_dict()
    assert data["schema"] == "prs3-obs-layout/2"
    assert ObsLayout.from_dict(robot, data) == lay
    assert ObsLayout.from_dict(robot, data).field("last_action").scale.tolist() == [0.3] * 3
    changed = {**data, "fields": [dict(f) for f in data["fields"]]}
    changed["fields"][9]["compression"] = "linear"
    with pytest.raises(ValueError, match="field 'q_error' differs"):
        ObsLayout.from_dict(robot, changed)
    # a schema-1 file, as agents trained before the compression store it
    legacy = ObsLayout(robot, (1, 3), scaling="legacy")
    old = {"schema": "prs3-obs-layout/1", "preview": [1, 3],
           "fields": [{k: v for k, v in f.items() if k != "compression"}
                      for f in legacy.to_dict()["fields"]]}
    read = ObsLayout.from_dict(robot, old)
    assert read == legacy and read.scaling == "legacy" and read != ObsLayout(robot, (1, 3))
    assert read.field("q_error").scale.tolist() == [0.01] * 3
    assert read.env_kwargs() == {"preview": (1, 3), "obs_scaling": "legacy"}
    with pytest.raises(ValueError, match="schema 'prs3-obs-layout/0'"):
        ObsLayout.from_dict(robot, {**old, "schema": "prs3-obs-layout/0"})
    with pytest.raises(ValueError, match="scaling"):
        ObsLayout(robot, scaling="log")
    with pytest.raises(ValueError, match="action_span"):
        ObsLayout(robot, action_span=0.0)
