"""The tracking laws' error against their bandwidth: every law at the same (w, zeta), w swept.

    python -m experiments.gain_sweep [--conditions 8] [--out docs/results/gain_sweep]

Each of the five tracking laws (Table 3's passivity laws and Table 4's tracking inverse
dynamics, with and without integral action) runs at every bandwidth ``w`` of the tuning grid
(:data:`experiments.tuning.OMEGA_GRID`, 10-60 rad/s) at one damping ratio (the common zeta of
the comparison, Paden-Panja's tuned one), its gains mapped from (w, zeta) by
:func:`baselines.gains.derive_gains`, on the protocol's eval conditions and tracking
references. At one w every law has the same nominal stiffness and damping, so the curves
separate the laws' structures from their tuning. Each point is per reference (one episode per
condition); the drives' limits show as the fraction of periods with a saturated DAC channel
and as failures. Writes ``gain_sweep.json`` (every episode), ``gain_sweep.md`` (tables and
sentences computed from the JSON) and ``gain_sweep.png``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from baselines.registry import TRACKING
from experiments.comparison_report import REFERENCE_LAW, seed_of
from experiments.harness import run_comparison
from experiments.protocol import draw_conditions, references, tasks
from experiments.results_schema import GAIN_SWEEP as GAIN_SWEEP_SCHEMA
from experiments.statistics import (
    INTERVAL_LEGEND,
    Spread,
    fmt,
    from_json,
    median,
    paired_ratios,
    verdict,
)
from experiments.tuning import OMEGA_GRID, GainCandidate
from prs3_env import figures


def run(conditions: int = 8, random_references: int = 1, omegas: tuple[float, ...] = OMEGA_GRID,
        laws: tuple[str, ...] = TRACKING, workers: int | None = None) -> dict[str, Any]:
    """Every law at every w (at the common zeta) on the eval conditions x tracking references;
    the JSON document."""
    from experiments.robustness import common_gains

    omega_common, zeta = common_gains()
    conds = draw_conditions("eval", conditions)
    refs = references("eval", random_references, families=("tracking",))
    specs = [GainCandidate(law, w, zeta) for law in laws for w in omegas]
    start = time.perf_counter()
    results = run_comparison(specs, tasks(conds, refs), workers=workers, keep_traces=False,
                             progress=False)
    by_name = {s.__name__: s for s in specs}
    episodes = []
    for r in results:
        spec = by_name[r.policy]
        condition, reference = r.task.split("/", 1)
        m = r.metrics
        err = math.inf if m["failure"] else float(np.sqrt(np.mean(np.square(m["rms_error_m"]))))
        episodes.append({"law": spec.law, "omega": spec.omega, "zeta": spec.zeta,
                         "condition": condition, "reference": reference,
                         "failure": m["failure"],
                         "rms_joint_m": "inf" if err == math.inf else err,
                         "saturation_fraction": m["saturation_fraction"],
                         "effort_change_rms_v": m["effort_change_rms_v"]})
    return {"schema": GAIN_SWEEP_SCHEMA, "zeta": zeta, "omegas": list(omegas),
            "laws": list(laws), "common_omega": omega_common,
            "tuned": {law: _tuned(law) for law in laws},
            "conditions": [c.describe() for c in conds],
            "references": [r.name for r in refs], "episodes": episodes,
            "wall_time_s": time.perf_counter() - start}


def _tuned(law: str) -> dict[str, float]:
    from baselines.gains import gain_provenance

    p = gain_provenance(law)
    return {"omega": p["omega"], "zeta": p["zeta"]}


def _select(doc: dict[str, Any], law: str, omega: float, reference: str | None = None
            ) -> list[dict[str, Any]]:
    rows = [e for e in doc["episodes"] if e["law"] == law and e["omega"] == omega
            and (reference is None or e["reference"] == reference)]
    return sorted(rows, key=lambda e: (e["reference"], e["condition"]))


def point(doc: dict[str, Any], law: str, omega: float, reference: str) -> dict[str, Any]:
    """One point of the sweep: the law at w on one reference, over its conditions."""
    rows = _select(doc, law, omega, reference)
    err = np.array([from_json(e["rms_joint_m"]) for e in rows])
    ok = [e for e in rows if not e["failure"]]
    return {"spread": Spread.of(err, seed=seed_of(law, f"{omega:.6g}", reference)),
            "saturation": float(median([e["saturation_fraction"] for e in ok])) if ok
            else math.nan}


def paired_at(doc: dict[str, Any], law: str, other: str, omega: float) -> Spread:
    """``law``'s error over ``other``'s at the same w, per episode (all references)."""
    a, b = _select(doc, law, omega), _select(doc, other, omega)
    assert [(e["condition"], e["reference"]) for e in a] == \
        [(e["condition"], e["reference"]) for e in b]
    return Spread.of(paired_ratios([from_json(e["rms_joint_m"]) for e in a],
                                   [from_json(e["rms_joint_m"]) for e in b]),
                     seed=seed_of(law, other, f"{omega:.6g}"))


def page(doc: dict[str, Any], png_name: str = "gain_sweep.png") -> str:
    """The markdown page of a sweep document (tables and sentences computed from it)."""
    laws, omegas, refs = doc["laws"], doc["omegas"], doc["references"]
    n = len(doc["conditions"])
    lines = ["# The tracking laws against their bandwidth", "",
             f"Every tracking law at every w of the tuning grid, zeta = {doc['zeta']:g} (the "
             "comparison's common damping), gains from (w, zeta) by "
             "`baselines.gains.derive_gains`: at one w the laws have the same nominal "
             "stiffness and damping. RMS slider error [mm], median [95 % CI] over the "
             f"n = {n} eval conditions of each reference (`numpy.median`, failures +inf; "
             f"{INTERVAL_LEGEND}); `sat` marks a point whose median fraction of periods with a "
             "saturated DAC channel is above zero (the drives' limit). Command: `python -m "
             f"experiments.gain_sweep --conditions {n} --out docs/results/gain_sweep`.", ""]
    for ref in refs:
        lines += [f"## reference `{ref}` (n = {n} per cell)", "",
                  "| law | " + " | ".join(f"w = {w:.1f}" for w in omegas) + " |",
                  "| --- |" + " --- |" * len(omegas)]
        for law in laws:
            cells = []
            for w in omegas:
                pt = point(doc, law, w, ref)
                mark = " sat" if pt["saturation"] > 0 else ""
                cells.append(pt["spread"].text(1e3) + mark)
            lines.append(f"| {law} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += [f"## Against `{REFERENCE_LAW}` at the same w", "",
              f"Per episode (every condition x reference, n = {n * len(refs)}), the law's "
              f"error over `{REFERENCE_LAW}`'s at the same (w, zeta): median [95 % CI].", "",
              "| law | " + " | ".join(f"w = {w:.1f}" for w in omegas) + " |",
              "| --- |" + " --- |" * len(omegas)]
    for law in laws:
        if law == REFERENCE_LAW:
            continue
        lines.append(f"| {law} | " + " | ".join(
            paired_at(doc, law, REFERENCE_LAW, w).text(digits=3) for w in omegas) + " |")
    lines += ["", f"![error against w]({png_name})", "", findings(doc)]
    return "\n".join(lines)


def findings(doc: dict[str, Any]) -> str:
    """Sentences computed from the sweep's episodes."""
    laws, omegas, refs = doc["laws"], doc["omegas"], doc["references"]
    lines = ["## What it shows", ""]
    for law in laws:
        if law == REFERENCE_LAW:
            continue
        v = {w: verdict(paired_at(doc, law, REFERENCE_LAW, w)) for w in omegas}
        groups = {k: [f"{w:.1f}" for w in omegas if v[w] == k]
                  for k in ("lower", "indistinguishable", "higher")}
        lines.append(f"* **`{law}` against `{REFERENCE_LAW}` at equal w** (paired ratio's "
                     "interval): below 1 at w = " + (", ".join(groups["lower"]) or "none") +
                     "; above 1 at w = " + (", ".join(groups["higher"]) or "none") +
                     "; not distinguishable at w = " +
                     (", ".join(groups["indistinguishable"]) or "none") + " rad/s.")
    for ref in refs:
        best = []
        for law in laws:
            med = {w: point(doc, law, w, ref)["spread"].median for w in omegas}
            w_best = min(med, key=lambda w: (med[w], w))
            sat = [f"{w:.1f}" for w in omegas if point(doc, law, w, ref)["saturation"] > 0]
            best.append(f"`{law}` {fmt(med[w_best], 1e3)} mm at w = {w_best:.1f}" +
                        (f" (saturating from w = {sat[0]})" if sat else ""))
        lines.append(f"* **Lowest median error per law, `{ref}`**: " + "; ".join(best) + ".")
    return "\n".join(lines) + "\n"


def plot(doc: dict[str, Any], path: Path) -> Path:
    """Median error against w per law, one panel per reference, with the 95 % intervals as
    bars; open markers where the drives saturate, crosses where an episode failed; the tuned
    w of each law as a star (:mod:`prs3_env.figures`: PNG, PDF and SVG)."""
    with figures.style():
        fig, axes = figures.subplots(1, len(doc["references"]),
                                     figsize=(6.5 * len(doc["references"]), 6.0), squeeze=False)
        _draw_sweep(axes[0], doc)
        return figures.save(fig, path)


def _draw_sweep(axes: Any, doc: dict[str, Any]) -> None:
    refs, omegas = doc["references"], np.array(doc["omegas"])
    for ax, ref in zip(axes, refs, strict=True):
        for k, law in enumerate(doc["laws"]):
            c = figures.SERIES[k % len(figures.SERIES)]
            pts = [point(doc, law, w, ref) for w in omegas]
            med = np.array([p["spread"].median for p in pts]) * 1e3
            lo = np.array([p["spread"].median_ci.low for p in pts]) * 1e3
            hi = np.array([p["spread"].median_ci.high for p in pts]) * 1e3
            fin = np.isfinite(med) & np.isfinite(hi)
            ax.errorbar(omegas[fin], med[fin], yerr=[med[fin] - lo[fin], hi[fin] - med[fin]],
                        color=c, lw=1.2, capsize=2, label=law)
            sat = np.array([p["saturation"] > 0 for p in pts]) & fin
            ax.scatter(omegas[sat], med[sat], facecolors="white", edgecolors=c, zorder=4, s=30)
            failed = ~np.isfinite(med)
            if failed.any():
                ax.scatter(omegas[failed], [np.nanmax(med[fin]) * 1.5] * int(failed.sum()),
                           marker="x", color=c, zorder=4)
            tw = doc["tuned"][law]["omega"]
            j = int(np.argmin(np.abs(omegas - tw)))
            if fin[j]:
                ax.scatter([omegas[j]], [med[j]], marker="*", s=90, color=c, zorder=5)
        ax.axvline(doc["common_omega"], color="0.5", ls=":", lw=1)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(f"closed-loop bandwidth w [rad/s] (zeta = {doc['zeta']:g})")
        ax.set_ylabel("RMS slider error [mm], median over conditions")
        ax.set_title(f"{ref} (n = {len(doc['conditions'])} per point); star: tuned w; open: "
                     "saturating; x: failed", fontsize=8)
        ax.grid(alpha=0.3, which="both")
        figures.legend_below(ax, ncols=3)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--conditions", type=int, default=8, help="eval plants and loops")
    parser.add_argument("--references", type=int, default=1,
                        help="random eval tracking references beside the Fig. 7-like one")
    parser.add_argument("--out", default="results/gain_sweep",
                        help="output folder (default: %(default)s; the committed copy: "
                             "docs/results/gain_sweep)")
    parser.add_argument("--workers", type=int, default=None)
    args = parser.parse_args(argv)
    if args.conditions < 2:
        parser.error("--conditions must be at least 2 (a median over one plant is no spread)")
    doc = run(args.conditions, args.references, workers=args.workers)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "gain_sweep.json").write_text(json.dumps(doc, indent=1) + "\n")
    png = plot(doc, out / "gain_sweep.png")
    text = page(doc, png.name)
    (out / "gain_sweep.md").write_text(text)
    print(text)
    print(f"wrote {out} in {doc['wall_time_s']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
