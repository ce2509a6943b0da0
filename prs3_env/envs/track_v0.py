"""PRS3-Track-v0: trajectory tracking on the 3-PRS with amplifier voltages every 10 ms."""

from __future__ import annotations

import numpy as np

from prs3_env.envs.base import PRS3BaseEnv
from prs3_env.references import RandomSmooth, Reference
from prs3_env.robot.params import RobotParams

TRAINING_AMPLITUDE = (0.04, 0.12, 0.12)  # m, rad, rad about the home pose
TRAINING_BANDWIDTH = 1.0                  # Hz
TRAINING_DURATION = 10.0                  # s


def random_training_reference(params: RobotParams, rng: np.random.Generator) -> Reference:
    """The default reference of PRS3-Track-v0: band-limited random motion about home."""
    return RandomSmooth(center=params.home_pose, amplitude=TRAINING_AMPLITUDE,
                        bandwidth=TRAINING_BANDWIDTH, duration=TRAINING_DURATION,
                        seed=int(rng.integers(2**31)))


class PRS3TrackEnv(PRS3BaseEnv):
    """Track a heave-roll-pitch reference with the 3-PRS of Vallés et al. (2012).

    ## Description
    The robot's three vertical ball-screw sliders, driven by brushless motors through
    current-mode amplifiers, move a triangular platform in heave, roll and pitch. The agent
    commands the three amplifier voltages every 10 ms (the real robot's control period), through
    the 12-bit DAC; it sees what the real robot's encoders give, plus the reference. The
    simulation is a MuJoCo closed chain (nine loop-closure constraint rows) built from the robot
    file, with the rotor inertia reflected onto the sliders, viscous and Coulomb friction, current
    saturation and end stops.

    ## Action space
    ``Box(-10, 10, (3,), float32)`` by default (``action_scale="volts"``): command voltage [V]
    of the amplifier of slider i.

    | index | action | unit | notes |
    | --- | --- | --- | --- |
    | 0, 1, 2 | amplifier command of slider 0, 1, 2 | V | DAC-quantised (12 bit, 4.88 mV), saturated at the DAC range like the card (+9.995 V / -10 V), held for 10 ms; the amplifier gives gain x V amperes, saturating at its peak current |

    With ``action_scale="normalized"`` (registered as ``PRS3-TrackNormalized-v0``: "Normalized"
    in an id names the action interface alone) the action
    is ``Box(-1, 1, (3,), float32)``: ``volts = G(q, pose) / force_per_volt + action_span x a``,
    the deviation from the voltage that holds the robot still at the state of the last
    observation (gravity from the robot file's own dynamic model, about 0.1 V at home), in units
    of ``action_span`` (default :data:`~prs3_env.action.NORMALIZED_SPAN` = 0.4 V: the 99.9th
    percentile of what the nine classical controllers command about the hold on the
    protocol's plants, 0.37 V; ``python -m experiments.action_span``). An RL algorithm's
    exploration over the box stays gentle: uniform random actions survive a median of 526
    steps (30 episodes), against 123 at 1.5 V. Components outside [-1, 1] are clipped to it (as
    stable-baselines3 does); then the same DAC. ``info["voltage_desired"]`` holds the volts either way.

    NaN or inf raises ``ValueError`` naming the component.

    ## Observation space
    ``Box(low, high, (57,), float32)`` with the default preview, finite bounds that hold
    whatever the actions (``ObsLayout.low``, ``.high``); each field is stored as
    ``(value - offset) / scale``, the errors as ``asinh((value - offset) / scale)``, so that
    each spreads of order one under good tracking and under random actions
    (docs/environments.md), and ``env.unwrapped.obs_layout.get(obs, name)`` returns it in SI
    units. Only what the real robot provides: encoder positions,
    velocity from filtered differences, forward kinematics of the encoder positions; plus the
    reference and the last applied action. While an episode runs the robot stays inside its
    stroke and the physics limits (below), so every value is bounded: a diverged step never
    reaches the observation. ``env.unwrapped.obs_layout.table()`` prints this table (a test
    keeps the two equal):

    | indices | field | unit | stored as | meaning |
    | --- | --- | --- | --- | --- |
    | 0-2 | `q` | m | (x - offset) / 0.125 | slider positions from the encoders |
    | 3-5 | `qd` | m/s | (x - offset) / 0.5 | slider velocities, filtered differences of encoder positions |
    | 6-8 | `pose` | m, rad, rad | (x - offset) / (0.125, 0.5, 0.5) | task pose (heave, roll, pitch) by forward kinematics of the encoder positions |
    | 9-11 | `q_ref` | m | (x - offset) / 0.125 | reference slider positions now |
    | 12-14 | `qd_ref` | m/s | (x - offset) / 0.5 | reference slider velocities now |
    | 15-17 | `qdd_ref` | m/s^2 | (x - offset) / 1 | reference slider accelerations now |
    | 18-20 | `pose_ref` | m, rad, rad | (x - offset) / (0.125, 0.5, 0.5) | reference task pose now |
    | 21-32 | `q_ref_preview` | m | (x - offset) / 0.125 | reference slider positions 1, 2, 5, 10 periods ahead (3 values each) |
    | 33-44 | `pose_ref_preview` | m, rad, rad | (x - offset) / (0.125, 0.5, 0.5) | reference task poses at the same preview times |
    | 45-47 | `q_error` | m | asinh((x - offset) / 0.001) | q - q_ref |
    | 48-50 | `qd_error` | m/s | asinh((x - offset) / 0.01) | qd - qd_ref |
    | 51-53 | `pose_error` | m, rad, rad | asinh((x - offset) / (0.001, 0.005, 0.005)) | pose - pose_ref |
    | 54-56 | `last_action` | V | (x - offset) / 0.4 | voltages the DAC applied last period |

    ## Rewards
    Gymnasium's MuJoCo v5 form (:class:`~prs3_env.envs.options.RewardOptions`): ``reward =
    reward_healthy + reward_tracking + reward_effort + reward_failure``, each term in
    ``info``, their sum exactly the reward:

    | term | value | range |
    | --- | --- | --- |
    | `reward_healthy` | ``healthy_reward`` (1) on a step that does not end in a failure, else 0 | [0, 1] |
    | `reward_tracking` | ``-tracking_weight * mean over sliders i and scales s of x^2 / (1 + x^2)``, ``x = (q_i - q_ref_i) / s`` from the encoders, ``tracking_scales`` = (5 mm, 0.5 mm) | [-0.9, 0] |
    | `reward_effort` | ``-effort_weight * mean_i (V_i / 10 V)^2``, V the applied volts | [-0.1, 0] |
    | `reward_failure` | ``-failure_cost`` (0) on the failing step, else 0 | [-failure_cost, 0] |

    The coarse kernel pulls from far away (0.96 of its bound at 25 mm, still sloped), the fine
    one keeps a slope down to the encoders' resolution (0.04 at 0.1 mm). A surviving step
    earns at least 0 (``healthy_reward >= tracking_weight + effort_weight`` is enforced), so
    the reward is Markov (no step index), lies in ``step_range()`` and a discounted return is
    at most ``healthy_reward / (1 - gamma)`` (100 at 0.99); the same behaviour crashing later
    never scores lower, and a crash at step k scores at most ``(k - 1) * healthy_reward -
    failure_cost``. On this task's default references the nine baselines score 726-872 (the
    tracking laws, 0.36-1.0 mm RMS per slider) and 326-436 (the point-to-point laws,
    4.8-9.7 mm), so no crash before step k* = 326 beats any of them (k* = 572 on
    ``PRS3-PointToPoint-v0``); ``failure_cost`` moves k* out. The paper's metrics (Tables 5-6)
    are not the reward: the harness computes them (``experiments/harness.py``).

    ## Starting state
    Assembled exactly at the reference's initial pose (or ``options["initial_pose"]``), at
    rest; the encoder counters are reset there (homing). With ``reset_noise_scale`` the slider
    positions and velocities start off by uniform noise of those half-widths [m, m/s] (the pose
    follows by forward kinematics, its rate by the inverse Jacobian; the velocity estimator
    starts from the true velocity).

    ## Episode end
    Terminated, with ``info["failure"]`` saying why: a slider within ``end_stop_margin``
    (0.1 mm) of an end stop (``"end_stop: ..."``), a rod past its joint limits
    (``"rod_angle: ..."``), forward kinematics of the encoder positions failing
    (``"kinematics: ..."``), a diverged simulation (``"physics: ..."``): a MuJoCo warning, a
    non-finite slider position, speed or acceleration, a loop-closure gap over 1 mm, a slider
    faster than 10.9 m/s or accelerating beyond 530 m/s^2
    (:class:`~prs3_env.envs.options.PhysicsLimits`, from the robot file). A diverged step
    reports the last valid state: its reward, observation and ``info`` (``q``, ``pose``,
    ``current``) come from the state before it, so no number is huge or non-finite. Truncated
    at the end of the reference, and by the time limit of ``gymnasium.make`` (1000 steps = 10
    s). ``step()`` after either raises ``RuntimeError``: call ``reset()``.

    ## Information
    ``info`` (SI units, fresh arrays): ``time`` [s], ``q`` (true slider positions), ``qdd``
    (true slider accelerations [m/s^2]), ``q_measured``, ``encoder_counts``, ``q_ref``, ``pose`` (true task pose of the simulated platform),
    ``pose_ref``, ``voltage_desired``, ``voltage_applied``, ``current`` [A],
    ``constraint_violation`` (worst loop-closure gap over the control step [m]),
    ``reward_healthy``, ``reward_tracking``, ``reward_effort``, ``reward_failure``,
    ``metrics`` (the episode so far: ``tracking_rms_m``, the true sliders' RMS error against
    ``q_ref`` per slider [m]; ``saturation_fraction``, the share of steps with a component at
    the DAC's end codes; ``steps``), ``failure`` ("" when none); at reset also
    ``perturbation`` (the drawn :class:`~prs3_env.sim.PlantPerturbation`).

    ## Arguments
    ``gymnasium.make("PRS3-Track-v0", **kwargs)``:

    | argument | default | meaning |
    | --- | --- | --- |
    | `robot` | bundled robot file | a `RobotParams` or a path to a robot file |
    | `reference` | random smooth (below) | a `Reference`, or a callable `(params, rng) -> Reference` drawn at each reset; `reset(options={"reference": ...})` overrides it for one episode |
    | `sensor_noise` | 0 | encoder noise, standard deviation in counts (before quantisation) |
    | `randomization` | none | `RandomizationOptions(mass=0.2, friction=0.3, gain=0.1)` (or the same as a dict): relative ranges drawn uniformly at each reset |
    | `action_latency` | 0 | control periods between an action and its application |
    | `render_mode` | None | `"rgb_array"`, `"depth_array"`, `"rgbd_tuple"` (headless with `MUJOCO_GL=egl`), `"human"` (MuJoCo's viewer; raises without a display) |
    | `sim_options` | RK4, 5 ms (2 physics steps per control step, `env.unwrapped.frame_skip`) | `SimOptions` (or a dict of its fields): integrator, physics step, constraint softness, friction model |
    | `reward` | `RewardOptions()` | `RewardOptions` or a dict of its fields; or give them as the keywords below, not both |
    | `healthy_reward` | 1.0 | reward of a step that does not fail |
    | `tracking_weight`, `tracking_scales` | 0.9, (0.005, 0.0005) m | bound of the tracking cost; one to four kernel scales [m] |
    | `effort_weight` | 0.1 | bound of the effort cost |
    | `failure_cost` | 0.0 | paid once on the failing step |
    | `preview` | (1, 2, 5, 10) | preview times in control periods |
    | `velocity_cutoff_hz` | 20 | cut-off of the velocity estimator [Hz]: it lags 9 ms at 20 Hz (`docs/simulation.md`); `math.inf`: the plain backward difference (5 ms) |
    | `end_stop_margin` | 1e-4 m | distance to an end stop that ends the episode |
    | `width`, `height` | 480, 480 | rendering [pixels] |
    | `camera_name`, `camera_id` | "front", None | a camera of the model (give one of them); both None: the free camera of `default_camera_config` |
    | `action_scale` | "volts" | "volts" (`Box(-10, 10)`) or "normalized" (`Box(-1, 1)` about the gravity hold, `action_span` volts per unit) |
    | `action_span` | 0.4 V | volts of one unit of normalised action, and the scale of the observation's `last_action` |
    | `obs_scaling` | "unit" | the observation layout: "unit" (errors compressed, above) or "legacy" (schema 1: every field linear, for agents trained on it) |
    | `reset_noise_scale` | 0 | half-widths of uniform start noise on the slider positions [m] and velocities [m/s]; one number for both |
    | `physics_limits` | `PhysicsLimits()`: 1 mm, 1.5, 5 | loop-closure gap [m], speed and acceleration factors of the divergence checks (or a dict of them) |
    | `default_camera_config` | the front camera's view | MuJoCo free-camera settings (`lookat`, `distance`, `azimuth`, `elevation`), as in Gymnasium's MuJoCo environments |
    | `max_geom`, `visual_options` | 1000, {} | passed to Gymnasium's `MujocoRenderer` |

    The default reference is a fresh band-limited random motion per episode (seeded by the
    environment's generator): 10 s, up to 40 mm of heave and 0.12 rad of roll and pitch about
    home, frequencies up to 1 Hz.

    ## Version history
    * v0: first release; reward bounded with a failure penalty from the episode's worst cost,
      divergence checks, `action_scale`, `reset_noise_scale`, depth rendering and copies added
      before any published result.
    * v0 (issue 23, before any published result): the reward in Gymnasium's healthy-reward
      form (healthy reward, two tracking kernels, constant failure cost) instead of the
      step-index-dependent failure penalty; its fields as keywords; options as plain data in
      ``env.spec``; ``info["reward_healthy"]`` and ``info["metrics"]``; normalised variants
      and batched vector environments of the randomized ids.
    """

    def default_reference(self, rng: np.random.Generator) -> Reference:
        return random_training_reference(self.params, rng)
