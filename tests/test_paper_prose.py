"""The results page's verdicts on the paper's findings are computed from the numbers: change a
number and the verdict follows."""

from __future__ import annotations

import copy

from experiments.paper_prose import FINDINGS, ablation_table, ingredient_verdicts
from experiments.paper_runs import PAPER_TABLE5, PAPER_TABLE6, AblationRow

ID, PP = "inverse_dynamics_tracking", "paden_panja"


def _row(name: str, id_rms: float, id_mean: float, pp_rms: float, pp_mean: float,
         pid_slope: float = 2e-3, pp_slope: float = 1e-3) -> AblationRow:
    t5 = {n: {"mean_m": [-1e-3] * 3, "rms_m": [8e-3, 9e-3, 9e-3]} for n in PAPER_TABLE5}
    t6 = {ID: {"mean_m": [id_mean] * 3, "rms_m": [id_rms] * 3},
          PP: {"mean_m": [pp_mean] * 3, "rms_m": [pp_rms] * 3}}
    assert set(t6) == set(PAPER_TABLE6)
    f = [0.8, 1.0, 2.0]
    fig10 = {"pid": {"rms_m": [5e-3 + pid_slope * x for x in f],
                     "feasible_slope_m_per_hz": pid_slope},
             "paden_panja": {"rms_m": [1e-3 + pp_slope * x for x in f],
                             "feasible_slope_m_per_hz": pp_slope},
             "feasible_slope_ratio": pid_slope / pp_slope, "slope_ratio": pid_slope / pp_slope}
    return AblationRow(name, name, t5, t6, fig10, [])


def test_findings_follow_the_numbers():
    ranking, bias = FINDINGS[2], FINDINGS[3]
    paperlike = _row("rigid_body_model", 3e-3, -2e-3, 0.9e-3, -0.6e-3)
    assert ranking.holds(paperlike) and bias.holds(paperlike)
    swapped = _row("none", 0.6e-3, -2e-3, 0.9e-3, -0.6e-3)
    assert not ranking.holds(swapped)
    unbiased = _row("payload", 3e-3, 1e-4, 0.9e-3, -0.6e-3)
    assert ranking.holds(unbiased) and not bias.holds(unbiased)
    assert FINDINGS[0].holds(paperlike)                 # Table 5 means all negative here
    worse = copy.deepcopy(paperlike)
    worse.table5["pid"]["mean_m"][1] = 2e-4
    assert not FINDINGS[0].holds(worse)
    assert FINDINGS[-1].holds(paperlike)                # slope ratio 2
    assert not FINDINGS[-1].holds(_row("x", 3e-3, -2e-3, 0.9e-3, -0.6e-3, 2e-2, 1e-3))


def test_verdicts_name_the_ingredient_that_reproduces_a_finding():
    rows = [_row("none", 0.6e-3, 0.0, 0.9e-3, 0.0), _row("rigid_body_model", 3e-3, -2e-3,
                                                          0.9e-3, -0.6e-3),
            _row("payload", 0.6e-3, -0.2e-3, 0.9e-3, -0.3e-3),
            _row("all", 3e-3, -2e-3, 0.9e-3, -0.6e-3)]
    verdicts = ingredient_verdicts(rows)
    ranking = next(v for v in verdicts if "tracks worse" in v)
    assert "with every ingredient yes" in ranking and "alone: `rigid_body_model`." in ranking
    assert "`payload`" not in ranking
    table = ablation_table(rows)
    assert "| `rigid_body_model` | -2.00 / -2.00 / -2.00 | 3.00 / 3.00 / 3.00 |" in table
