"""The robustness comparison's page, computed from its stored episodes alone.

Everything here is a function of the comparison's JSON document (``robustness.json``, written
by :func:`experiments.robustness.report`): the episodes, the margins, the gain sets. The
markdown page, its "What it shows" sentences and its box plots are rendered from that document,
so that a test can load the committed JSON, recompute every statistic from its episodes and
find the committed page.

Statistics (:mod:`experiments.statistics`): summaries are **per reference** (one episode per
eval plant and loop), never a pool of references of different difficulty; across a task
family's references the page summarises a per-episode normalised error instead, the ratio of a
policy's RMS slider error to :data:`REFERENCE_LAW`'s at its tuned gains on the same plant, loop
and reference. Laws run twice: at their tuned gains and at one common (w, zeta) mapped onto
every law by :func:`baselines.gains.derive_gains`.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from experiments.results_schema import ROBUSTNESS, require
from experiments.statistics import (
    INTERVAL_LEGEND,
    Spread,
    fmt,
    from_json,
    median,
    paired_ratios,
    verdict,
)
from prs3_env import figures

#: The law every per-episode ratio is taken against (at its tuned gains): the paper's
#: reference passivity law, and the shipped agent's baseline.
REFERENCE_LAW = "paden_panja"
#: Gain labels of the episodes: a law at its tuned gains, at the common pair, or an agent.
TUNED, COMMON, AGENT = "tuned", "common", "agent"
FAMILY_ORDER = ("tracking", "point_to_point")
#: The per-episode figures an episode record holds (besides its labels).
METRICS = ("rms_joint_m", "heave_rms_m", "tilt_rms_rad", "effort_rms_v", "effort_change_rms_v",
           "saturation_fraction")


def seed_of(*labels: str) -> int:
    """A bootstrap seed fixed by what is summarised (not by the order of the table)."""
    return zlib.crc32("/".join(labels).encode()) % (2**31)


@dataclass(frozen=True)
class Episodes:
    """The stored episodes of a comparison document, with lookups."""

    rows: list[dict[str, Any]]

    @classmethod
    def of(cls, doc: dict[str, Any]) -> Episodes:
        return cls(doc["episodes"])

    def select(self, policy: str, gains: str, reference: str | None = None,
               family: str | None = None) -> list[int]:
        """Indices of the episodes of ``policy`` at ``gains`` on one reference or family,
        in (condition, reference) order."""
        idx = [k for k, e in enumerate(self.rows)
               if e["policy"] == policy and e["gains"] == gains
               and (reference is None or e["reference"] == reference)
               and (family is None or e["family"] == family)]
        return sorted(idx, key=lambda k: (self.rows[k]["reference"], self.rows[k]["condition"]))

    def values(self, idx: Sequence[int], metric: str = "rms_joint_m") -> np.ndarray:
        """A metric of the episodes ``idx``: an error metric is +inf for a failed episode."""
        return np.array([from_json(self.rows[k][metric]) for k in idx], dtype=float)

    def keyed(self, idx: Sequence[int]) -> dict[tuple[str, str], int]:
        return {(self.rows[k]["condition"], self.rows[k]["reference"]): k for k in idx}

    def policies(self) -> list[tuple[str, str]]:
        """(policy, gains) in the order they first appear."""
        return list(dict.fromkeys((e["policy"], e["gains"]) for e in self.rows))


@dataclass(frozen=True)
class Summary:
    """One policy at one gain set on one reference, over its episodes (one per condition)."""

    policy: str
    gains: str
    reference: str
    family: str
    episodes: list[int]
    rms_joint_m: Spread
    heave_rms_m: Spread
    tilt_rms_rad: Spread
    effort_v: float            # median RMS voltage of the completed episodes [V]
    chatter_v: float           # median RMS period-to-period voltage change, completed [V]
    saturation: float          # median fraction of periods with a saturated DAC channel

    @property
    def failures(self) -> int:
        return self.rms_joint_m.failures

    def to_dict(self) -> dict[str, Any]:
        return {"policy": self.policy, "gains": self.gains, "reference": self.reference,
                "family": self.family, "episodes": self.episodes,
                "rms_joint_m": self.rms_joint_m.to_dict(),
                "heave_rms_m": self.heave_rms_m.to_dict(),
                "tilt_rms_rad": self.tilt_rms_rad.to_dict(),
                "effort_rms_v_median_completed": self.effort_v,
                "effort_change_rms_v_median_completed": self.chatter_v,
                "saturation_fraction_median_completed": self.saturation}


def _completed_median(eps: Episodes, idx: list[int], metric: str) -> float:
    ok = [k for k in idx if not eps.rows[k]["failure"]]
    return float(median(eps.values(ok, metric))) if ok else math.nan


def summaries(doc: dict[str, Any]) -> list[Summary]:
    """Per policy, gain set and reference (the references in the document's order)."""
    eps = Episodes.of(doc)
    out = []
    for ref in doc["references"]:
        for policy, gains in eps.policies():
            idx = eps.select(policy, gains, reference=ref["name"])
            if not idx:
                continue
            s = seed_of(policy, gains, ref["name"])
            out.append(Summary(
                policy, gains, ref["name"], ref["family"], idx,
                Spread.of(eps.values(idx), seed=s), Spread.of(eps.values(idx, "heave_rms_m"), s),
                Spread.of(eps.values(idx, "tilt_rms_rad"), s),
                _completed_median(eps, idx, "effort_rms_v"),
                _completed_median(eps, idx, "effort_change_rms_v"),
                _completed_median(eps, idx, "saturation_fraction")))
    return out


def paired(eps: Episodes, a: tuple[str, str], b: tuple[str, str], family: str,
           ) -> tuple[Spread, list[tuple[int, int]]] | None:
    """``a``'s RMS slider error over ``b``'s, per episode (the same condition and reference)
    of a task family, summarised; with the (a, b) episode index pairs. None if they share no
    episode."""
    ka = eps.keyed(eps.select(*a, family=family))
    kb = eps.keyed(eps.select(*b, family=family))
    common = sorted(set(ka) & set(kb), key=lambda t: (t[1], t[0]))
    if not common:
        return None
    pairs = [(ka[t], kb[t]) for t in common]
    ratios = paired_ratios(eps.values([p[0] for p in pairs]), eps.values([p[1] for p in pairs]))
    return Spread.of(ratios, seed=seed_of(*a, *b, family)), pairs


@dataclass(frozen=True)
class Normalised:
    """A policy's per-episode ratio to :data:`REFERENCE_LAW` (tuned) over a task family."""

    policy: str
    gains: str
    family: str
    ratio: Spread
    pairs: list[tuple[int, int]]

    def to_dict(self) -> dict[str, Any]:
        return {"policy": self.policy, "gains": self.gains, "family": self.family,
                "statistic": f"ratio of the RMS slider error to {REFERENCE_LAW}'s at its tuned "
                             "gains on the same plant, loop and reference",
                "episode_pairs": [list(p) for p in self.pairs], "ratio": self.ratio.to_dict()}


def normalised(doc: dict[str, Any]) -> list[Normalised]:
    eps = Episodes.of(doc)
    out = []
    for family in FAMILY_ORDER:
        for pg in eps.policies():
            got = paired(eps, pg, (REFERENCE_LAW, TUNED), family)
            if got is not None:
                out.append(Normalised(pg[0], pg[1], family, *got))
    return out


# --- tables --------------------------------------------------------------------------------

def _gains_text(doc: dict[str, Any], policy: str) -> str:
    g = doc["tuned_gains"].get(policy)
    return "-" if g is None else f"{g['omega']:.1f}, {g['zeta']:g}"


def _margins(doc: dict[str, Any], policy: str) -> tuple[str, str]:
    d = doc["delay_margin_s"].get(policy)
    m = doc["model_margin"].get(policy)
    return (("-" if d is None else "< 0" if d < 0 else f"{1e3 * d:.1f}"),
            ("-" if m is None else f"x{m[0]:g}-x{m[1]:g}"))


def tables(doc: dict[str, Any], rows: list[Summary] | None = None,
           norms: list[Normalised] | None = None) -> str:
    """One table per reference (every law at its tuned gains beside the common gains), then
    one table per task family of the per-episode ratio to the reference law (``rows`` and
    ``norms``: the document's summaries, if already computed)."""
    common = doc["common_gains"]
    pair = f"w = {common['omega']:.2f} rad/s, zeta = {common['zeta']:g}"
    rows = summaries(doc) if rows is None else rows
    out = []
    for ref in doc["references"]:
        mine = [s for s in rows if s.reference == ref["name"]]
        if not mine:
            continue
        n = mine[0].rms_joint_m.n
        by = {(s.policy, s.gains): s for s in mine}
        tuned = [s for s in mine if s.gains != COMMON]
        out += [f"### {ref['family'].replace('_', ' ')}: reference `{ref['name']}` (n = {n} "
                f"episode{'s' if n > 1 else ''} per row: one per eval condition)", "",
                "| policy | tuned (w [rad/s], zeta) | RMS slider error [mm], tuned gains: median "
                f"[95 % CI], n = {n} | p90 [mm] | worst [mm] | failures | at common gains "
                f"({pair}): median [95 % CI] [mm] | p90 [mm] | failures | heave p90 [mm] | "
                "tilt p90 [deg] | effort median [V] | chatter median [V] | saturated median | "
                "delay margin [ms] | model margin |",
                "| --- | --- | --- | ---: | ---: | ---: | --- | ---: | ---: | ---: | ---: | ---: "
                "| ---: | ---: | ---: | --- |"]
        for s in sorted(tuned, key=lambda r: (r.failures, r.rms_joint_m.median)):
            c = by.get((s.policy, COMMON))
            d, m = _margins(doc, s.policy)
            out.append(
                f"| {s.policy} | {_gains_text(doc, s.policy)} | {s.rms_joint_m.text(1e3)} | "
                f"{fmt(s.rms_joint_m.p90, 1e3)} | {fmt(s.rms_joint_m.worst, 1e3)} | "
                f"{s.failures}/{n} | " + (
                    "-" if c is None else f"{c.rms_joint_m.text(1e3)}") + " | " + (
                    "-" if c is None else f"{fmt(c.rms_joint_m.p90, 1e3)}") + " | " + (
                    "-" if c is None else f"{c.failures}/{n}") +
                f" | {fmt(s.heave_rms_m.p90, 1e3)} | "
                f"{fmt(s.tilt_rms_rad.p90, 180.0 / math.pi, digits=3)} | "
                f"{s.effort_v:.3f} | {s.chatter_v:.3f} | {100 * s.saturation:.1f} % | {d} | "
                f"{m} |")
        out.append("")
    norms = normalised(doc) if norms is None else norms
    for family in FAMILY_ORDER:
        fam_norms = [r for r in norms if r.family == family]
        if not fam_norms:
            continue
        n = fam_norms[0].ratio.n
        by_n = {(r.policy, r.gains): r for r in fam_norms}
        out += [f"### {family.replace('_', ' ')}: error relative to `{REFERENCE_LAW}` (n = {n} "
                "episodes per row: every eval condition x reference of the family)", "",
                f"Per episode, the policy's RMS slider error over `{REFERENCE_LAW}`'s at its "
                "tuned gains on the same plant, loop and reference (a dimensionless ratio; "
                "below 1 is better).", "",
                f"| policy | ratio, tuned gains: median [95 % CI], n = {n} | p90 | worst | "
                f"ratio, common gains ({pair}): median [95 % CI] | p90 | worst |",
                "| --- | --- | ---: | ---: | --- | ---: | ---: |"]
        for r in sorted((r for r in fam_norms if r.gains != COMMON), key=lambda r: r.ratio.median):
            cn = by_n.get((r.policy, COMMON))
            out.append(f"| {r.policy} | {r.ratio.text(digits=3)} | {fmt(r.ratio.p90, digits=3)} "
                       f"| {fmt(r.ratio.worst, digits=3)} | " + (
                           "- | - | -" if cn is None else
                           f"{cn.ratio.text(digits=3)} | {fmt(cn.ratio.p90, digits=3)} | "
                           f"{fmt(cn.ratio.worst, digits=3)}") + " |")
        out.append("")
    return "\n".join(out)


# --- findings ------------------------------------------------------------------------------

def _ci(s: Spread, digits: int = 2, scale: float = 1.0) -> str:
    return s.text(scale, digits)


def _names(xs: Sequence[str]) -> str:
    return ", ".join(f"`{x}`" for x in xs) if xs else "none"


def findings(doc: dict[str, Any], rows: list[Summary] | None = None,
             norm_list: list[Normalised] | None = None) -> str:
    """What the tables show, in sentences computed from the episodes (every number here is a
    statistic of the stored episodes or a stored margin)."""
    eps = Episodes.of(doc)
    agents = set(doc["agents"])
    laws = [p for p, g in eps.policies() if g == TUNED]
    has_common = any(g == COMMON for _, g in eps.policies())
    rows = summaries(doc) if rows is None else rows
    norm_list = normalised(doc) if norm_list is None else norm_list
    norms = {(r.policy, r.gains, r.family): r for r in norm_list}
    lines = ["## What it shows", "",
             "Every sentence below is computed from the episodes in `robustness.json` "
             "(`tests/test_comparison_report.py` recomputes it); a paired ratio is a "
             "policy's error over another's on the same episodes, its median with its 95 % "
             "interval.", ""]
    for family in FAMILY_ORDER:
        fam_laws = [p for p in laws if (p, TUNED, family) in norms]
        if not fam_laws:
            continue
        fam = family.replace("_", " ")
        for gains in (TUNED, COMMON) if has_common else (TUNED,):
            ok = [p for p in fam_laws if (p, gains, family) in norms
                  and norms[(p, gains, family)].ratio.failures == 0]
            if not ok:
                continue
            ranked = sorted(ok, key=lambda p: norms[(p, gains, family)].ratio.median)
            best = ranked[0]
            tied = []
            for p in ranked[1:]:
                got = paired(eps, (p, gains), (best, gains), family)
                if got is not None and verdict(got[0]) == "indistinguishable":
                    tied.append(p)
            label = "tuned gains" if gains == TUNED else "common gains"
            lines.append(
                f"* **Accuracy, {fam}, {label}**: ranked by the median ratio to "
                f"`{REFERENCE_LAW}` (tuned): " + " < ".join(
                    f"`{p}` {norms[(p, gains, family)].ratio.median:.2f}" for p in ranked) +
                f". Paired against the best, `{best}`, on the same episodes, not "
                f"distinguishable (interval of the ratio contains 1): {_names(tied)}.")
        if has_common:
            both, tuned_only, common_only = [], [], []
            for p in fam_laws:
                if p == REFERENCE_LAW or (p, COMMON, family) not in norms:
                    continue
                vt = verdict(norms[(p, TUNED, family)].ratio)
                vc = verdict(norms[(p, COMMON, family)].ratio)
                if vt == vc and vt != "indistinguishable":
                    both.append(f"`{p}` {vt}")
                elif vt != "indistinguishable" and vt != vc:
                    tuned_only.append(f"`{p}` {vt}")
                if vc != "indistinguishable" and vt != vc:
                    common_only.append(f"`{p}` {vc}")
            lines.append(
                f"* **Against `{REFERENCE_LAW}`, {fam}** (error ratio's interval entirely "
                "below 1: lower; above: higher): at both gain sets, "
                + (", ".join(both) or "none") + "; only at tuned gains, "
                + (", ".join(tuned_only) or "none") + "; only at common gains, "
                + (", ".join(common_only) or "none") + ".")
        for ref in doc["references"]:
            if ref["family"] != family:
                continue
            rs = [s for s in rows if s.reference == ref["name"] and s.gains == TUNED]
            if rs:
                calm = min(rs, key=lambda s: s.chatter_v)
                lines.append(f"* **Effort, `{ref['name']}`**: the calmest command is "
                             f"`{calm.policy}`'s ({calm.chatter_v:.3f} V median RMS "
                             "period-to-period change).")
    id_pp = [(g, paired(eps, ("inverse_dynamics_tracking", g), (REFERENCE_LAW, TUNED),
                        "tracking")) for g in (TUNED, COMMON)]
    parts = []
    for g, got in id_pp:
        if got is None:
            continue
        r = got[0]
        v = verdict(r)
        word = ("Paden-Panja ahead, as in the paper" if v == "higher" else
                "inverse dynamics ahead" if v == "lower" else "not distinguishable")
        parts.append(f"at {'its tuned' if g == TUNED else 'the common'} gains "
                     f"{_ci(r)} ({word})")
    if parts:
        lines.append("* **The paper's tracking ranking** (Table 6: Paden-Panja about 3x ahead "
                     "of inverse dynamics): inverse dynamics' error over Paden-Panja's (tuned), "
                     "paired per episode, " + "; ".join(parts) + ".")
    delays = {k: v for k, v in doc["delay_margin_s"].items() if k not in agents}
    if delays:
        top = max(delays.values())
        least = min(delays, key=lambda k: delays[k])
        lines.append(f"* **Robustness to loop delay** (tuned gains): "
                     f"{_names([k for k, v in delays.items() if v == top])} ({1e3 * top:.1f} ms "
                     f"of total delay); the least, `{least}` ({1e3 * delays[least]:.1f} ms).")
    models = doc["model_margin"]
    if models:
        widest = max(models, key=lambda k: models[k][1] / models[k][0])
        narrowest = min(models, key=lambda k: models[k][1] / models[k][0])
        lines.append(f"* **Robustness to model error** (tuned gains): `{widest}` stands its "
                     f"model's every parameter scaled x{models[widest][0]:g}-"
                     f"x{models[widest][1]:g}; `{narrowest}` only x{models[narrowest][0]:g}-"
                     f"x{models[narrowest][1]:g}.")
    for agent in doc["agents"]:
        for family in FAMILY_ORDER:
            got = paired(eps, (agent, AGENT), (REFERENCE_LAW, TUNED), family)
            if got is None:
                continue
            r = got[0]
            per_ref = []
            for ref in doc["references"]:
                if ref["family"] != family:
                    continue
                a = next((s for s in rows if s.policy == agent and s.reference == ref["name"]),
                         None)
                b = next((s for s in rows if s.policy == REFERENCE_LAW and s.gains == TUNED
                          and s.reference == ref["name"]), None)
                if a is not None and b is not None:
                    per_ref.append(f"`{ref['name']}` {_ci(a.rms_joint_m, scale=1e3)} mm "
                                   f"against {_ci(b.rms_joint_m, scale=1e3)} mm, chatter "
                                   f"{a.chatter_v:.3f} V against {b.chatter_v:.3f} V")
            lines.append(
                f"* **`{agent}`, {family.replace('_', ' ')}**: {r.failures} failures in "
                f"{r.n} episodes; its error over `{REFERENCE_LAW}`'s, paired per episode: "
                f"median {_ci(r)}, worst {fmt(r.worst)}; median per reference: "
                + "; ".join(per_ref) + ".")
        if agent in doc["delay_margin_s"]:
            lines.append(f"  Its delay margin: {1e3 * doc['delay_margin_s'][agent]:.1f} ms "
                         f"(`{REFERENCE_LAW}`: "
                         f"{1e3 * doc['delay_margin_s'].get(REFERENCE_LAW, math.nan):.1f} ms).")
    return "\n".join(lines) + "\n"


# --- plot ----------------------------------------------------------------------------------

def box_plot(doc: dict[str, Any], path: Path) -> Path:
    """Per reference, a panel of the RMS slider error per policy: boxes (median, quartiles,
    whiskers to the extremes) with every episode drawn over them as a jittered point; a law's
    tuned gains in blue, the common gains in orange; failures as vermillion crosses at the
    right (:mod:`prs3_env.figures`: PNG, PDF and SVG)."""
    with figures.style():
        return _box_plot(doc, path)


def _box_plot(doc: dict[str, Any], path: Path) -> Path:
    from matplotlib.ticker import FormatStrFormatter, LogLocator

    tuned_colour, common_colour = figures.OKABE_ITO["blue"], figures.OKABE_ITO["orange"]
    fail_colour = figures.OKABE_ITO["vermillion"]
    eps = Episodes.of(doc)
    refs = doc["references"]
    order = [pg for pg in eps.policies() if pg[1] != COMMON]
    rows_of = []
    for p, g in order:
        rows_of.append((p, g))
        if (p, COMMON) in eps.policies():
            rows_of.append((p, COMMON))
    ncol = 2
    nrow = math.ceil(len(refs) / ncol)
    fig, axes = figures.subplots(nrow, ncol,
                                 figsize=(7.5 * ncol, 0.32 * len(rows_of) * nrow + 1.5),
                                 squeeze=False)
    rng = np.random.default_rng(0)
    for ax, ref in zip(axes.ravel(), refs, strict=False):
        data, labels, colours, fails = [], [], [], []
        for p, g in rows_of:
            vals = eps.values(eps.select(p, g, reference=ref["name"])) * 1e3
            data.append(vals[np.isfinite(vals)])
            fails.append(int(np.sum(~np.isfinite(vals))))
            labels.append(p if g != COMMON else f"{p} (common)")
            colours.append(common_colour if g == COMMON else tuned_colour)
        finite = [d for d in data if len(d)]
        top = max((float(np.max(d)) for d in finite), default=1.0)
        pos = np.arange(1, len(data) + 1)
        bp = ax.boxplot([d if len(d) else [np.nan] for d in data], positions=pos,
                        orientation="horizontal", whis=(0, 100), widths=0.6,
                        showfliers=False, patch_artist=True)
        for patch, c in zip(bp["boxes"], colours, strict=True):
            patch.set(facecolor="none", edgecolor=c)
        for k, (d, c) in enumerate(zip(data, colours, strict=True)):
            ax.scatter(d, pos[k] + rng.uniform(-0.22, 0.22, len(d)), s=9, color=c,
                       alpha=0.7, zorder=3)
            if fails[k]:
                ax.plot([top * 1.6], [pos[k]], "x", color=fail_colour)
                ax.annotate(f"{fails[k]} failed", (top * 1.6, pos[k]), fontsize=7)
        ax.set_yticks(pos, labels, fontsize=7)
        ax.invert_yaxis()
        ax.set_xscale("log")
        # labels on the decades and at 2 and 5 in between: a label on every minor tick
        # collides with its neighbours near the decade's end
        ax.xaxis.set_major_formatter(FormatStrFormatter("%g"))
        ax.xaxis.set_minor_locator(LogLocator(subs=(2.0, 5.0)))
        ax.xaxis.set_minor_formatter(FormatStrFormatter("%g"))
        ax.tick_params(axis="x", which="minor", labelsize=6)
        ax.set_xlabel("RMS slider error [mm] (log scale), one point per episode")
        n = len(data[0]) if data else 0
        ax.set_title(f"{ref['family'].replace('_', ' ')}: {ref['name']} (n = {n} per row)")
        ax.grid(False, axis="y")
    for ax in axes.ravel()[len(refs):]:
        ax.axis("off")
    fig.suptitle("The robustness protocol per reference: blue tuned gains, orange the common "
                 f"(w = {doc['common_gains']['omega']:.2f} rad/s, zeta = "
                 f"{doc['common_gains']['zeta']:g})")
    return figures.save(fig, path)


# --- page ----------------------------------------------------------------------------------

def page(doc: dict[str, Any], png_name: str = "robustness.png",
         rows: list[Summary] | None = None, norms: list[Normalised] | None = None) -> str:
    """The markdown page of a comparison document (schema
    :data:`~experiments.results_schema.ROBUSTNESS`; another is refused by
    :func:`~experiments.results_schema.require`, an older one with how to upgrade it)."""
    require(doc, ROBUSTNESS)
    common = doc["common_gains"]
    rows = summaries(doc) if rows is None else rows
    norms = normalised(doc) if norms is None else norms
    cond_rows = "\n".join(
        f"| {c['name']} | {c['seed']} | {c['payload_kg']:.2f} | {c['friction_scale']:.2f} | "
        f"{c['gain_scale']:.3f} | {1e3 * c['compute_delay_s']:.2f} | "
        f"{c['sensor_noise_counts']:.2f} |" for c in doc["conditions"])
    return "\n".join([
        "# The robustness protocol", "",
        "Every policy on every eval plant x reference (`experiments/protocol.py`: the "
        "distribution, the disjoint train and eval sets); errors are the encoders' RMS slider "
        "errors (root mean square over the three sliders), heave and tilt the true platform's; "
        "a failed episode counts as an infinite error. Each table is **one reference**: its "
        "rows summarise one episode per eval condition (the median is `numpy.median`, the p90 "
        "the linearly interpolated 90th percentile, both with failures as +inf). Across a "
        "family's references only the per-episode ratio to "
        f"`{REFERENCE_LAW}` (tuned) is pooled. {INTERVAL_LEGEND}. Effort, chatter and "
        "saturation: medians over the completed episodes.", "",
        f"Every law runs twice: at its **tuned** gains (`baselines/gains.toml`, "
        f"[controllers.md](../controllers.md#gains-one-rule-one-procedure)) and at the "
        f"**common** pair w = {common['omega']:.2f} rad/s, zeta = {common['zeta']:g} "
        f"({common['why']}), mapped onto each law by `baselines.gains.derive_gains`, so that "
        "at common gains every law has the same nominal stiffness and damping and what differs "
        "is its structure. Delay margin (tuned gains): the largest total loop delay "
        "(computation delay plus whole periods) up to which the law stays stable on the "
        "nominal plant; model margin: the range of factors on every parameter of its model "
        "over which it does.", "",
        tables(doc, rows, norms), f"![every episode over its box, per reference]({png_name})",
        "", findings(doc, rows, norms), "",
        "## The eval conditions", "",
        "| condition | seed | payload [kg] | friction | gain | delay [ms] | noise [counts] |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: |", cond_rows, "",
        "References: " + ", ".join(f"`{r['name']}` ({r['family']})" for r in doc["references"])
        + ".", ""])


def document_summaries(doc: dict[str, Any]) -> dict[str, Any]:
    """The summaries stored beside the episodes in the JSON (what the page shows)."""
    return summaries_json(summaries(doc), normalised(doc))


def summaries_json(rows: list[Summary], norms: list[Normalised]) -> dict[str, Any]:
    """The JSON form of :func:`summaries` and :func:`normalised` (:func:`document_summaries`
    for summaries already computed)."""
    return {"summaries": [s.to_dict() for s in rows], "normalised": [r.to_dict() for r in norms]}
