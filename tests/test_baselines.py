"""The nine controllers of the paper drive the virtual robot as control theory says they should."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from helpers import dead_zone

import baselines
import prs3_env  # noqa: F401
from prs3_env.policy import Policy
from prs3_env.references import MultiSine
from prs3_env.robot.params import RobotParams
from prs3_env.sim.plant import PlantPerturbation

ROBOT = RobotParams.default()
# a Fig. 7-like combined motion: heave 30 mm, roll and pitch 0.1 rad, periods 1.5-2 s
FIG7 = MultiSine.about_home(ROBOT, amplitude=(0.03, 0.1, 0.1), period=(2.0, 1.5, 1.7),
                            phase=(0.0, 0.5, 1.0), duration=5.0)


def run(name: str, env_id: str, steps: int, seed: int = 0, **kwargs):
    env = gym.make(env_id, **kwargs)
    ctl = baselines.make(name, env=env)
    obs, info = env.reset(seed=seed)
    ctl.reset()
    errors = []
    for _ in range(steps):
        action, _ = ctl.predict(obs)
        assert action.dtype == np.float32 and np.all(np.abs(action) <= ROBOT.dac_range)
        obs, _, terminated, truncated, info = env.step(action)
        assert not terminated, f"{name}: {info['failure']}"
        errors.append(info["q_measured"] - info["q_ref"])  # what the controller regulates
        if truncated:
            break
    env.close()
    return np.array(errors)


@pytest.mark.parametrize("name", baselines.TRACKING)
def test_tracking_controllers_reach_the_papers_millimetre(name):
    """The paper's Table 6: 0.75-0.99 mm RMS for Paden-Panja, 2.3-3.4 mm for its inverse
    dynamics. With the tuned gains (robust to 0-9 ms of delay, so softer than the kit's
    hand-picked ones) every tracking law is within 1.2 mm on the Fig. 7-like motion.

    This bound is the closed loop's millimetre, not a check of the law's terms: on this robot
    the Coriolis term moves Paden-Panja's RMS error by about 0.001 mm (measured on this motion:
    0.815 / 0.657 / 1.064 mm with it, 0.813 / 0.658 / 1.063 mm without), so no closed-loop
    bound can see it dropped. ``tests/test_laws.py`` does: every term of every law against its
    formula at 1e-5 V, each term visible at 20 times that at some state (dropping C(q, qd) qd_d
    from Paden-Panja fails there by 1.2 mV)."""
    e = run(name, "PRS3-Track-v0", 500, reference=FIG7)[100:]
    rms = np.sqrt(np.mean(e**2, axis=0))
    assert np.all(rms < 1.2e-3), f"{name}: RMS {rms * 1e3} mm"


@pytest.mark.parametrize("name", baselines.POINT_TO_POINT)
def test_point_to_point_controllers_settle_on_set_points(name):
    e = run(name, "PRS3-PointToPoint-v0", 390, seed=1)
    # 1.9 s after the first step, within the dry friction's dead zone (about 0.9 mm here)
    ctl = baselines.make(name, params=ROBOT)
    kp = ctl.gains["kp"] * (ctl.model.mass_matrix(np.full(3, ROBOT.home_slider_position))
                            .diagonal().min() if name.startswith("inverse") else 1.0)
    bound = dead_zone(RobotParams.default_as_built(), kp)
    assert np.all(np.abs(e[-1]) < bound), f"{name}: {e[-1] * 1e3} mm, bound {bound * 1e3} mm"
    assert np.max(np.abs(e[-1])) > 2 * ROBOT.encoder_resolution  # friction does leave some


def test_integral_action_removes_the_friction_dead_zone_under_mismatch():
    """Heavier, stickier plant than the model: PD+G and ID stall, PID and ID+I do not (the
    error the encoders see, on set points commanded as steps)."""
    mismatch = PlantPerturbation(mass_scale=1.3, friction_scale=1.5)
    final = {}
    for name in ("pd_g", "pid", "inverse_dynamics_ptp", "inverse_dynamics_integral"):
        env = gym.make("PRS3-PointToPoint-v0", set_point_transition=0.0)
        ctl = baselines.make(name, env=env)
        obs, _ = env.reset(seed=1, options={"perturbation": mismatch})
        for _ in range(390):
            obs, _, terminated, _, info = env.step(ctl.predict(obs)[0])
            assert not terminated
        final[name] = np.max(np.abs(info["q_measured"] - info["q_ref"]))
        env.close()
    assert final["pd_g"] > 0.3e-3 and final["inverse_dynamics_ptp"] > 0.3e-3
    assert final["pid"] < 0.25 * final["pd_g"]
    assert final["inverse_dynamics_integral"] < 0.25 * final["inverse_dynamics_ptp"]


def test_policy_interface_batches_nan_and_names():
    env = gym.make("PRS3-Track-v0")
    obs, _ = env.reset(seed=0)
    ctl = baselines.make("paden_panja", env=env)
    assert isinstance(ctl, Policy) and ctl.obs_layout == env.unwrapped.obs_layout
    single, state = ctl.predict(obs)
    batch, _ = ctl.predict(np.stack([obs, obs]), episode_start=np.array([True, False]))
    assert single.shape == (3,) and batch.shape == (2, 3) and state is None
    assert np.allclose(batch[0], single) and np.allclose(batch[1], single)
    bad = obs.copy()
    bad[env.unwrapped.obs_layout.slice("qd")][1] = np.nan
    with pytest.raises(ValueError, match="'qd'"):
        ctl.predict(bad)
    with pytest.raises(KeyError, match="pd_g"):
        baselines.make("lqr", env=env)
    with pytest.raises(ValueError, match="unknown gains"):
        baselines.make("pid", env=env, gains={"kq": 1.0})
    other = gym.make("PRS3-Track-v0", robot=ROBOT.replace(platform_mass=6.0))
    with pytest.raises(ValueError, match="prs3 identify"):
        baselines.make("paden_panja", env=other)
    assert baselines.make("paden_panja", env=other, model="truth").model.source == "robot file"
    assert len(baselines.NAMES) == 9
