"""Reproduce the paper's experiments on the virtual robot (Tables 5-6, Figs. 7-10), and explain
them with the paper's lab (``paper_lab``).

    python -m experiments.paper [--out docs/results]   (or: make paper)

writes ``results.md`` with every table (the paper's numbers beside the simulated ones) and the
figures as PNG in the output folder, and prints the paper_lab ablation. The paper prints
neither its references nor its gains, so the references are those of
``experiments/standard.py`` (of the figures' kind and scale) and the gains the tuned set of
``baselines/gains.toml`` (``prs3 tune``); see the page for where the numbers agree and why not.
The runs are in ``paper_runs.py`` (:func:`~experiments.paper_runs.run_all`), the figures in
``paper_figures.py``, the tables and finding tests in ``paper_prose.py``, the page's sections in
``paper_page.py``, the paper_lab scenario in ``paper_lab.py``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from experiments.paper_figures import draw_all
from experiments.paper_page import render
from experiments.paper_prose import ablation_table, findings_by_condition
from experiments.paper_runs import AblationRow, run_all
from experiments.results_schema import PAPER_LAB


def _ablation_json(rows: list[AblationRow]) -> dict[str, Any]:
    """``paper_lab.json`` (schema :data:`~experiments.results_schema.PAPER_LAB`): per condition
    of the ablation, Tables 5 and 6 (per law, the mean and RMS slider errors [m] per slider)
    and Fig. 10's slope ratios PID / Paden-Panja (dimensionless)."""
    return {"schema": PAPER_LAB, "conditions": [
        {"name": r.name, "description": r.description, "table5": r.table5, "table6": r.table6,
         "fig10_feasible_slope_ratio": r.fig10["feasible_slope_ratio"],
         "fig10_slope_ratio": r.fig10["slope_ratio"], "failures": r.failures} for r in rows]}


def reproduce(out_dir: str | Path = "results/paper", workers: int | None = None,
              progress: bool = False) -> Path:
    """Run every experiment (``workers`` processes; default one per core), draw the figures,
    write ``paper_lab.json`` and the results page ``results.md`` into ``out_dir``; returns the
    page's path. Prints the ablation's tables; ``progress``: each part's progress on stderr."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    runs = run_all(workers, progress=progress)
    figures = draw_all(runs, out)
    (out / "paper_lab.json").write_text(json.dumps(_ablation_json(runs.ablation), indent=1)
                                        + "\n")
    print(ablation_table(runs.ablation))
    print()
    print(findings_by_condition(runs.ablation))
    path = out / "results.md"
    path.write_text(render(runs, figures))
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="results/paper",
                        help="output folder (default: %(default)s; the committed copy: "
                             "docs/results)")
    parser.add_argument("--workers", type=int, default=None)
    args = parser.parse_args(argv)
    path = reproduce(args.out, args.workers, progress=True)
    print(f"wrote {path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
