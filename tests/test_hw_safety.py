"""The safety layer decides as specified, cycle by cycle (no hardware needed)."""

from __future__ import annotations

import numpy as np
import pytest

from hw_bridge.motion import MotionConfig, brake_deceleration, model_for
from hw_bridge.safety import SafetyConfig, SafetyLayer, floor_for
from hw_bridge.stopping import stopping_distance
from prs3_env.robot import kinematics
from prs3_env.robot.params import RobotParams

P = RobotParams.default()
HOME = np.array(P.home_pose)
QH = np.full(3, P.home_slider_position)
MODEL = model_for(P)
DECEL = brake_deceleration(MODEL, MotionConfig())
G_VOLTS = MODEL.force_to_volts(MODEL.gravity(QH, HOME))


def layer(q0=QH, **changes) -> SafetyLayer:
    s = SafetyLayer(P, SafetyConfig(**changes), MODEL, DECEL)
    s.start(q0)
    return s


def test_clamp_and_slew_limit():
    s = layer(max_volts=2.0, max_slew=100.0)
    v = s.check(QH, np.zeros(3), HOME, [5.0, -5.0, 0.5]).volts
    assert v == pytest.approx([1.0, -1.0, 0.5])           # 100 V/s x 10 ms = 1 V per period
    v = s.check(QH, np.zeros(3), HOME, [5.0, -5.0, 0.5]).volts
    assert v == pytest.approx([2.0, -2.0, 0.5])           # then the 2 V clamp


def test_soft_limits_count_the_stopping_distance_at_the_present_speed():
    cfg = SafetyConfig()
    # 15 mm below the upper stop: at rest that is far enough, at 0.25 m/s it is not
    q = QH.copy()
    q[1] = P.slider_max - 0.015
    need = stopping_distance(0.25, DECEL[1], P.control_period, cfg.latency)
    assert 0.005 < need < 0.015 and cfg.position_margin + need > 0.015
    assert layer(q).check(q, np.zeros(3), HOME, G_VOLTS).running
    v = layer(q).check(q, np.array([0.0, 0.25, 0.0]), HOME, G_VOLTS)
    assert v.stop == "controlled" and "slider 1" in v.reason and "upper end stop" in v.reason
    # moving away from that stop is fine
    assert layer(q).check(q, np.array([0.0, -0.25, 0.0]), HOME, G_VOLTS).running
    # inside the plain margin even at rest
    q[1] = P.slider_max - 0.005
    assert layer(q).check(q, np.zeros(3), HOME, G_VOLTS).stop == "controlled"
    fast = layer().check(QH, np.array([0.0, 0.35, 0.0]), HOME, G_VOLTS)
    assert fast.stop == "controlled" and "m/s" in fast.reason


def test_stuck_encoder_is_found_from_the_expected_motion_under_a_one_volt_clamp():
    s = layer(max_volts=1.0, max_slew=1e4)
    v = None
    cycles = 0
    while cycles < 50:  # the encoder says the slider never moves
        cycles += 1
        v = s.check(QH, np.zeros(3), HOME, [1.0, G_VOLTS[1], G_VOLTS[2]])
        if not v.running:
            break
    assert v is not None and v.stop == "sensing" and "stuck encoder: slider 0" in v.reason
    # 1 V is 323 N against 31 N of gravity: the slowest credible motion passes 0.5 mm in a
    # few periods (the old check needed 2 V for 50 periods)
    assert cycles <= 6
    # holding against gravity does not move a slider: no false alarm in 10 s
    s = layer(max_volts=1.0)
    for _ in range(1000):
        assert s.check(QH, np.zeros(3), HOME, G_VOLTS).running
    # nor does pushing a slider that rests on its lower stop further down
    rest = np.full(3, P.slider_min + 1e-6)
    s = layer(rest, max_volts=1.0, max_slew=1e4)
    rest_pose = kinematics.forward(P, rest)
    for _ in range(100):
        assert s.check(rest, np.zeros(3), rest_pose, [-1.0, -1.0, -1.0]).running


def test_an_encoder_counting_the_wrong_way_is_inverted():
    s = layer(max_volts=1.0, max_slew=1e4)
    q = QH.copy()
    v = None
    for k in range(30):  # pushed up, the encoder says it goes down (as fast as it should go up)
        q[0] = QH[0] - 0.5 * 3.0 * (k * P.control_period) ** 2
        v = s.check(q, np.zeros(3), HOME, [1.0, G_VOLTS[1], G_VOLTS[2]])
        if not v.running:
            break
    assert v is not None and v.stop == "sensing" and "inverted encoder" in v.reason


def test_encoder_jump_failed_kinematics_and_bad_policy_outputs_stop():
    s = layer()
    jumped = QH + [0.0, 0.02, 0.0]
    v = s.check(jumped, np.zeros(3), HOME, np.zeros(3))
    assert v.stop == "sensing" and "encoder jump: slider 1" in v.reason
    assert s.check(QH, np.zeros(3), HOME, np.zeros(3)) is v       # the verdict stays
    # the last good state moved on by the period, with the model: the start held 0 V, under
    # which the sliders begin to fall (what an open-loop stop from this sample can go by)
    q_pred, qd_pred = s.predictor.period_ahead(QH, np.zeros(3), np.zeros(3),
                                               MODEL.gravity(QH), np.zeros(3), 0.0)
    assert s.q_good is not None and np.allclose(s.q_good, q_pred)
    assert np.all(q_pred < QH) and np.abs(q_pred - QH).max() < 1e-3
    assert np.allclose(s.qd_good, qd_pred) and np.all(qd_pred < 0.0)
    for bad, text in (([np.nan, 0, 0], "non-finite"), ([0.0, 0.0], "shape")):
        v = layer().check(QH, np.zeros(3), HOME, bad)
        assert v.stop == "controlled" and text in v.reason
    v = layer().check(QH, np.zeros(3), None, np.zeros(3))
    assert v.stop == "sensing" and "forward kinematics" in v.reason
    # homed on the lower stops, an encoder cannot read a millimetre below them
    rest = np.full(3, P.slider_min)
    s = SafetyLayer(P, SafetyConfig(), MODEL, DECEL, floor_for(P, SafetyConfig(), True))
    s.start(rest)
    below = rest - [0.0, 0.0, 0.001]
    v = s.check(below, np.zeros(3), kinematics.forward(P, rest), np.zeros(3))
    assert v.stop == "sensing" and "encoder 2 reads" in v.reason and v.suspect == (2,)
    assert "inverted or slipping" in v.reason
    # homed elsewhere, the stops may sit as low as the landing creeps
    assert floor_for(P, SafetyConfig(), False, 0.02) == pytest.approx(P.slider_min - 0.0205)
    with pytest.raises(ValueError, match="max_volts"):
        SafetyConfig(max_volts=-1.0)
    with pytest.raises(ValueError, match="stop kind"):
        layer().stop("sudden", "x")
