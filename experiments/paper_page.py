"""The page of ``make paper`` (``docs/results/results.md``): each section a function of the
measured runs (``experiments/paper_runs.py``) and the figures drawn from them
(``experiments/paper_figures.py``); the tables and finding tests it quotes are in
``experiments/paper_prose.py``.

Every sentence that compares with the paper is computed from the measured numbers: the page
states what it measured, not what it expected. :func:`render` assembles the sections in order.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from baselines.gains import load_gains
from experiments.harness import EpisodeResult
from experiments.outputs import markdown_table
from experiments.paper_figures import PaperFigures
from experiments.paper_lab import KIT_VELOCITY_CUTOFF_HZ, PAPER_COMPUTE_DELAY, PAYLOAD_KG
from experiments.paper_prose import (
    FINDINGS,
    ablation_table,
    findings_by_condition,
    ingredient_verdicts,
    paper_table,
    yes,
)
from experiments.paper_runs import (
    LABELS,
    MAINS_230_BUS_VOLTAGE,
    PAPER_TABLE5,
    PAPER_TABLE6,
    SCRATCH_LOAD_N,
    SCRATCH_MASS_SCALE,
    PaperRuns,
)
from prs3_env.identification.physical import linear_equivalent
from prs3_env.robot.dynamics import DynamicModel
from prs3_env.robot.params import RobotParams
from prs3_env.sim.plant import DEFAULT_COMPUTE_DELAY

SLIDERS = ("q1", "q6", "q8")


def _rms(r: EpisodeResult) -> NDArray:
    return np.array(r.metrics["rms_error_m"])


def _mean(r: EpisodeResult) -> NDArray:
    return np.array(r.metrics["mean_error_m"])


# --- the facts several sections quote ----------------------------------------------------------

@dataclass(frozen=True)
class Table5Facts:
    """Table 5's comparable part: the largest ratio between the three laws' RMS errors on a
    slider (sim and paper), the law with the smallest RMS per slider (``best_text``; the
    sliders where paper and sim agree in ``same_best``), the simulated means [m] (law x
    slider) and the paper's largest mean's size [m]."""

    spread_sim: float
    spread_paper: float
    same_best: list[str]
    best_text: str
    means: NDArray
    paper_mean: float


def table5_facts(runs: PaperRuns) -> Table5Facts:
    by = {r.policy: r for r in runs.table5}
    names = list(PAPER_TABLE5)
    best_paper = [min(names, key=lambda n: PAPER_TABLE5[n][1][i]) for i in range(3)]
    best_sim = [min(names, key=lambda n: _rms(by[n])[i]) for i in range(3)]
    spread_paper = max(max(PAPER_TABLE5[n][1][i] for n in names)
                       / min(PAPER_TABLE5[n][1][i] for n in names) for i in range(3))
    spread_sim = max(max(_rms(by[n])[i] for n in names) / min(_rms(by[n])[i] for n in names)
                     for i in range(3))
    best_text = "; ".join(
        f"{SLIDERS[i]}: paper {LABELS[best_paper[i]]}, sim {LABELS[best_sim[i]]}"
        for i in range(3))
    return Table5Facts(spread_sim, spread_paper,
                       [SLIDERS[i] for i in range(3) if best_paper[i] == best_sim[i]],
                       best_text, np.array([_mean(by[n]) for n in names]),
                       max(abs(x) for n in names for x in PAPER_TABLE5[n][0]))


@dataclass(frozen=True)
class Table6Facts:
    """Table 6's comparable part: inverse dynamics' RMS over Paden-Panja's per slider (sim and
    paper), Paden-Panja's RMS [m], and the printed law's metrics."""

    id_over_pp_sim: NDArray
    id_over_pp_paper: NDArray
    pp_rms: NDArray
    printed: dict[str, Any]


def table6_facts(runs: PaperRuns) -> Table6Facts:
    by = {r.policy: r for r in runs.table6}
    paper = (np.array(PAPER_TABLE6["inverse_dynamics_tracking"][1])
             / np.array(PAPER_TABLE6["paden_panja"][1]))
    return Table6Facts(_rms(by["inverse_dynamics_tracking"]) / _rms(by["paden_panja"]), paper,
                       _rms(by["paden_panja"]), runs.printed.metrics)


@dataclass(frozen=True)
class ModelFacts:
    """The controllers' models at home: the bundled model's gravity [N] and its error against
    the as-built truth's [N]; the rigid-body model's mass matrix as eigenvalues of
    ``M_full^-1 M_rigid``, its diagonal [kg] and gravity [N]; the truth's gravity [N]; the
    bundled model's reflected rotor inertia per slider [kg]."""

    weight: NDArray
    gravity_error: NDArray
    mass_ratio: NDArray
    rigid_diag: NDArray
    gravity_rigid: NDArray
    gravity_truth: NDArray
    rotor: NDArray


def model_facts(params: RobotParams, plant: RobotParams) -> ModelFacts:
    from experiments.paper_lab import rigid_body_model

    full = DynamicModel.default()
    truth = DynamicModel(params, full.base, full.base.of(linear_equivalent(plant, params)),
                         None, "as-built truth")
    rigid = rigid_body_model()
    q = np.full(3, params.home_slider_position)
    weight = full.gravity(q)
    ratio = np.sort(np.linalg.eigvals(np.linalg.solve(full.mass_matrix(q),
                                                      rigid.mass_matrix(q))).real)
    rotor = np.array([full.values[full.base.names.index(f"drive{i}.armature")]
                      for i in range(3)])
    return ModelFacts(weight, np.abs(weight - truth.gravity(q)), ratio,
                      np.diag(rigid.mass_matrix(q)), rigid.gravity(q), truth.gravity(q), rotor)


def closest_to_two(sweep: dict[float, dict[str, Any]]) -> float:
    """The amplitude [m] whose ratio of slopes over all ten points is nearest 2 (in log)."""
    return min(sweep, key=lambda a: abs(math.log(max(sweep[a]["slope_ratio"], 1e-9) / 2.0)))


def _feasible_count(d: dict) -> str:
    return f"{sum(d['feasible'])} of {len(d['feasible'])}"


def _cutoff_label(hz: float) -> str:
    return "plain backward difference (no filter)" if math.isinf(hz) else f"{hz:.0f} Hz filter"


def velocity_lag_s(params: RobotParams, cutoff_hz: float = KIT_VELOCITY_CUTOFF_HZ) -> float:
    """The velocity estimate's lag [s]: half a period for the backward difference and
    ``a / (1 - a)`` periods for the first-order filter, ``a = exp(-2 pi f_c dt)``."""
    alpha = math.exp(-2.0 * math.pi * cutoff_hz * params.control_period)
    return params.control_period * (0.5 + alpha / (1.0 - alpha))


# --- the sections, in the page's order ---------------------------------------------------------

def header(runs: PaperRuns) -> str:
    elapsed = runs.elapsed_s
    return f"""# The paper's experiments on the virtual robot

Made by `python -m experiments.paper` (`make paper`) in {elapsed:.0f} s; every number below is
measured on this kit's virtual robot **as built** (`upv_3prs_as_built.toml`: per-leg scatter in
geometry, masses, friction and drive gains; Stribeck friction; drives with their speed and
current limits; the DAC written {1e3 * DEFAULT_COMPUTE_DELAY:.0f} ms after the encoders are
sampled, the kit's pessimistic default, where the paper measured a mean under
{1e3 * PAPER_COMPUTE_DELAY:.0f} ms, which the paper_lab condition below uses), controlled with
the model identified from that robot's logs (`DynamicModel.default()`, whose force error against the
robot's truth is in [model_error.md](model_error.md)) and the tuned gains of
`baselines/gains.toml` (`prs3 tune`: one procedure for every law, [robustness.md](robustness.md)).
The paper's numbers come from the real prototype.

What differs by construction: the paper prints neither its references (step sizes, sine
amplitudes and frequencies) nor its gains, nor any geometry, mass or friction of the robot; the
kit's robot file holds estimates. The references here (`experiments/standard.py`) are of the
figures' kind and scale: a point-to-point sequence of 30 mm and 0.1 rad steps, and a combined
heave (30 mm, 2 s), roll (0.1 rad, 1.5 s) and pitch (0.1 rad, 1.7 s) motion. Absolute errors
therefore cannot match; the orderings and ratios are the comparable part."""


def findings(runs: PaperRuns, t5: Table5Facts, t6: Table6Facts) -> list[tuple[str, str, str]]:
    """The paper's findings on the standard condition: (finding, reproduced?, measured)."""
    f10, sweep = runs.fig10, runs.sweep
    ratio = f10["slope_ratio"]
    pid_worse = all(a > b for a, b in zip(f10["pid"]["rms_m"], f10["paden_panja"]["rms_m"],
                                          strict=True))
    closest = closest_to_two(sweep)
    return [
        ("Table 5: PD+G, PID and inverse dynamics of one order, set by the transients after "
         "each step",
         yes(t5.spread_sim < 1.5),
         f"largest ratio between the three RMS errors on a slider: {t5.spread_sim:.2f} "
         f"(paper {t5.spread_paper:.2f})"),
        ("Table 5: the smallest RMS error per slider",
         "on " + (", ".join(t5.same_best) if t5.same_best else "no slider"),
         t5.best_text),
        ("Table 5: every mean error negative, the robot below its set points",
         yes(bool(np.all(t5.means < 0)) and float(np.max(np.abs(t5.means)))
             > 0.3 * t5.paper_mean),
         f"sim means {1e3 * t5.means.min():+.2f} to {1e3 * t5.means.max():+.2f} mm; paper -0.46 "
         f"to -2.33 mm"),
        ("Table 6: Paden-Panja tracks better than inverse dynamics",
         yes(bool(np.all(t6.id_over_pp_sim > 1.0))),
         f"inverse dynamics / Paden-Panja RMS {t6.id_over_pp_sim.min():.2f}-"
         f"{t6.id_over_pp_sim.max():.2f} (paper {t6.id_over_pp_paper.min():.1f}-"
         f"{t6.id_over_pp_paper.max():.1f})"),
        ("Table 6: Paden-Panja within a millimetre",
         yes(bool(np.all(t6.pp_rms < 1e-3))),
         f"{1e3 * t6.pp_rms.min():.2f}-{1e3 * t6.pp_rms.max():.2f} mm (paper 0.75-0.99 mm)"),
        ("Fig. 10: the point-to-point PID worse at every frequency, its error steeper",
         yes(pid_worse and ratio > 1.0), f"slope ratio {ratio:.1f} at 20 mm (every point "
         f"within the drives' limits)" if all(f10["feasible"]) else
         f"slope ratio {f10['feasible_slope_ratio']:.1f} at 20 mm over the feasible points"),
        ('Fig. 10: "a slope that is twice as big", on references the drives can follow',
         ", ".join(f"at {1e3 * a:.0f} mm" for a in sweep
                   if 1.4 < sweep[a]["feasible_slope_ratio"] < 2.9) or "no",
         "over the feasible points: " + ", ".join(
             f"{1e3 * a:.0f} mm: " + (f"{sweep[a]['feasible_slope_ratio']:.1f}"
                                      if sweep[a]["feasible_slope_ratio"] < 100 else "> 100")
             for a in sweep)
         + f"; over all ten at {1e3 * closest:.0f} mm: {sweep[closest]['slope_ratio']:.1f}"),
    ]


def findings_section(runs: PaperRuns, t5: Table5Facts, t6: Table6Facts) -> str:
    rows = "\n".join(f"| {a} | {b} | {c} |" for a, b, c in findings(runs, t5, t6))
    return f"""## The paper's findings on this plant

| finding of the paper | reproduced? | measured |
| --- | --- | --- |
{rows}"""


def _ingredients(params: RobotParams, model: ModelFacts) -> str:
    rigid_text = (
        "identified from the same logs as the bundled model with the drive parameters held at "
        "zero (`prs3_env/models/upv_3prs_rigid_body.json`): its mass matrix at home is "
        f"{model.mass_ratio.min():.3f}-{model.mass_ratio.max():.3f} of the bundled "
        f"model's (which holds {model.rotor.min():.1f}-{model.rotor.max():.1f} kg of "
        "reflected rotor inertia per slider), its gravity "
        f"{', '.join(f'{g:.1f}' for g in model.gravity_rigid)} N where the truth's is "
        f"{', '.join(f'{g:.1f}' for g in model.gravity_truth)} N: without friction in its "
        "structure the fit lowers the gravity")
    return "\n".join([
        "| ingredient | the paper's lab | the kit's standard | size and source |",
        "| --- | --- | --- | --- |",
        "| `rigid_body_model` | the controller's model is Eqs. 11-12, rigid bodies only | the "
        f"bundled identified model, rotor inertia and friction included | {rigid_text} |",
        "| `payload` | a load on the platform the model does not contain | none | "
        f"{PAYLOAD_KG:.1f} kg, `estimate` in `upv_3prs_paper_lab.toml` (the upper end of the "
        f"kit's documented payload range, 0-2 kg): about {PAYLOAD_KG * params.gravity / 3:.1f} "
        "N down on each slider |",
        f"| `loop_timing` | DAC written under {1e3 * PAPER_COMPUTE_DELAY:.0f} ms after the "
        f"sample | {1e3 * DEFAULT_COMPUTE_DELAY:.0f} ms | {1e3 * PAPER_COMPUTE_DELAY:.0f} ms, "
        "`paper` (sec. 4.3: mean execution time \"less than 4 ms\") |",
        "| `velocity_estimator` | the paper names no filter: a plain backward difference of "
        f"the encoder positions | {KIT_VELOCITY_CUTOFF_HZ:.0f} Hz first-order filter on the "
        "difference | `velocity_cutoff_hz=inf` |"])


def _rotor_text(params: RobotParams, model: ModelFacts) -> str:
    m_rb = float(np.mean(model.rigid_diag))
    r2 = params.screw_ratio ** 2
    j_low, j_high = params.meta["rotor_inertia"].range or (math.nan, math.nan)
    j_needed = m_rb * (1.0 / SCRATCH_MASS_SCALE - 1.0) / r2
    return (
        f"On this robot file the rigid bodies put {m_rb:.1f} kg on each slider and the drive "
        f"{params.reflected_inertia:.1f} kg of reflected rotor inertia (`rotor_inertia` "
        f"{params.rotor_inertia:.1e} kg m^2, an estimate in [{j_low:.0e}, {j_high:.0e}]), so a "
        f"rigid-body model holds {model.mass_ratio.min():.2f}-"
        f"{model.mass_ratio.max():.2f} of M and makes the inverse-dynamics laws "
        f"{1.0 / math.sqrt(float(np.mean(model.mass_ratio))):.1f} times slower than their "
        "gains say. The scratch's model of "
        f"{SCRATCH_MASS_SCALE} M would be a rigid-body model's on a robot whose rotor reflects "
        f"{m_rb * (1.0 / SCRATCH_MASS_SCALE - 1.0):.1f} kg (`rotor_inertia` {j_needed:.1e} kg "
        "m^2" + (", inside the estimate's range" if j_low <= j_needed <= j_high else
                 ", outside the estimate's range") + "): the paper does not print its rotor "
        "inertia, so the size of its inverse-dynamics error is not determined by its text.")


def lab_section(runs: PaperRuns, model: ModelFacts) -> str:
    rows = runs.ablation
    none_row = next(r for r in rows if r.name == "none")
    ranking, bias = FINDINGS[2].holds(none_row), FINDINGS[3].holds(none_row)
    standard_text = (
        f"On the kit's standard condition the paper's Table 6 ranking "
        f"{'appears' if ranking else 'does not appear'} ({FINDINGS[2].measured(none_row)}) and "
        f"its negative means {'appear' if bias else 'do not'} ({FINDINGS[3].measured(none_row)}).")
    verdicts = "\n".join(f"- {v}" for v in ingredient_verdicts(rows))
    return f"""## The paper's lab (`paper_lab`): Table 6 ingredient by ingredient

{standard_text}
`experiments/paper_lab.py` names the conditions of the paper's lab that the kit's standard
condition does not have, each argued from the paper or from physics
([simulation.md](../simulation.md#the-papers-lab-paper_lab)) and switchable:

{_ingredients(runs.params, model)}

Measured (`python -m experiments.paper`; the same references, gains and robot as above; RMS and
mean per slider q1 / q6 / q8; "Table 5 means": the range over PD+G, PID and inverse dynamics;
"Fig. 10 slopes": PID's and Paden-Panja's fitted slopes over the feasible points of 20 mm
sines, and their ratio;
data in [paper_lab.json](paper_lab.json)):

{ablation_table(rows)}

The two `scratch` rows check the sizes of issue 21's scratch run (a model mass matrix of
{SCRATCH_MASS_SCALE} M and {SCRATCH_LOAD_N:.0f} N per slider, sized there to match the paper): a
sensitivity, not a part of `paper_lab`.

Which finding each condition reproduces (each test is computed from the numbers above,
`experiments/paper_prose.py`):

{findings_by_condition(rows)}

{verdicts}

{_rotor_text(runs.params, model)}"""


def table5_section(runs: PaperRuns, figures: PaperFigures, t5: Table5Facts,
                   model: ModelFacts) -> str:
    params = runs.params
    kp = float(load_gains("pd_g")["kp"])
    spread_sim, spread_paper = t5.spread_sim, t5.spread_paper
    share = 100 * kp * 1e-3 / float(np.mean(model.weight))
    gerr = model.gravity_error
    return f"""## Table 5 and Fig. 8: point to point

{paper_table(runs.table5, PAPER_TABLE5, "Table 5")}

![Fig. 8]({figures.fig8.name})

The three laws' RMS errors are of one order, dominated by the transients after each step:
within a factor {spread_sim:.2f} of each other on every slider (the paper's: {spread_paper:.2f}).
Smallest RMS per slider: {t5.best_text}. In simulation the three differ by a few per cent, too
little for a ranking to mean much; the paper's differences are larger.

Mean errors: the paper's are all negative, -0.46 to -2.33 mm (the robot stops below its set
points); the simulated ones lie between {1e3 * t5.means.min():+.2f} and
{1e3 * t5.means.max():+.2f} mm, both signs. At PD+G's stiffness of {kp / 1e3:.1f} kN/m the
sliders' breakaway friction ({params.static_friction:.0f} N) leaves a dead zone of
+-{1e3 * params.static_friction / kp:.2f} mm, within which a slider stops on the side it came
from: that spreads the simulated means over both signs. A mean of the same sign on every
slider and every law needs a bias instead: a steady force error of {kp * 1e-3:.0f} N per
slider per millimetre at this stiffness, {share:.0f} % of the
gravity load each slider carries ({', '.join(f'{g:.1f}' for g in model.weight)} N at home, by the
identified model, which is within {gerr.min():.1f}-{gerr.max():.1f} N of the
as-built truth's). Neither the as-built scatter nor the identified model's error makes such a
bias; the paper's means point to a gravity or load term its model under-estimates, which this
plant does not have."""


def table6_section(runs: PaperRuns, figures: PaperFigures, t6: Table6Facts) -> str:
    pr = t6.printed
    printed_row = " | ".join(f"{x:.5f}" for x in (*pr["mean_error_m"], *pr["rms_error_m"]))
    labels6 = {"inverse_dynamics_tracking": " (standard law: damping on e')"}
    ratio, paper = t6.id_over_pp_sim, t6.id_over_pp_paper
    return f"""## Table 6 and Fig. 9: tracking

{paper_table(runs.table6, PAPER_TABLE6, "Table 6", labels6)}
| Inv. dynamics | sim (law as printed: damping on qd) | {printed_row} |

The inverse-dynamics row marked "standard law" runs `v = qdd_d - Kd e' - Kp e`, the
computed-torque law of the textbooks: Table 4 prints `v = qdd_d - Kd qd - Kp e`, damping on the
velocity itself, whose row follows it. Which of the two the authors ran the paper does not say;
both are run here.

![Fig. 9]({figures.fig9.name})

Paden-Panja tracks within {1e3 * t6.pp_rms.min():.2f}-{1e3 * t6.pp_rms.max():.2f} mm RMS (paper
0.75-0.99 mm). The standard inverse-dynamics law's error is {ratio.min():.2f} to
{ratio.max():.2f} times Paden-Panja's here ({'better' if ratio.max() < 1 else
'worse' if ratio.min() > 1 else 'about equal'}), where the paper's inverse dynamics
is {paper.min():.1f} to {paper.max():.1f} times worse. The law as printed
lags the moving reference: {1e3 * max(pr['rms_error_m']):.1f} mm RMS, of the order of the
paper's 2.3-3.4 mm, but with mean errors of {1e3 * min(pr['mean_error_m']):+.2f} to
{1e3 * max(pr['mean_error_m']):+.2f} mm where the paper's are -1.5 to -2.4 mm: it explains the
size of the paper's inverse-dynamics error, not its sign."""


def fig7_section(figures: PaperFigures) -> str:
    return f"""## Fig. 7: heave, roll and pitch

![Fig. 7]({figures.fig7.name})"""


def _sweep_row(label: str, d: dict[str, Any]) -> str:
    return (f"| {label} | {d['demand'][-1]['peak_speed_m_s']:.2f} | "
            f"{d['demand'][-1]['peak_winding_voltage_v']:.0f} | {_feasible_count(d)} | "
            f"{1e3 * d['pid']['slope_m_per_hz']:.2f} | "
            f"{1e3 * d['paden_panja']['slope_m_per_hz']:.2f} | "
            f"{d['slope_ratio']:.1f} | {d['feasible_slope_ratio']:.1f} | "
            f"{1e3 * d['paden_panja']['rms_m'][-1]:.2f} |")


def fig10_section(runs: PaperRuns, figures: PaperFigures) -> str:
    params, f10, sweep, mains, no_limit = (runs.params, runs.fig10, runs.sweep, runs.mains,
                                           runs.no_limit)
    large = runs.largest_amplitude
    ratio = f10["slope_ratio"]
    top_speed, mains_top = (f10["demand"][0]["top_speed_m_s"],
                            mains["demand"][0]["top_speed_m_s"])
    mains_count = _feasible_count(mains)
    closest = closest_to_two(sweep)
    n_large_bad = sum(not ok for ok in sweep[large]["feasible"])
    sweep_rows = "\n".join(_sweep_row(f"{1e3 * a:.0f}", d) for a, d in sweep.items())
    mains_row = _sweep_row(f"{1e3 * large:.0f}, {MAINS_230_BUS_VOLTAGE:.0f} V bus", mains)
    feasible_marks = " | ".join("yes" if ok else "**no**" for ok in f10["feasible"])
    sweep_head = ("| amplitude [mm] | peak slider speed at 2 Hz [m/s] | winding voltage at 2 Hz "
                  "[V] | feasible points | PID slope [mm/Hz] | Paden-Panja slope [mm/Hz] | "
                  "ratio, all | ratio, feasible | Paden-Panja at 2 Hz [mm] |")
    feasible_ratios = [d["feasible_slope_ratio"] for d in (*sweep.values(), mains)]
    feasible_text = (
        f"Over the feasible points of every sweep here the ratio lies between "
        f"{min(feasible_ratios):.1f} and {max(feasible_ratios):.1f}"
        + (": the paper's 2 appears only where the drives cannot follow the reference. That "
           "the paper's sines drove its motors to their limit is a reading of this "
           "measurement, not something the paper states."
           if min(feasible_ratios) > 2.9 else
           ": a ratio near the paper's 2 appears on references the drives can follow."))
    return f"""## Fig. 10: RMS error against heave-sine frequency

Heave sines of {1e3 * f10['amplitude_m']:.0f} mm at the ten periods from 1.3 s to 0.5 s, six
periods each, PID (point-to-point) and Paden-Panja (tracking). A point is *feasible* when the
drives can follow its reference: by the bundled model's inverse dynamics (friction included)
the peak current stays within the amplifiers' {params.amplifier_peak_current:.0f} A and the
winding voltage `|R I + K_e w|` within the {params.amplifier_bus_voltage:.0f} V bus (the no-load
top speed is {top_speed:.3f} m/s at the slider).

| frequency [Hz] | {' | '.join(f'{f:.2f}' for f in f10['frequency_hz'])} |
| --- |{' ---: |' * len(f10['frequency_hz'])}
| PID RMS [mm] | {' | '.join(f'{1e3 * x:.3f}' for x in f10['pid']['rms_m'])} |
| Paden-Panja RMS [mm] | {' | '.join(f'{1e3 * x:.3f}' for x in f10['paden_panja']['rms_m'])} |
| feasible | {feasible_marks} |

Fitted slopes: PID {1e3 * f10['pid']['slope_m_per_hz']:.3f} mm/Hz, Paden-Panja
{1e3 * f10['paden_panja']['slope_m_per_hz']:.3f} mm/Hz, ratio **{ratio:.1f}** (the paper: "a
slope that is twice as big"). The kind agrees: the point-to-point controller is worse and its
error grows faster with frequency, since it ignores the reference's velocity and acceleration.

The size of the ratio depends on the sines' amplitude, which the paper does not print. Measured,
the same sweep at other amplitudes, with the ratio over all ten points and over the feasible
ones only (speed and winding voltage at 2 Hz):

{sweep_head}
{"| ---: " * 9}|
{sweep_rows}
{mains_row}

Small sines leave Paden-Panja's error nearly flat (its feed-forward supplies the force the
motion needs) and the ratio large. The ratio over all ten points falls to
{sweep[closest]['slope_ratio']:.1f} at {1e3 * closest:.0f} mm, but there {n_large_bad} of the ten
references ask for more than the drives can give (the bus voltage runs out: the feed-forward is
no longer delivered and Paden-Panja's error rises steeply): over the points the drives can
follow, the ratio at {1e3 * large:.0f} mm is {sweep[large]['feasible_slope_ratio']:.1f}. The same
{1e3 * large:.0f} mm sweep with the speed limit removed (bus voltage 5 kV, the same identified
model) gives PID {1e3 * no_limit['pid']['slope_m_per_hz']:.2f} and Paden-Panja
{1e3 * no_limit['paden_panja']['slope_m_per_hz']:.2f} mm/Hz, a ratio of
{no_limit['slope_ratio']:.1f}.

A bus argued for 230 V mains: the BA10 is "completely self-contained, requiring only AC line
power" (the paper); a 230 V line rectified charges its bus to the line's peak, 230 sqrt(2) =
{MAINS_230_BUS_VOLTAGE:.0f} V DC unloaded, where the robot file's estimate is 160 V (115 V AC, the
sibling BAL10's documented bus; the BA10's own rating is not in the kit's sources, so this run
is a what-if beside the estimate, not a correction). The drive's top speed becomes
{mains_top:.3f} m/s and the {1e3 * large:.0f} mm sweep is feasible at {mains_count}
points: ratio {mains['feasible_slope_ratio']:.1f} over the feasible points (last row above,
right panel below). {feasible_text}

![Fig. 10]({figures.fig10.name})"""


def velocity_section(runs: PaperRuns, model: ModelFacts) -> str:
    params = runs.params
    lag_ms = 1e3 * velocity_lag_s(params)
    kd_pp = float(load_gains("paden_panja")["kd"])
    rows = "\n".join(
        f"| {_cutoff_label(v['cutoff_hz'])} | {1e3 * v['identified_rms_m']:.2f} | "
        f"{1e3 * v['rigid_body_rms_m']:.2f} |" for v in runs.velocity)
    why = (
        "Why the lighter model gains from the lag: Paden-Panja's damping "
        "`-Kd (qd_est - qd_ref)` with an estimate late by tau reads `qd_est = qd - tau qdd`, "
        f"so it adds `Kd tau qdd`: an inertia feed-forward of Kd tau = {kd_pp:.0f} N s/m x "
        f"{lag_ms:.1f} ms = {kd_pp * lag_ms * 1e-3:.1f} kg per slider (with the plain "
        f"difference's half period, {kd_pp * 0.5 * params.control_period:.1f} kg). The bundled "
        f"model's feed-forward already has the full inertia, so the extra overshoots; the "
        f"rigid-body model lacks {float(np.mean(model.rotor)):.1f} kg, of which the lag "
        "makes up a part. The estimator, not the model alone, sets these figures.")
    return f"""## The velocity estimator sets Paden-Panja's error on fast sines

The environments estimate slider velocities as a first-order low-pass (default
{KIT_VELOCITY_CUTOFF_HZ:.0f} Hz, `velocity_cutoff_hz`) of the backward difference of the encoder
positions. The difference lags by half a period, the filter by `a / (1 - a)` periods more
(`a = exp(-2 pi f_c dt)`): {lag_ms:.1f} ms in all at {KIT_VELOCITY_CUTOFF_HZ:.0f} Hz.
Paden-Panja damps the velocity error, so the lag acts as a phase error that grows with the
frequency. Measured on Fig. 10's fastest sine (20 mm, 2 Hz), RMS slider error [mm]:

| velocity estimate | bundled identified model | rigid-body model |
| --- | ---: | ---: |
{rows}

{why}
"""


AGENT_SECTION = """## The RL agent

The shipped residual-SAC agent, on references it never saw, beside these nine controllers:
[agents.md](agents.md) (`python -m experiments.agent_comparison`)."""


def nine_section(runs: PaperRuns) -> str:
    def nine(task: str) -> str:
        return markdown_table([r for r in runs.everything if r.task == task], task)

    return f"""## All nine controllers

Point to point:

{nine("point_to_point")}

Tracking:

{nine("tracking")}
"""


def render(runs: PaperRuns, figures: PaperFigures) -> str:
    """The whole page (Markdown), its sections in order."""
    t5, t6 = table5_facts(runs), table6_facts(runs)
    model = model_facts(runs.params, runs.plant)
    return "\n\n".join([
        header(runs), findings_section(runs, t5, t6), lab_section(runs, model),
        table5_section(runs, figures, t5, model), table6_section(runs, figures, t6),
        fig7_section(figures), fig10_section(runs, figures), velocity_section(runs, model),
        AGENT_SECTION, nine_section(runs)])


__all__ = ["AGENT_SECTION", "ModelFacts", "Table5Facts", "Table6Facts", "closest_to_two",
           "findings", "model_facts", "render", "table5_facts", "table6_facts", "velocity_lag_s"]
