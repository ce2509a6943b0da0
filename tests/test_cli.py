"""The ``prs3`` command as a user runs it."""

from __future__ import annotations

import json
import math

import mujoco
import numpy as np
import pytest
from helpers import dead_zone

import baselines
from experiments.demo import run_demo
from prs3_cli.main import main
from prs3_env.robot.params import RobotParams


def test_robot_prints_parameters_home_and_workspace(capsys, robot):
    assert main(["robot"]) == 0
    out = capsys.readouterr().out
    assert "motor_continuous_torque" in out and "2.86" in out and "paper" in out
    assert f"heave {robot.home_pose[0] * 1e3:.2f} mm" in out
    assert "workspace" in out and "roll" in out and "pitch" in out
    # the workspace heave range spans the stroke
    line = next(x for x in out.splitlines() if x.strip().startswith("heave ["))
    lo, hi = (float(v) for v in line.split("[")[1].split("]")[0].split(","))
    assert hi - lo == pytest.approx(robot.stroke * 1e3, abs=0.01)


def test_robot_rejects_a_bad_robot_file_naming_the_field(tmp_path, capsys, robot):
    text = robot.to_toml_string().replace(
        "rod_mass = { value = 0.45", "rod_mass = { value = -0.45")
    path = tmp_path / "bad.toml"
    path.write_text(text)
    assert main(["robot", "--robot", str(path)]) == 2
    err = capsys.readouterr().err
    assert "rod_mass" in err and "positive" in err


def test_a_robot_file_out_of_its_ranges_is_one_line_and_exit_2_unless_allowed(
        tmp_path, capsys, robot):
    text = robot.to_toml_string().replace(
        "platform_mass = { value = 4.5,", "platform_mass = { value = 45000.0,")
    path = tmp_path / "heavy.toml"
    path.write_text(text)
    assert main(["robot", "--robot", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err
    assert err.startswith("prs3: invalid robot file: platform_mass: 45000.0 kg lies outside")
    assert "--allow-out-of-range" in err
    assert main(["robot", "--robot", str(path), "--allow-out-of-range"]) == 0
    err = capsys.readouterr().err.strip()
    assert err == (f"prs3: warning: robot file {path}: platform_mass: 45000.0 kg lies outside "
                   f"its declared range [2, 10] kg in {path}")
    # what prs3 identify --robot-out warns of when a fitted value leaves its range
    from prs3_env.robot.params import out_of_range

    assert out_of_range(robot.replace(platform_mass=45000.0)) == [
        ("platform_mass", "45000.0 kg lies outside its declared range [2, 10] kg")]
    assert out_of_range(robot) == []


def test_robot_writes_a_loadable_mjcf(tmp_path):
    path = tmp_path / "prs3.xml"
    assert main(["robot", "--mjcf", str(path)]) == 0
    model = mujoco.MjModel.from_xml_path(str(path))
    assert (model.nq, model.nv, model.neq, model.nu) == (13, 12, 3, 3)


def test_simulate_reaches_its_target(capsys, tmp_path):
    result = run_demo(seconds=2.0, verbose=False)
    # PD+G leaves at most the dry friction's dead zone of static error per slider
    kp = baselines.load_gains("pd_g", "hand")["kp"]
    assert np.all(np.abs(result.final_error) < dead_zone(RobotParams.default_as_built(), kp))
    assert result.settling_time < 1.0
    assert result.max_constraint_violation < 10e-6
    assert 0.0 < result.max_voltage < 10.0
    assert main(["simulate", "--seconds", "1.0"]) == 0
    out = capsys.readouterr().out
    assert "settled within 1 mm" in out and "real time" in out
    assert result.failure == ""
    png = tmp_path / "move.png"
    assert main(["simulate", "--seconds", "1.0", "--plot", str(png)]) == 0
    assert f"plot: {png}" in capsys.readouterr().out and png.stat().st_size > 20_000


def test_a_simulation_that_ends_early_says_why_and_exits_nonzero(tmp_path, capsys):
    """A 45 t platform (allowed past its 2-10 kg range) tears the closed chain apart within
    a fifth of a second: the command says when and why, and exits 1."""
    built = RobotParams.default_as_built().to_toml_string().replace(
        "platform_mass = { value = 4.5,", "platform_mass = { value = 45000.0,")
    path = tmp_path / "heavy.toml"
    path.write_text(built)
    assert main(["simulate", "--robot", str(path), "--allow-out-of-range"]) == 1
    captured = capsys.readouterr()
    assert "never settled within 1 mm" in captured.out
    line = captured.err.strip().splitlines()[-1]
    assert line.startswith("prs3 simulate: the simulation ended early at t = ")
    assert "of 3 s: physics: loop-closure gap" in line
    t_end = float(line.split("t = ")[1].split(" s")[0])
    assert 0.0 < t_end < 1.0


@pytest.mark.slow
def test_bench_prints_and_saves_figures(tmp_path, capsys):
    out_file = tmp_path / "bench.json"
    assert main(["bench", "--poses", "50", "--repeats", "1", "--env-steps", "200",
                 "--out", str(out_file)]) == 0
    report = json.loads(out_file.read_text())
    kin = report["kinematics"]
    assert kin["forward_inverse_roundtrip_max_error"] < 1e-9
    assert all(math.isfinite(v) and v > 0 for k, v in kin.items() if k.endswith("_us"))
    assert report["plant"]["default_rk4_5ms"]["physics_steps_per_control_step"] == 2
    assert report["plant"]["rk4_2ms"]["physics_steps_per_control_step"] == 5
    speed = report["speed"]
    env = speed["single_env"]
    assert speed["env_id"] == "PRS3-Track-v0" and env["worst_constraint_violation_m"] < 10e-6
    assert math.isfinite(env["overhead_vs_raw_physics"]) and env["overhead_vs_raw_physics"] > 0
    assert [v["num_envs"] for v in speed["vector_env"]] == [1, 8, 32]
    assert all(v["ratio_to_rollout"] > 0 for v in speed["vector_env"])
    assert speed["reset_ms"]["count"] >= 1
    imports = report["imports"]
    assert not imports["hw_bridge.loop"]["loads_mujoco"]
    assert not imports["baselines"]["loads_gymnasium"]
    assert "inverse" in capsys.readouterr().out


@pytest.mark.slow
def test_compare_runs_the_controllers_at_a_gain_file(tmp_path):
    """--gains FILE: a copy of the tuned set gives the tuned set's episodes to the bit; the
    hand-picked set's file gives other errors; the tables keep the laws' names."""
    from importlib import resources

    copy = tmp_path / "copy.toml"
    copy.write_text(resources.files("baselines").joinpath("gains.toml").read_text())
    hand = tmp_path / "hand.toml"
    hand.write_text(resources.files("baselines").joinpath("gains_hand.toml").read_text())

    def episodes(*gains: str) -> list[dict]:
        out = tmp_path / f"run{len(list(tmp_path.iterdir()))}"
        assert main(["compare", "--nominal", "--controllers", "pd_g", "--workers", "1",
                     "--out", str(out), *gains]) == 0
        return json.loads((out / "results.json").read_text())["episodes"]

    tuned, same, other = episodes(), episodes("--gains", str(copy)), episodes("--gains",
                                                                            str(hand))
    assert [e["policy"] for e in same] == [e["policy"] for e in tuned] == ["pd_g", "pd_g"]
    assert [e["metrics"]["rms_error_m"] for e in same] == \
        [e["metrics"]["rms_error_m"] for e in tuned]
    # PD+G at the hand set's 38 kN/m against the tuned 15.65 rad/s: another error
    assert all(not np.allclose(a["metrics"]["rms_error_m"], b["metrics"]["rms_error_m"],
                               rtol=0.01) for a, b in zip(other, tuned, strict=True))


def test_identify_warns_of_an_implausible_validation_error():
    from prs3_cli.identify import VALIDATION_WARNING, validation_warning
    from prs3_env.robot.dynamics import DynamicModel

    bundled = DynamicModel.default().metadata["validation_relative_rms_error"]
    assert bundled < VALIDATION_WARNING / 2           # the bundled fit: 9 %, no warning
    assert validation_warning(bundled) is None
    text = validation_warning(0.45)                   # the rehearsal log's fit of issue 25
    assert text is not None and text.startswith("the model leaves 45.0 % of the validation")

