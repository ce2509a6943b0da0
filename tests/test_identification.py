"""Identification of the base parameters from logged runs, checked against the known truth."""

from __future__ import annotations

import json

import numpy as np
import pytest

from prs3_cli.main import main
from prs3_env import identification as idn
from prs3_env.references import HeaveSine, MultiSine
from prs3_env.robot.dynamics import DynamicModel, base_parameters, standard_parameters
from prs3_env.robot.params import RobotParams, RobotRangeWarning
from prs3_env.robot.run_log import RunLog, RunLogError
from prs3_env.sim import SimOptions

ALWAYS_RELEVANT = ["platform.m", "platform.Ixx", "platform.Iyy"] + [
    f"drive{i}.{p}" for p in ("armature", "viscous", "coulomb") for i in range(3)]


def identified_errors(report: idn.IdentificationReport) -> dict[str, float]:
    """Relative error of every identified (not fixed) base parameter against the truth."""
    res = report.result
    names = res.model.base.names
    return {n.split(" ")[0]: float((res.values[i] - report.truth[i]) / abs(report.truth[i]))
            for i, n in enumerate(names) if n in res.metadata["identified"]}


#: A robot whose drives and friction obey the model's assumptions (force = k_t 2 pi / lead x
#: current, Coulomb plus viscous friction): the pipeline itself is tested on it, with the
#: real loop's computation delay. The model's errors on a robot as built are the next tests'.
def ideal(params: RobotParams) -> RobotParams:
    return params.replace(screw_efficiency=1.0)


IDEAL_SIM = SimOptions(friction="coulomb")


@pytest.fixture(scope="module")
def noise_free() -> idn.IdentificationReport:
    # a 10-million-line encoder: 0.25 nm counts, i.e. no measurement error to speak of
    return idn.run_identification(ideal(RobotParams.default()).replace(encoder_lines=10_000_000),
                                  sim_options=IDEAL_SIM)


@pytest.fixture(scope="module")
def default_robot(robot) -> idn.IdentificationReport:
    return idn.run_identification(ideal(robot), noise_counts=0.5, seed=3, sim_options=IDEAL_SIM)


@pytest.mark.slow
def test_noise_free_data_give_the_relevant_parameters_within_two_percent(noise_free):
    errors = identified_errors(noise_free)
    assert set(ALWAYS_RELEVANT) <= set(errors), sorted(errors)
    strong = max(ALWAYS_RELEVANT, key=lambda k: abs(errors[k]))
    assert abs(errors[strong]) < 0.02, f"{strong}: {100 * errors[strong]:+.3f} %"
    worst = max(errors, key=lambda k: abs(errors[k]))
    assert abs(errors[worst]) < 0.02, f"{worst}: {100 * errors[worst]:+.3f} %"
    # the parameters left at the robot file's values act on the forces by under 0.1 %
    assert noise_free.validation.relative_rms_error_moving < 0.01
    assert noise_free.validation.relative_rms_error < 0.03
    assert noise_free.result.condition < 100


@pytest.mark.slow
def test_quantised_noisy_encoders_give_relevant_parameters_within_five_percent(default_robot):
    errors = identified_errors(default_robot)
    assert set(ALWAYS_RELEVANT) <= set(errors)
    worst = max(errors, key=lambda k: abs(errors[k]))
    assert abs(errors[worst]) < 0.05, f"{worst}: {100 * errors[worst]:+.2f} %"
    assert default_robot.validation.relative_rms_error_moving < 0.05
    assert default_robot.validation.relative_rms_error < 0.05
    # reported standard deviations are honest: errors within about 4 sigma
    res = default_robot.result
    for i, name in enumerate(res.model.base.names):
        if name in res.metadata["identified"]:
            assert abs(res.values[i] - default_robot.truth[i]) < 4 * res.std[i] + 1e-3 * abs(
                default_robot.truth[i]), name


@pytest.mark.slow
def test_another_robot_with_other_masses_and_friction(robot):
    """The robot file says one thing, the 'real' (simulated) robot is heavier and stickier."""
    robot = ideal(robot)
    plant = robot.replace(platform_mass=6.0, carriage_mass=1.6, viscous_friction=120.0,
                          coulomb_friction=25.0, static_friction=30.0)
    report = idn.run_identification(robot, plant_params=plant, noise_counts=0.5, seed=5,
                                    sim_options=IDEAL_SIM)
    truth = base_parameters(robot).of(standard_parameters(plant))
    names = report.result.model.base.names
    for key in ALWAYS_RELEVANT:
        i = next(j for j, n in enumerate(names) if n.split(" ")[0] == key)
        assert report.result.values[i] == pytest.approx(truth[i], rel=0.05), key
    # the stickier robot's friction steps at velocity reversals weigh more in the full figure
    assert report.validation.relative_rms_error_moving < 0.05
    assert report.validation.relative_rms_error < 0.10


def test_poor_excitation_and_bad_logs_fail_clearly(robot, tmp_path):
    base = base_parameters(robot)
    # a pure heave sine never turns the platform: the rotational parameters do not act
    heave = HeaveSine.about_home(robot, amplitude=0.05, period=2.0, duration=12.0)
    log = idn.record_run(robot, heave)
    with pytest.raises(idn.IdentificationError, match=r"does not excite .*platform\.Ixx"):
        idn.least_squares(robot, base, idn.prepare(robot, log, base))
    # with a whiff of roll and pitch they act, but too little to be identified: the relevant-
    # parameter selection fixes them at the robot file's values instead of fitting noise
    wobble = MultiSine.about_home(robot, amplitude=(0.05, 0.002, 0.002),
                                  period=(2.0, 1.7, 1.3), phase=(0.0, 0.0, 0.0), duration=12.0)
    log = idn.record_run(robot, wobble)
    data = idn.prepare(robot, log, base)
    res = idn.least_squares(robot, base, data)
    assert "platform.Ixx (+6 folded)" in res.metadata["fixed_at_prior"]
    # and a regressor worse conditioned than the caller accepts is refused, naming the number
    with pytest.raises(idn.IdentificationError, match=r"condition number [0-9.e+]+ > 2"):
        idn.least_squares(robot, base, data, max_condition=2.0)
    # too short
    exc, _ = idn.design_excitation(robot, duration=4.0, candidates=3, base=base)
    short = idn.record_run(robot, exc)
    with pytest.raises(RunLogError, match="too short"):
        idn.prepare(robot, short, base)
    # the wrong sample period, and another robot file
    with pytest.raises(RunLogError, match="period"):
        idn.prepare(robot.replace(control_period=0.005), log, base)
    with pytest.raises(idn.IdentificationError, match="another robot file"):
        idn.prepare(robot.replace(platform_mass=5.0), log, base)


def test_identify_command_from_a_log_and_the_bundled_model(robot, tmp_path, default_robot,
                                                           capsys):
    log_path = tmp_path / "run.npz"
    default_robot.log.save(log_path)
    out = tmp_path / "model.json"
    robot_file = tmp_path / "ideal.toml"
    ideal(robot).to_toml(robot_file)  # the robot file the log was recorded with
    robot_out = tmp_path / "identified.toml"
    args = ["identify", "--robot", str(robot_file), "--out", str(out), "--log", str(log_path),
            "--physical", "--robot-out", str(robot_out)]
    # its lossless screw (efficiency 1) lies outside the file's range 0.8-0.95
    assert main(args) == 2
    assert "screw_efficiency: 1.0 lies outside its declared range [0.8, 0.95]" in \
        capsys.readouterr().err
    assert main([*args, "--allow-out-of-range"]) == 0
    err = capsys.readouterr().err.splitlines()
    assert err[0].startswith(f"prs3: warning: robot file {robot_file}: screw_efficiency: 1.0 ")
    # each step told as it begins, with the time into the command
    steps = [line.split(": ", 1)[1].rsplit(" (", 1)[0] for line in err
             if line.startswith("prs3 identify: ") and line.endswith(" s in)")]
    assert steps == ["fitting the base parameters (least squares)",
                     "fitting the robot file's values (physically consistent)",
                     "fitting the simulator's drive (the identified robot file)"], err
    # the fitted file keeps the screw and says so
    assert "prs3 identify: warning: fitted screw_efficiency: 1.0 lies outside its declared " \
        "range [0.8, 0.95]" in "\n".join(err)
    # the physically consistent model and the identified robot file: a body's masses
    with pytest.warns(RobotRangeWarning, match="screw_efficiency"):
        identified = RobotParams.from_toml(robot_out, allow_out_of_range=True)
    assert identified.meta["platform_mass"].source == "identified"
    assert identified.platform_mass == pytest.approx(robot.platform_mass, rel=0.05)
    assert "Physically consistent fit" in out.with_suffix(".md").read_text()
    model = DynamicModel.load(out)
    assert model.source == "identified (physical)"
    assert out.with_suffix(".png").stat().st_size > 10_000
    assert "Validation" in out.with_suffix(".md").read_text()
    q = np.full(3, robot.home_slider_position)
    assert model.gravity(q) == pytest.approx(
        DynamicModel.from_params(robot).gravity(q), rel=0.02)
    # a log that is not one
    bad = tmp_path / "bad.npz"
    np.savez(bad, counts=np.zeros((3, 3)))
    assert main(["identify", "--out", str(tmp_path / "x.json"), "--log", str(bad)]) == 2


@pytest.mark.slow
def test_bundled_model_is_reproducible_from_its_command(tmp_path):
    bundled = DynamicModel.default()
    assert bundled.metadata["command"] == (
        "prs3 identify --out prs3_env/models/upv_3prs_identified.json --seed 0")
    out = tmp_path / "again.json"
    assert main(["identify", "--out", str(out), "--seed", "0"]) == 0
    again = json.loads(out.read_text())
    values = np.array([e["value"] for e in again["base"]])
    assert values == pytest.approx(bundled.values, rel=1e-9, abs=1e-12)
    assert isinstance(RunLog, type)


def test_force_truth_of_an_ideal_robot_is_its_own_model(robot):
    """The truth measurement itself: on a robot whose drives obey the model (ideal screw,
    Coulomb friction), the robot file's own model matches the measured true force."""
    from prs3_env.identification.truth import force_error, record_truth

    plant = ideal(robot)
    exc, _ = idn.design_excitation(plant, duration=8.0, candidates=2, seed=4,
                                   base=base_parameters(plant))
    err = force_error(DynamicModel.from_params(plant), record_truth(plant, exc,
                                                                     sim_options=IDEAL_SIM))
    # what remains (0.8 % moving, 7 % in all): the period-mean states' O(T^2) error and the
    # compliance of the loop closures; at reversals and stops, Coulomb friction switching
    # within a period (the sign of a period's mean velocity is not that of all of it)
    assert err.relative_rms_error_moving < 0.01, err.summary()
    assert err.relative_rms_error < 0.10, err.summary()


def test_bundled_model_has_an_honest_force_error_on_the_as_built_robot():
    """The figures of docs/results/model_error.md (``python -m experiments.model_error``)."""
    from experiments.model_error import measure

    errors = measure()
    bundled = errors["bundled identified model"]
    drawing = errors["the drawing's model (robot file)"]
    # identified on the as-built robot: far better than the drawing, away from reversals ...
    assert bundled.relative_rms_error_moving < 0.03
    assert drawing.relative_rms_error_moving > 4 * bundled.relative_rms_error_moving
    # ... but not the truth: the robot's structure (Stribeck friction, screw losses, the
    # as-built geometry) is not the model's
    assert bundled.relative_rms_error > 0.05
    assert bundled.relative_rms_error < drawing.relative_rms_error


def test_physical_fit_recovers_a_robot_file_with_feasible_values(noise_free):
    """The "model" structure on noise-free data of a robot that obeys it: the robot file's
    own values come back, a body's (positive masses, second moments >= 0)."""
    from prs3_env.identification.physical import physical_fit, second_moments

    params = ideal(RobotParams.default()).replace(encoder_lines=10_000_000)
    base = base_parameters(params)
    fit = physical_fit(params, idn.prepare(params, noise_free.log, base), base, "model")
    got, model = fit.robot, fit.model(base, params)
    # what the data determine comes back (the platform's mass alone does not: the carriages
    # and rods move with it, and only their sum is a base parameter)
    truth = base.of(standard_parameters(params))
    for key in ALWAYS_RELEVANT:
        i = next(j for j, n in enumerate(base.names) if n.split(" ")[0] == key)
        assert model.values[i] == pytest.approx(truth[i], rel=0.02), key
    for name in ("rotor_inertia", "viscous_friction", "coulomb_friction"):
        assert got.leg_values(name) == pytest.approx(params.leg_values(name), rel=0.01), name
    assert min(second_moments(got.platform_inertia)) >= 0.0
    assert min(got.leg_values("carriage_mass") + got.leg_values("rod_mass")) > 0.0
    val = idn.validate(model, idn.prepare(params, noise_free.validation_log,
                                                            base))
    assert val.relative_rms_error_moving < 0.01


@pytest.mark.slow
def test_identified_robot_file_reproduces_a_held_out_run(tmp_path):
    """``prs3 identify --robot-out``'s fit, on logs of the as-built robot: the robot file it
    writes, simulated, repeats a run neither fit saw (same reference, same loop) far closer
    than the drawing does."""
    design, built = RobotParams.default(), RobotParams.default_as_built()
    report = idn.run_identification(design, plant_params=built, seed=0, fit_robot=True,
                                    duration=20.0, candidates=5)
    assert report.robot_fit is not None
    path = tmp_path / "identified.toml"
    report.robot_fit.robot.to_toml(path)
    identified = RobotParams.from_toml(path)
    held_out, _ = idn.design_excitation(design, duration=20.0, candidates=2, seed=7,
                                        amplitude=(0.06, 0.2, 0.2),
                                        base=base_parameters(design))
    runs = {name: idn.record_run(design, held_out, plant)
            for name, plant in (("robot", built), ("file", identified), ("design", design))}
    v_true, q_true = runs["robot"].voltages(), runs["robot"].positions()

    def errors(name: str) -> tuple[float, float]:
        v, q = runs[name].voltages(), runs[name].positions()
        return (float(np.sqrt(np.mean((v - v_true) ** 2)) / np.sqrt(np.mean(v_true ** 2))),
                float(np.sqrt(np.mean((q - q_true) ** 2))))

    v_file, q_file = errors("file")
    v_design, q_design = errors("design")
    # measured: voltages 1.8 % (drawing 10.3 %), sliders 14 um (drawing 320 um)
    assert v_file < 0.04 and v_file < 0.3 * v_design, (v_file, v_design)
    assert q_file < 40e-6 and q_file < 0.2 * q_design, (q_file, q_design)
