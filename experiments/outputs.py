"""Outputs of the evaluation harness: CSV, JSON, markdown tables (the columns of the paper's
Tables 5-6) and figures of the slider responses (as Figs. 8-9)."""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from experiments.harness import EpisodeResult, Task
from experiments.results_schema import EPISODES
from experiments.statistics import to_json


def table_rows(results: Iterable[EpisodeResult]) -> list[dict[str, Any]]:
    """One flat row per episode (CSV columns)."""
    rows = []
    for r in results:
        m = r.metrics
        row = {"policy": r.policy, "task": r.task, "seed": r.seed, "failure": m["failure"]}
        for i in range(3):
            row[f"mean_e{i}_m"] = m["mean_error_m"][i]
        for i in range(3):
            row[f"rms_e{i}_m"] = m["rms_error_m"][i]
        for key in ("max_error_m", "heave_rms_m", "roll_rms_rad", "pitch_rms_rad",
                    "saturation_fraction", "effort_rms_v"):
            row[key] = m[key]
        if "settling_time_s" in m:
            row["settling_time_max_s"] = max(m["settling_time_s"], default=math.nan)
            row["steady_state_error_max_m"] = max(m["steady_state_error_m"], default=math.nan)
        rows.append(row)
    return rows


def _finite_or_inf(value: Any) -> Any:
    """A metric for JSON: a float as :func:`~experiments.statistics.to_json` writes it
    (infinity, a step never settled, as ``"inf"``), lists element-wise, the rest as it is."""
    if isinstance(value, list):
        return [_finite_or_inf(v) for v in value]
    return to_json(value) if isinstance(value, float) else value


def episodes_document(results: Iterable[EpisodeResult]) -> dict[str, Any]:
    """``results.json``: the episodes and their metrics, schema
    :data:`~experiments.results_schema.EPISODES` (SI units in every key)."""
    return {"schema": EPISODES, "episodes": [
        {"policy": r.policy, "task": r.task, "seed": r.seed,
         "metrics": {k: _finite_or_inf(v) for k, v in r.metrics.items()},
         "wall_time_s": r.wall_time} for r in results]}


def markdown_table(results: Iterable[EpisodeResult], task: str) -> str:
    """Tables 5-6's columns (mean and RMS per slider, m) plus task-space RMS, for one task."""
    lines = ["| controller | mean e q1 | mean e q6 | mean e q8 | RMS q1 | RMS q6 | RMS q8 | "
             "heave RMS [mm] | roll / pitch RMS [deg] | effort RMS [V] | failure |",
             "| --- |" + " ---: |" * 9 + " --- |"]
    for r in results:
        if r.task != task:
            continue
        m = r.metrics
        mean, rms = m["mean_error_m"], m["rms_error_m"]
        lines.append(f"| {r.policy} | " + " | ".join(f"{x:.5f}" for x in mean + rms)
                     + f" | {1e3 * m['heave_rms_m']:.3f} | "
                     f"{math.degrees(m['roll_rms_rad']):.3f} / "
                     f"{math.degrees(m['pitch_rms_rad']):.3f} | {m['effort_rms_v']:.3f} | "
                     f"{m['failure'] or '-'} |")
    return "\n".join(lines)


def plot_joint_responses(results: Sequence[EpisodeResult], task: str, path: Path,
                         title: str | None = None,
                         labels: Mapping[str, str] | None = None) -> Path:
    """Per slider (the paper's q1, q6, q8) and controller, as Figs. 8-9: the measured
    position against the reference [m], under it the error ``q - q_d`` [mm] and the command
    [V]; PNG at ``path``, PDF and SVG beside it (:func:`prs3_env.figures.save`). ``title``:
    the figure's (default the task's name); ``labels``: the legend's names of the policies
    (default their own)."""
    from prs3_env import figures

    names = labels or {}
    chosen = [(names.get(r.policy, r.policy), r.trace) for r in results
              if r.task == task and r.trace is not None]
    ref = chosen[0][1]
    with figures.style():
        fig, axes = figures.subplots(3, 3, figsize=(13, 8), sharex=True,
                                     gridspec_kw={"height_ratios": [2, 1, 1]})
        for i in range(3):
            figures.reference_line(axes[0, i], ref.t, ref.q_ref[:, i])
            for policy, trace in chosen:
                axes[0, i].plot(trace.t, trace.q_measured[:, i], lw=0.9, label=policy)
                axes[1, i].plot(trace.t, 1e3 * (trace.q_measured[:, i] - trace.q_ref[:, i]),
                                lw=0.8)
                axes[2, i].plot(trace.t, trace.volts[:, i], lw=0.8)
            axes[0, i].set_title(f"slider {('q1', 'q6', 'q8')[i]}")
            axes[2, i].set_xlabel("time [s]")
        axes[0, 0].set_ylabel("slider position [m]")
        axes[1, 0].set_ylabel("error q - q_d [mm]")
        axes[2, 0].set_ylabel("command [V]")
        figures.legend_right(axes[0, 2])
        fig.suptitle(task if title is None else title)
        return figures.save(fig, path)


def write_outputs(results: Sequence[EpisodeResult], out_dir: str | Path,
                  tasks: Sequence[Task]) -> dict[str, Path]:
    """CSV, JSON, a markdown page and one PNG per task in ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows = table_rows(results)
    paths = {"csv": out / "results.csv", "json": out / "results.json",
             "markdown": out / "comparison.md"}
    with paths["csv"].open("w", newline="") as fh:
        columns: list[str] = []
        for r in rows:
            columns += [k for k in r if k not in columns]
        writer = csv.DictWriter(fh, fieldnames=columns, restval="")
        writer.writeheader()
        writer.writerows(rows)
    paths["json"].write_text(json.dumps(episodes_document(results), indent=1,
                                        allow_nan=False) + "\n")
    md = ["# Controller comparison on the virtual robot", ""]
    for task in tasks:
        png = plot_joint_responses(results, task.name, out / f"{task.name}.png")
        paths[task.name] = png
        md += [f"## {task.name}", "", f"Reference: {type(task.reference).__name__}, "
               f"{task.reference.duration:g} s; seed {task.seed}; plant "
               f"{asdict(task.perturbation) if task.perturbation else 'nominal'}.", "",
               "Errors `e = q - q_d` per slider (the paper's q1, q6, q8), in metres.", "",
               markdown_table(results, task.name), "", f"![{task.name}]({png.name})", ""]
    paths["markdown"].write_text("\n".join(md))
    return paths
