"""The tables and sentences of ``make paper``'s page, made from the measured numbers
(``experiments/paper_runs.py``): every verdict is computed here, none typed.

A *finding* is one of the paper's statements about Table 5, Table 6 or Fig. 10; each has a test
on the measured numbers (:data:`FINDINGS`) that the ablation applies to every condition.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from experiments.harness import EpisodeResult
from experiments.paper_lab import INGREDIENTS
from experiments.paper_runs import LABELS, PAPER_TABLE5, PAPER_TABLE6, AblationRow

ID, PP = "inverse_dynamics_tracking", "paden_panja"


def paper_table(results: list[EpisodeResult], paper: dict, title: str,
                labels: dict[str, str] | None = None) -> str:
    """The paper's rows beside the simulated ones; ``labels``: a sim row's note (which law)."""
    labels = labels or {}
    lines = [f"**{title}** (errors e = q - q_d in metres; paper: the real robot, Vallés et al. "
             "2012; sim: this kit's virtual robot as built)", "",
             "| controller | | mean q1 | mean q6 | mean q8 | RMS q1 | RMS q6 | RMS q8 |",
             "| --- | --- |" + " ---: |" * 6]
    for r in results:
        m = r.metrics
        if r.policy in paper:
            mean, rms = paper[r.policy]
            lines.append(f"| {LABELS.get(r.policy, r.policy)} | paper | "
                         + " | ".join(f"{x:.5f}" for x in (*mean, *rms)) + " |")
        lines.append(f"| {LABELS.get(r.policy, r.policy)} | sim{labels.get(r.policy, '')} | "
                     + " | ".join(f"{x:.5f}" for x in (*m['mean_error_m'],
                                                       *m['rms_error_m'])) + " |")
    return "\n".join(lines)


# --- the findings, as tests on an ablation row ----------------------------------------------

def _arr(table: dict, law: str, key: str) -> np.ndarray:
    return np.array(table[law][key])


PAPER_ID_RMS = np.array(PAPER_TABLE6[ID][1])
PAPER_PP_RMS = np.array(PAPER_TABLE6[PP][1])


def _t5_means(row: AblationRow) -> np.ndarray:
    return np.array([row.table5[n]["mean_m"] for n in PAPER_TABLE5])


def _t5_spread(row: AblationRow) -> float:
    rms = np.array([row.table5[n]["rms_m"] for n in PAPER_TABLE5])
    return float(np.max(rms.max(axis=0) / rms.min(axis=0)))


@dataclass(frozen=True)
class Finding:
    """One of the paper's findings: its wording, the test on a row, the row's figure."""

    text: str
    holds: Callable[[AblationRow], bool]
    measured: Callable[[AblationRow], str]


def _within(sim: np.ndarray, paper: np.ndarray, factor: float = 1.5) -> bool:
    """Every simulated value within ``factor`` of the paper's range (the references differ,
    so sizes are compared as ranges, not slider by slider)."""
    return bool(np.all((sim > paper.min() / factor) & (sim < paper.max() * factor)))


def _mm(x: np.ndarray) -> str:
    return f"{1e3 * float(np.min(x)):+.2f} to {1e3 * float(np.max(x)):+.2f} mm"


FINDINGS: tuple[Finding, ...] = (
    Finding("Table 5: every mean error negative (PD+G, PID, inverse dynamics)",
            lambda r: bool(np.all(_t5_means(r) < 0.0)),
            lambda r: f"means {_mm(_t5_means(r))} (paper -2.33 to -0.46 mm)"),
    Finding("Table 5: the three laws' RMS errors of one order (within x1.5 per slider)",
            lambda r: _t5_spread(r) < 1.5,
            lambda r: f"largest ratio {_t5_spread(r):.2f} (paper 1.43)"),
    Finding("Table 6: inverse dynamics tracks worse than Paden-Panja on every slider",
            lambda r: bool(np.all(_arr(r.table6, ID, "rms_m") > _arr(r.table6, PP, "rms_m"))),
            lambda r: "RMS ratio ID / Paden-Panja " + "/".join(
                f"{x:.1f}" for x in _arr(r.table6, ID, "rms_m") / _arr(r.table6, PP, "rms_m"))
            + " (paper 4.3/3.0/3.1)"),
    Finding("Table 6: every mean error negative, inverse dynamics' the larger on every slider",
            lambda r: bool(np.all(_arr(r.table6, ID, "mean_m") < 0.0)
                           and np.all(_arr(r.table6, PP, "mean_m") < 0.0)
                           and np.all(_arr(r.table6, ID, "mean_m")
                                      < _arr(r.table6, PP, "mean_m"))),
            lambda r: f"ID {_mm(_arr(r.table6, ID, 'mean_m'))}, Paden-Panja "
            f"{_mm(_arr(r.table6, PP, 'mean_m'))} (paper -2.39 to -1.45 and -0.61 to -0.57)"),
    Finding("Table 6: Paden-Panja's RMS of the paper's size (every slider within x1.5 of "
            "the paper's 0.75-0.99 mm)",
            lambda r: _within(_arr(r.table6, PP, "rms_m"), PAPER_PP_RMS),
            lambda r: _mm(_arr(r.table6, PP, "rms_m")).replace("+", "")),
    Finding("Table 6: inverse dynamics' RMS of the paper's size (every slider within x1.5 of "
            "the paper's 2.34-3.43 mm)",
            lambda r: _within(_arr(r.table6, ID, "rms_m"), PAPER_ID_RMS),
            lambda r: _mm(_arr(r.table6, ID, "rms_m")).replace("+", "")),
    Finding('Fig. 10: PID worse at every frequency, "a slope twice as big" (1.4-2.9, feasible '
            "points, 20 mm sines)",
            lambda r: bool(np.all(np.array(r.fig10["pid"]["rms_m"])
                                  > np.array(r.fig10["paden_panja"]["rms_m"]))
                           and 1.4 < r.fig10["feasible_slope_ratio"] < 2.9),
            lambda r: f"slope ratio {r.fig10['feasible_slope_ratio']:.1f}"),
)


def yes(flag: bool) -> str:
    return "yes" if flag else "no"


def ablation_table(rows: list[AblationRow]) -> str:
    """Table 6 (and the Table 5 and Fig. 10 figures) under each condition, paper beside."""
    head = ("| condition | ID mean [mm] | ID RMS [mm] | Paden-Panja mean [mm] | "
            "Paden-Panja RMS [mm] | RMS ratio ID / PP | Table 5 means [mm] | "
            "Fig. 10 slopes PID / PP [mm/Hz] |")
    lines = [head, "| --- |" + " ---: |" * 7]

    def trip(x) -> str:
        return " / ".join(f"{1e3 * v:.2f}" for v in x)

    lines.append(f"| **paper** (real robot) | {trip(PAPER_TABLE6[ID][0])} | "
                 f"{trip(PAPER_TABLE6[ID][1])} | {trip(PAPER_TABLE6[PP][0])} | "
                 f"{trip(PAPER_TABLE6[PP][1])} | "
                 + " / ".join(f"{a / b:.1f}" for a, b in zip(PAPER_TABLE6[ID][1],
                                                             PAPER_TABLE6[PP][1], strict=True))
                 + " | -2.33 to -0.46 | ratio about 2 |")
    for r in rows:
        ratio = _arr(r.table6, ID, "rms_m") / _arr(r.table6, PP, "rms_m")
        m5 = _t5_means(r)
        fail = f" (failures: {', '.join(r.failures)})" if r.failures else ""
        lines.append(
            f"| `{r.name}`{fail} | {trip(r.table6[ID]['mean_m'])} | {trip(r.table6[ID]['rms_m'])}"
            f" | {trip(r.table6[PP]['mean_m'])} | {trip(r.table6[PP]['rms_m'])} | "
            + " / ".join(f"{x:.1f}" for x in ratio)
            + f" | {1e3 * m5.min():+.2f} to {1e3 * m5.max():+.2f} | {_slopes(r.fig10)} |")
    return "\n".join(lines)


def _slopes(fig10: dict) -> str:
    """The feasible points' PID and Paden-Panja slopes, and their ratio when it means one."""
    pid = fig10["pid"]["feasible_slope_m_per_hz"]
    pp = fig10["paden_panja"]["feasible_slope_m_per_hz"]
    ratio = f"ratio {pid / pp:.1f}" if pp > 0.0 and pid / pp < 100 else \
        "ratio > 100" if pp > 0.0 else "Paden-Panja flat"
    return f"{1e3 * pid:.2f} / {1e3 * pp:.2f}, {ratio}"


def findings_by_condition(rows: list[AblationRow]) -> str:
    """Which condition reproduces which finding (computed by :data:`FINDINGS`)."""
    names = [r.name for r in rows]
    lines = ["| finding of the paper | " + " | ".join(f"`{n}`" for n in names) + " |",
             "| --- |" + " :---: |" * len(rows)]
    for f in FINDINGS:
        lines.append(f"| {f.text} | " + " | ".join(yes(f.holds(r)) for r in rows) + " |")
    return "\n".join(lines)


def ingredient_verdicts(rows: list[AblationRow]) -> list[str]:
    """Per finding, one sentence: whether the full paper_lab shows it, and which ingredients
    alone do (or the standard condition already does)."""
    by = {r.name: r for r in rows}
    none, full = by.get("none"), by.get("all")
    out = []
    for f in FINDINGS:
        alone = [i for i in INGREDIENTS if i in by and f.holds(by[i])]
        parts = [f"**{f.text}**:"]
        if none is not None and f.holds(none):
            parts.append("already on the kit's standard condition"
                         + (f" ({f.measured(none)})" if none else "") + ";")
        if full is not None:
            parts.append(f"with every ingredient {yes(f.holds(full))} ({f.measured(full)});")
        parts.append("alone: " + (", ".join(f"`{i}`" for i in alone) if alone
                                  else "no single ingredient") + ".")
        out.append(" ".join(parts))
    return out


__all__ = ["FINDINGS", "Finding", "ablation_table", "findings_by_condition",
           "ingredient_verdicts", "paper_table", "yes"]
