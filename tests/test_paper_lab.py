"""paper_lab: each ingredient really changes the plant or the model, by the amount its physics
says, and together they produce the mechanism the results page reports (short runs)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from experiments.harness import Task, evaluate
from experiments.paper_lab import (
    PAPER_COMPUTE_DELAY,
    PAPER_LAB_ROBOT_FILE,
    PAYLOAD_KG,
    LabPolicy,
    PaperLab,
    ablation_conditions,
    paper_lab_robot,
    paper_lab_robot_text,
    rigid_body_model,
)
from experiments.paper_runs import (
    MAINS_230_BUS_VOLTAGE,
    BundledModelPolicy,
    ScaledInertiaModel,
    drive_demand,
    short_reference_task,
)
from prs3_env.identification.fit import drive_parameter_names
from prs3_env.identification.physical import force_scale, linear_equivalent
from prs3_env.observation import VelocityEstimator
from prs3_env.references import HeaveSine
from prs3_env.robot.dynamics import DynamicModel
from prs3_env.robot.params import RobotParams
from prs3_env.sim import PlantPerturbation

DESIGN = RobotParams.default()
HOME = np.full(3, DESIGN.home_slider_position)


def test_paper_lab_robot_file_is_the_as_built_robot_with_its_payload():
    from importlib import resources

    text = resources.files("prs3_env.robot.files").joinpath(PAPER_LAB_ROBOT_FILE).read_text()
    assert text == paper_lab_robot_text()          # the shipped file is what its writer writes
    lab, built = paper_lab_robot(), RobotParams.default_as_built()
    # a controller sees the same drawing: the bundled identified model still applies
    assert lab.design().file_hash() == DESIGN.file_hash()
    extra = lab.platform_mass * lab.platform_mass_factor - built.platform_mass * \
        built.platform_mass_factor
    assert extra == pytest.approx(PAYLOAD_KG, rel=1e-12)
    assert lab.meta["platform_mass_factor"].source == "estimate"
    assert f"{PAYLOAD_KG:.1f} kg payload" in lab.meta["platform_mass_factor"].note
    assert lab.replace(platform_mass_factor=built.platform_mass_factor) == built


def _hold(robot: RobotParams) -> np.ndarray:
    """PD+G holding home for 3 s with the friction all but removed (the slider's dry and
    viscous friction scaled by 1e-6, an ideal screw): the mean error [m] of the last second,
    the static error free of friction's dead zone."""
    ref = HeaveSine.about_home(DESIGN, 0.0, 1.0, 3.0)
    task = Task("hold", "PRS3-Track-v0", ref, perturbation=PlantPerturbation(
        friction_scale=1e-6), env_kwargs={"robot": robot.replace(screw_efficiency=1.0)})
    trace = evaluate(BundledModelPolicy("pd_g"), task).trace
    assert trace is not None
    late = trace.t > 2.0
    return np.mean(trace.q[late] - trace.q_ref[late], axis=0)


@pytest.mark.slow
def test_payload_shifts_a_pd_laws_static_error_by_its_weight_over_the_stiffness():
    from baselines.gains import load_gains

    kp = float(load_gains("pd_g")["kp"])
    lab, built = paper_lab_robot(), RobotParams.default_as_built()
    shift = _hold(lab) - _hold(built)

    def weight(robot: RobotParams) -> np.ndarray:
        """The robot's weight on each slider at home [N], by its own parameters."""
        return DynamicModel.from_params(robot).gravity(HOME)

    extra = weight(lab) - weight(built)            # [N] on each slider, downwards
    assert np.all(extra > 0.8 * PAYLOAD_KG * DESIGN.gravity / 3)
    # the robot sags by F / (Kp s): one-way, on every slider (s: each leg's force per volt
    # over the drawing's, the amplifier's and the motor's scatter)
    scale = force_scale(lab.replace(screw_efficiency=1.0), DESIGN.replace(screw_efficiency=1.0))
    np.testing.assert_allclose(shift, -extra / (kp * scale), rtol=0.05)
    assert np.all(shift < -0.4e-3)


def test_rigid_body_model_lacks_the_rotor_inertia_and_friction():
    full, rigid = DynamicModel.default(), rigid_body_model()
    for name in drive_parameter_names(rigid.base):
        assert rigid.values[rigid.base.names.index(name)] == 0.0
    m_full, m_rigid = full.mass_matrix(HOME), rigid.mass_matrix(HOME)
    rotor = np.array([full.values[full.base.names.index(f"drive{i}.armature")]
                      for i in range(3)])
    assert np.all(rotor > 30.0)                     # tens of kg reflected per slider
    # what is missing from the diagonal is the rotor term, within the bodies' refit
    np.testing.assert_allclose(np.diag(m_full - m_rigid), rotor, atol=1.0)
    assert np.all(np.diag(m_rigid) < 5.0)
    assert np.all(rigid.friction(np.full(3, 0.1)) == 0.0)
    # without friction in its structure, the fit puts the weight lower than the truth
    truth = DynamicModel(DESIGN, full.base, full.base.of(linear_equivalent(
        RobotParams.default_as_built(), DESIGN)), None, "truth")
    assert np.all(rigid.gravity(HOME) < truth.gravity(HOME) - 2.0)


def test_loop_timing_and_velocity_estimator_are_the_papers():
    kw = PaperLab().env_kwargs()
    assert kw["compute_delay"] == PAPER_COMPUTE_DELAY == 0.004
    assert math.isinf(kw["velocity_cutoff_hz"])
    est = VelocityEstimator(DESIGN.control_period, kw["velocity_cutoff_hz"])
    est.reset(np.zeros(3))
    v = est.update(np.array([1e-3, -2e-3, 0.0]))   # a plain backward difference: no lag
    np.testing.assert_allclose(v, [0.1, -0.2, 0.0], rtol=1e-12)
    none = PaperLab.none().env_kwargs()
    assert none["compute_delay"] == 0.005 and none["velocity_cutoff_hz"] == 20.0
    assert [c.name for c in ablation_conditions()] == [
        "none", "rigid_body_model", "payload", "loop_timing", "velocity_estimator", "all"]
    with pytest.raises(ValueError, match="ingredient"):
        PaperLab.only("friction")


@pytest.mark.slow
def test_paper_lab_turns_the_ranking_and_biases_the_means():
    """The mechanism of the page's ablation on a 4 s run: on the standard condition inverse
    dynamics tracks better than Paden-Panja; with the rigid-body model and the payload it
    tracks worse and sags, Paden-Panja's own error staying near a millimetre."""
    def run(lab: PaperLab) -> dict[str, dict]:
        task = short_reference_task(DESIGN, 4.0, lab.env_kwargs())
        return {n: evaluate(lab.policy(n), task, keep_trace=False).metrics
                for n in ("inverse_dynamics_tracking", "paden_panja")}

    std = run(PaperLab.none())
    lab = run(PaperLab(loop_timing=False, velocity_estimator=False))
    rms = {k: {n: np.array(m["rms_error_m"]) for n, m in v.items()} for k, v in
           (("std", std), ("lab", lab))}
    assert np.all(rms["std"]["inverse_dynamics_tracking"] < rms["std"]["paden_panja"])
    assert np.all(rms["lab"]["inverse_dynamics_tracking"] > 2 * rms["lab"]["paden_panja"])
    assert np.all(rms["lab"]["paden_panja"] < 1.5e-3)
    mean_id = np.array(lab["inverse_dynamics_tracking"]["mean_error_m"])
    mean_pp = np.array(lab["paden_panja"]["mean_error_m"])
    assert np.all(mean_id < mean_pp) and np.all(mean_pp < -0.1e-3)


def test_lab_policy_uses_the_model_it_names():
    rigid = LabPolicy("paden_panja", True)(DESIGN, None)
    full = LabPolicy("paden_panja", False)(DESIGN, None)
    assert rigid.model.mass_matrix(HOME)[0, 0] < 5.0 < full.model.mass_matrix(HOME)[0, 0]
    scaled = ScaledInertiaModel(full.model.params, full.model.base, full.model.values,
                                inertia_scale=0.26)
    np.testing.assert_allclose(scaled.mass_matrix(HOME), 0.26 * full.model.mass_matrix(HOME))
    np.testing.assert_allclose(scaled.gravity(HOME), full.model.gravity(HOME))


def test_drive_demand_marks_what_the_drives_cannot_follow():
    slow = drive_demand(DESIGN, 0.02, 2.0)
    fast = drive_demand(DESIGN, 0.05, 2.0)
    # the no-load top speed: the bus voltage over the back-EMF per slider speed
    top = DESIGN.amplifier_bus_voltage / (DESIGN.motor_back_emf_constant * DESIGN.screw_ratio)
    assert slow["top_speed_m_s"] == pytest.approx(top) and 0.33 < top < 0.36
    assert slow["peak_speed_m_s"] == pytest.approx(2 * math.pi * 2.0 * 0.02)
    assert slow["feasible"] == 1.0 and fast["feasible"] == 0.0
    assert fast["peak_winding_voltage_v"] > DESIGN.amplifier_bus_voltage
    mains = drive_demand(DESIGN.replace(amplifier_bus_voltage=MAINS_230_BUS_VOLTAGE), 0.05, 2.0)
    assert MAINS_230_BUS_VOLTAGE == pytest.approx(325.3, abs=0.1)
    assert mains["feasible"] == 1.0


def test_velocity_cutoff_is_an_environment_option_down_to_the_plain_difference():
    import gymnasium as gym

    import prs3_env  # noqa: F401  (registers the environments)

    def run(cutoff: float) -> tuple[np.ndarray, np.ndarray]:
        env = gym.make("PRS3-Track-v0", velocity_cutoff_hz=cutoff)
        obs, info = env.reset(seed=0)
        layout = env.unwrapped.obs_layout
        q_prev, diffs, estimates = info["q_measured"], [], []
        for _ in range(20):
            obs, _, _, _, info = env.step(np.full(3, 0.3, dtype=np.float32))
            diffs.append((info["q_measured"] - q_prev) / DESIGN.control_period)
            estimates.append(layout.get(obs, "qd"))
            q_prev = info["q_measured"]
        env.close()
        return np.array(diffs), np.array(estimates)

    diff, plain = run(math.inf)
    np.testing.assert_allclose(plain, diff, atol=1e-4)       # float32 observation
    assert np.max(np.abs(diff)) > 0.01                         # the sliders did move
    _, filtered = run(20.0)
    assert np.max(np.abs(filtered - diff)) > 10 * 1e-4         # the filter lags the difference
    with pytest.raises(ValueError, match="velocity_cutoff_hz"):
        gym.make("PRS3-Track-v0", velocity_cutoff_hz=0.0)


@pytest.mark.slow
def test_bundled_rigid_body_model_is_what_its_command_identifies():
    from experiments.paper_lab import identify_rigid_body_model

    fresh, shipped = identify_rigid_body_model(), rigid_body_model()
    assert shipped.metadata["command"] == "python -m experiments.paper_lab --write"
    np.testing.assert_allclose(fresh.values, shipped.values, rtol=1e-9, atol=1e-12)
