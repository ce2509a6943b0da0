"""Reference runs of the plant and of the environments (recorded by
``tests/data/make_period_reference.py``, replayed by ``tests/test_period_kernel.py`` and
``tests/test_vector_env.py``).

The plant's control period and the environments' step pipeline were rewritten for speed
(compiled period kernels, batched pipelines, the vector environment); these runs, recorded with
the code before the rewrite, pin what the rewritten code must reproduce.
"""

from __future__ import annotations

import numpy as np

STEPS = 420
ENV_STEPS = 260


def plant_volts(hold: np.ndarray, steps: int, seed: int) -> np.ndarray:
    """Volts that visit every regime of the drives: the gravity hold with small noise (stiction
    and slow motion), fast sweeps at several volts (bus-voltage headroom), a saturating push
    into an end stop held long enough to fold the amplifiers back (I^2 t), and random steps."""
    rng = np.random.default_rng(seed)
    t = np.arange(steps) * 0.01
    volts = hold + rng.uniform(-0.05, 0.05, (steps, 3))
    sweep = slice(40, 120)
    volts[sweep] += 3.0 * np.sin(2 * np.pi * 2.0 * t[sweep, None] + np.array([0.0, 2.0, 4.0]))
    volts[120:380] = hold + np.array([12.0, 11.0, 10.5])       # into the upper end stops
    volts[380:] = hold + rng.uniform(-2.0, 2.0, (steps - 380, 3))
    return volts


def record_plant(params, options, delay: float, perturbation, seed: int) -> dict:
    from prs3_env.sim.plant import Plant

    plant = Plant(params, options)
    if perturbation is not None:
        plant.perturb(perturbation)
    plant.reset()
    volts = plant_volts(plant.gravity_voltage(), STEPS, seed)
    rows: dict[str, list] = {k: [] for k in ("q", "qd", "psi", "pose", "mean_current", "current",
                                             "gap", "i2t", "qpos", "qvel")}
    previous = np.zeros(3)
    for v in volts:
        gap = plant.step(v, previous, delay)
        previous = v
        rows["q"].append(plant.q)
        rows["qd"].append(plant.qd)
        rows["psi"].append(plant.rod_elevation)
        rows["pose"].append(plant.pose())
        rows["mean_current"].append(plant.mean_current)
        rows["current"].append(plant.current)
        rows["gap"].append(gap)
        rows["i2t"].append(np.array(plant.drive.i2t))
        rows["qpos"].append(plant.data.qpos.copy())
        rows["qvel"].append(plant.data.qvel.copy())
    out = {k: np.array(v) for k, v in rows.items()}
    out["volts"] = volts
    return out


def env_actions(hold: np.ndarray, steps: int, seed: int, normalized: bool = False) -> np.ndarray:
    """Gravity hold, small noise and a sinusoid, with a stretch of +-6 V pushes that ends an
    episode at an end stop (so that the recording crosses a reset); on the normalised action
    scale (1.5 V per unit about the hold), the same in its units."""
    rng = np.random.default_rng(seed)
    t = np.arange(steps) * 0.01
    if normalized:
        a = rng.uniform(-0.15, 0.15, (steps, 3)) + 0.2 * np.sin(2 * np.pi * t)[:, None]
        a[150:200] = np.array([1.0, -1.0, 1.0])
        return a.astype(np.float32)
    a = hold + rng.uniform(-0.2, 0.2, (steps, 3)) + 0.3 * np.sin(2 * np.pi * t)[:, None]
    a[150:200] = hold + np.array([6.0, -6.0, 6.0])
    return a.astype(np.float32)


def record_env(env_id: str, kwargs: dict, seed: int) -> dict:
    import gymnasium as gym

    import prs3_env  # noqa: F401  (registers the environments)

    env = gym.make(env_id, **kwargs)
    obs, _ = env.reset(seed=seed)
    hold = env.unwrapped.plant.gravity_voltage()
    actions = env_actions(hold, ENV_STEPS, seed, "Normalized" in env_id)
    rows: dict[str, list] = {k: [] for k in ("obs", "reward", "terminated", "truncated", "q",
                                             "current", "gap", "reset_obs", "q_measured",
                                             "voltage_desired")}
    rows["reset_obs"].append(obs)
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(a)
        rows["obs"].append(obs)
        rows["reward"].append(reward)
        rows["terminated"].append(terminated)
        rows["truncated"].append(truncated)
        rows["q"].append(info["q"])
        rows["current"].append(info["current"])
        rows["gap"].append(info["constraint_violation"])
        rows["q_measured"].append(info["q_measured"])
        rows["voltage_desired"].append(info["voltage_desired"])
        if terminated or truncated:
            obs, _ = env.reset()
            rows["reset_obs"].append(obs)
    out = {k: np.array(v) for k, v in rows.items()}
    out["actions"] = actions
    return out


#: The recordings' observation layout and normalised span: schema 1's (every field linear, the
#: errors at 1 cm, the last action at 10 V) and 1.5 V per unit of normalised action.
RECORDED_WITH = {"obs_scaling": "legacy", "action_span": 1.5}
PLANT_CASES = ("as_built_5ms", "as_built_4ms", "drawing_coulomb_perturbed")
ENV_CASES = {
    "track_5ms": ("PRS3-Track-v0", {}),
    "track_4ms_latency": ("PRS3-Track-v0", {"compute_delay": 0.004, "action_latency": 1,
                                            "sensor_noise": 0.5}),
    "point_to_point_randomized": ("PRS3-PointToPoint-v0",
                                  {"randomization": {"mass": 0.2, "friction": 0.3,
                                                     "gain": 0.1}}),
    "track_normalized_reset_noise": ("PRS3-TrackNormalized-v0",
                                     {"reset_noise_scale": (0.002, 0.01)}),
    "point_to_point_steps_normalized": ("PRS3-PointToPointNormalized-v0",
                                        {"set_point_transition": 0.0, "compute_delay": 0.0}),
}


def plant_case(name: str) -> dict:
    from prs3_env.robot.params import RobotParams
    from prs3_env.sim.mjcf import SimOptions
    from prs3_env.sim.plant import PlantPerturbation

    built = RobotParams.default_as_built()
    if name == "as_built_5ms":
        return record_plant(built, None, 0.005, None, 1)
    if name == "as_built_4ms":
        return record_plant(built, None, 0.004, None, 2)
    return record_plant(RobotParams.default(), SimOptions(friction="coulomb"), 0.0,
                        PlantPerturbation(1.1, 0.8, 0.9), 3)




def env_case(name: str) -> dict:
    """The environment case ``name`` of :data:`ENV_CASES`, run with the observation and the
    normalised action of the recordings (:data:`RECORDED_WITH`)."""
    env_id, kwargs = ENV_CASES[name]
    return record_env(env_id, {**RECORDED_WITH, **kwargs}, 10 + list(ENV_CASES).index(name))
