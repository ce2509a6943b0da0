"""The results page of ``make paper`` is a pure function of its runs: every sentence that
compares with the paper follows the measured numbers it is given (here synthetic runs, so the
page renders in a fraction of a second instead of the runs' twelve minutes)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from experiments.harness import EpisodeResult
from experiments.paper_figures import PaperFigures
from experiments.paper_page import closest_to_two, render, velocity_lag_s
from experiments.paper_runs import (
    PAPER_TABLE5,
    PAPER_TABLE6,
    SWEEP_AMPLITUDES,
    AblationRow,
    PaperRuns,
)
from prs3_env.robot.params import RobotParams

ID, PP = "inverse_dynamics_tracking", "paden_panja"
FREQ = [0.77, 1.0, 1.25, 1.5, 2.0]


def _result(policy: str, task: str, rms_m: float, mean_m: float) -> EpisodeResult:
    return EpisodeResult(policy, task, 0, {
        "rms_error_m": [rms_m] * 3, "mean_error_m": [mean_m] * 3, "heave_rms_m": rms_m,
        "roll_rms_rad": 0.002, "pitch_rms_rad": 0.002, "effort_rms_v": 0.5, "failure": ""})


def _sweep(amplitude: float, pid_slope: float, pp_slope: float) -> dict:
    demand = [{"peak_speed_m_s": 2 * np.pi * f * amplitude, "peak_winding_voltage_v": 100.0 * f,
               "top_speed_m_s": 0.4} for f in FREQ]
    return {"frequency_hz": FREQ, "amplitude_m": amplitude, "demand": demand,
            "feasible": [True] * len(FREQ),
            "pid": {"rms_m": [5e-3 + pid_slope * f for f in FREQ], "slope_m_per_hz": pid_slope,
                    "feasible_slope_m_per_hz": pid_slope},
            "paden_panja": {"rms_m": [1e-3 + pp_slope * f for f in FREQ],
                            "slope_m_per_hz": pp_slope, "feasible_slope_m_per_hz": pp_slope},
            "slope_ratio": pid_slope / pp_slope, "feasible_slope_ratio": pid_slope / pp_slope,
            "failures": []}


def _runs(id_rms: float = 3e-3, pp_rms: float = 0.9e-3) -> PaperRuns:
    table5 = [_result(n, "point_to_point", 9e-3, -1e-3) for n in PAPER_TABLE5]
    table6 = [_result(ID, "tracking", id_rms, -2e-3), _result(PP, "tracking", pp_rms, -6e-4)]
    sweep = {a: _sweep(a, 2e-3, 1e-3) for a in SWEEP_AMPLITUDES}
    t6 = {r.policy: {"mean_m": r.metrics["mean_error_m"], "rms_m": r.metrics["rms_error_m"]}
          for r in table6}
    t5 = {r.policy: {"mean_m": r.metrics["mean_error_m"], "rms_m": r.metrics["rms_error_m"]}
          for r in table5}
    rows = [AblationRow(n, n, t5, t6, sweep[0.02], []) for n in ("none", "all")]
    assert set(t6) == set(PAPER_TABLE6)
    return PaperRuns(RobotParams.default(), RobotParams.default_as_built(), table5, table6,
                     _result("printed_inverse_dynamics", "tracking", 3e-3, -1e-3),
                     table5 + table6, sweep, _sweep(0.05, 2e-3, 1e-4), _sweep(0.05, 2e-3, 5e-4),
                     [{"cutoff_hz": 20.0, "identified_rms_m": 1e-3, "rigid_body_rms_m": 2e-3}],
                     rows, 12.0)


FIGURES = PaperFigures(*(Path(f"fig{i}.png") for i in (7, 8, 9, 10)))


def _finding(page: str, start: str) -> str:
    return next(line for line in page.splitlines() if line.startswith(f"| {start}"))


def test_the_page_has_its_sections_in_order_and_quotes_its_measured_numbers():
    page = render(_runs(), FIGURES)
    headings = [line for line in page.splitlines() if line.startswith("## ")]
    assert [h.split(":")[0] for h in headings] == [
        "## The paper's findings on this plant", "## The paper's lab (`paper_lab`)",
        "## Table 5 and Fig. 8", "## Table 6 and Fig. 9", "## Fig. 7", "## Fig. 10",
        "## The velocity estimator sets Paden-Panja's error on fast sines", "## The RL agent",
        "## All nine controllers"]
    assert "in 12 s;" in page.splitlines()[2]
    for name in ("fig7.png", "fig8.png", "fig9.png", "fig10.png"):
        assert f"]({name})" in page
    assert "Paden-Panja tracks within 0.90-0.90 mm RMS" in page
    assert "error is 3.33 to\n3.33 times Paden-Panja's here (worse)" in page
    # Fig. 10: the slopes 2 and 1 mm/Hz give the ratio 2.0 the paper names
    assert "ratio **2.0**" in page
    assert _finding(page, 'Fig. 10: "a slope').split(" | ")[1] == ", ".join(
        f"at {1e3 * a:.0f} mm" for a in SWEEP_AMPLITUDES)
    lag_ms = 1e3 * velocity_lag_s(RobotParams.default())
    # 10 ms periods: half of one for the difference, a / (1 - a) = 0.398 for the 20 Hz filter
    # (a = exp(-2 pi 20 Hz 10 ms) = 0.285)
    assert abs(lag_ms - 8.98) < 0.01
    assert f"{lag_ms:.1f} ms in all at 20 Hz" in page


def test_a_verdict_follows_its_numbers():
    """Swap Table 6's two laws' errors: the page's verdicts on the paper's ranking turn."""
    paperlike = render(_runs(id_rms=3e-3, pp_rms=0.9e-3), FIGURES)
    swapped = render(_runs(id_rms=0.6e-3, pp_rms=0.9e-3), FIGURES)
    ranking = "Table 6: Paden-Panja tracks better than inverse dynamics"
    assert _finding(paperlike, ranking).split(" | ")[1] == "yes"
    assert _finding(swapped, ranking).split(" | ")[1] == "no"
    assert "times Paden-Panja's here (better)" in swapped
    assert "ranking appears" in paperlike and "ranking does not appear" in swapped
    within = "Table 6: Paden-Panja within a millimetre"
    assert _finding(render(_runs(pp_rms=1.2e-3), FIGURES), within).split(" | ")[1] == "no"


def test_the_amplitude_nearest_the_papers_ratio_is_found_in_log():
    sweep = {0.01: {"slope_ratio": 8.0}, 0.02: {"slope_ratio": 3.5},
             0.05: {"slope_ratio": 1.2}}
    assert closest_to_two(sweep) == 0.05          # |log 0.6| < |log 1.75|
    sweep[0.05]["slope_ratio"] = 0.9
    assert closest_to_two(sweep) == 0.02
    assert closest_to_two({0.01: {"slope_ratio": -1.0}, 0.02: {"slope_ratio": 4.0}}) == 0.02
