"""The paper's experiments run and show the effects the paper describes (small versions)."""

from __future__ import annotations

import dataclasses

import numpy as np

from experiments.harness import Task, evaluate
from experiments.paper_runs import fig10, printed_inverse_dynamics
from experiments.standard import tracking_reference
from prs3_env.robot.params import RobotParams

ROBOT = RobotParams.default()


def test_fig10_point_to_point_error_grows_faster_with_frequency():
    data = fig10(ROBOT, periods_run=2, workers=1)
    assert len(data["frequency_hz"]) == 10
    assert data["frequency_hz"][0] == 1 / 1.3 and data["frequency_hz"][-1] == 1 / 0.5
    pid, paden = np.array(data["pid"]["rms_m"]), np.array(data["paden_panja"]["rms_m"])
    assert np.all(pid > paden)                       # the tracking law is better everywhere
    assert data["pid"]["slope_m_per_hz"] > 0 and data["paden_panja"]["slope_m_per_hz"] > 0
    assert data["slope_ratio"] > 2.0                 # the paper: "twice as big" (or more)


def test_inverse_dynamics_as_printed_lags_a_moving_reference():
    short = dataclasses.replace(tracking_reference(ROBOT), duration=4.0)
    task = Task("tracking", "PRS3-Track-v0", short)
    standard = evaluate("inverse_dynamics_tracking", task, keep_trace=False)
    printed = evaluate(printed_inverse_dynamics, task, keep_trace=False)
    # damping on the velocity instead of its error: several times the error, as in Table 6
    assert max(printed.metrics["rms_error_m"]) > 3 * max(standard.metrics["rms_error_m"])
    assert max(standard.metrics["rms_error_m"]) < 1e-3


def test_fig10_slope_ratio_reaches_the_papers_two_only_at_the_drives_speed_limit():
    """docs/results/results.md's explanation of Fig. 10: 50 mm sines ask the sliders for twice
    the motors' rated speed at 2 Hz, and the ratio falls towards the paper's 2; the same sweep
    with the bus voltage (the speed limit) removed keeps it large."""
    from experiments.paper_runs import BundledModelPolicy

    large = fig10(ROBOT, amplitude=0.05, periods_run=2, workers=1)
    unlimited = RobotParams.default_as_built().replace(amplifier_bus_voltage=5000.0)
    free = fig10(ROBOT, amplitude=0.05, periods_run=2, workers=1,
                 policies=(BundledModelPolicy("pid"), BundledModelPolicy("paden_panja")),
                 env_kwargs={"robot": unlimited})
    assert large["failures"] == [] and free["failures"] == []
    assert large["slope_ratio"] < 3.0, large["slope_ratio"]
    assert free["slope_ratio"] > 4.0, free["slope_ratio"]
    # Paden-Panja's error at 2 Hz is the drive's: several times larger with the limit
    assert large["paden_panja"]["rms_m"][-1] > 3 * free["paden_panja"]["rms_m"][-1]
