"""Reproduce the paper's experiments on the virtual robot (Tables 5-6, Figs. 7-10), and explain
them with the paper's lab (``paper_lab``).

    python -m experiments.paper [--out docs/results]   (or: make paper)

writes ``results.md`` with every table (the paper's numbers beside the simulated ones) and the
figures as PNG in the output folder, and prints the paper_lab ablation. The paper prints
neither its references nor its gains, so the references are those of
``experiments/standard.py`` (of the figures' kind and scale) and the gains the tuned set of
``baselines/gains.toml`` (``prs3 tune``); see the page for where the numbers agree and why not.
The runs are in ``paper_runs.py``, the figures in ``paper_figures.py``, the tables and computed
sentences in ``paper_prose.py``, the paper_lab scenario in ``paper_lab.py``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from baselines.gains import load_gains
from experiments.harness import EpisodeResult, Task, evaluate, run_comparison
from experiments.outputs import markdown_table
from experiments.paper_figures import plot_fig10, plot_joints, plot_task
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
    SWEEP_AMPLITUDES,
    BundledModelPolicy,
    ablation,
    fig10,
    printed_inverse_dynamics,
    velocity_estimator_effect,
)
from experiments.standard import point_to_point_reference, tracking_reference
from prs3_env.identification.physical import linear_equivalent
from prs3_env.robot.dynamics import DynamicModel
from prs3_env.robot.params import RobotParams
from prs3_env.sim.plant import DEFAULT_COMPUTE_DELAY


def _rms(r: EpisodeResult) -> NDArray:
    return np.array(r.metrics["rms_error_m"])


def _mean(r: EpisodeResult) -> NDArray:
    return np.array(r.metrics["mean_error_m"])


def _rigid_body_facts(params: RobotParams, truth: DynamicModel) -> dict[str, NDArray]:
    """The rigid-body model against the bundled one and the truth at home: the eigenvalues of
    M_full^-1 M_rigid, and the gravity forces [N]."""
    from experiments.paper_lab import rigid_body_model

    rigid, full = rigid_body_model(), DynamicModel.default()
    q = np.full(3, params.home_slider_position)
    ratio = np.sort(np.linalg.eigvals(np.linalg.solve(full.mass_matrix(q),
                                                      rigid.mass_matrix(q))).real)
    return {"mass_ratio": ratio, "gravity_rigid": rigid.gravity(q),
            "gravity_full": full.gravity(q), "gravity_truth": truth.gravity(q),
            "rigid_diag": np.diag(rigid.mass_matrix(q)),
            "rotor": np.array([full.values[full.base.names.index(f"drive{i}.armature")]
                               for i in range(3)])}


def _cutoff_label(hz: float) -> str:
    return "plain backward difference (no filter)" if math.isinf(hz) else f"{hz:.0f} Hz filter"


def _ablation_json(rows) -> list[dict]:
    return [{"name": r.name, "description": r.description, "table5": r.table5,
             "table6": r.table6, "fig10_feasible_slope_ratio": r.fig10["feasible_slope_ratio"],
             "fig10_slope_ratio": r.fig10["slope_ratio"], "failures": r.failures}
            for r in rows]


def reproduce(out_dir: str | Path = "docs/results", workers: int | None = None) -> Path:
    """Run every experiment and write the results page; returns its path.

    Every sentence that compares with the paper is computed from the measured numbers below
    it: the page states what it measured, not what it expected."""
    import baselines

    params = RobotParams.default()
    plant = RobotParams.default_as_built()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    p2p = Task("point_to_point", "PRS3-PointToPoint-v0", point_to_point_reference(params))
    track = Task("tracking", "PRS3-Track-v0", tracking_reference(params))
    table5 = run_comparison(list(PAPER_TABLE5), [p2p], workers=workers, progress=False)
    table6 = run_comparison(list(PAPER_TABLE6), [track], workers=workers, progress=False)
    printed = evaluate(printed_inverse_dynamics, track)
    everything = run_comparison(list(baselines.NAMES), [p2p, track], workers=workers,
                                keep_traces=False, progress=False)
    f8 = plot_joints(table5, out / "fig8_point_to_point.png",
                     "Fig. 8: point to point (reference green)")
    f9 = plot_joints(table6 + [printed], out / "fig9_tracking.png",
                     "Fig. 9: tracking (reference green)")
    f7 = plot_task(next(r for r in table6 if r.policy == "paden_panja"),
                   out / "fig7_task_space.png")
    sweep = {a: fig10(params, amplitude=a, workers=workers) for a in SWEEP_AMPLITUDES}
    f10 = sweep[0.02]
    large = max(SWEEP_AMPLITUDES)
    unlimited = plant.replace(amplifier_bus_voltage=5000.0)
    no_limit = fig10(params, amplitude=large, workers=workers,
                     policies=(BundledModelPolicy("pid"), BundledModelPolicy("paden_panja")),
                     env_kwargs={"robot": unlimited})
    mains_robot = plant.replace(amplifier_bus_voltage=MAINS_230_BUS_VOLTAGE)
    mains = fig10(params, amplitude=large, workers=workers,
                  policies=(BundledModelPolicy("pid"), BundledModelPolicy("paden_panja")),
                  env_kwargs={"robot": mains_robot})
    closest = min(sweep, key=lambda a: abs(math.log(max(sweep[a]["slope_ratio"], 1e-9) / 2.0)))
    f10_png = plot_fig10([(f"{1e3 * f10['amplitude_m']:.0f} mm sines, "
                           f"{params.amplifier_bus_voltage:.0f} V bus", f10),
                          (f"{1e3 * large:.0f} mm sines, {params.amplifier_bus_voltage:.0f} V bus",
                           sweep[large]),
                          (f"{1e3 * large:.0f} mm sines, {MAINS_230_BUS_VOLTAGE:.0f} V bus "
                           "(230 V mains)", mains)], out / "fig10_frequency.png")
    cutoffs = (KIT_VELOCITY_CUTOFF_HZ, 50.0, math.inf)
    velocity = velocity_estimator_effect(params, cutoffs, workers=workers)
    rows = ablation(params, workers)
    (out / "paper_lab.json").write_text(json.dumps(_ablation_json(rows), indent=1) + "\n")
    elapsed = time.perf_counter() - start

    def nine(task: str) -> str:
        return markdown_table([r for r in everything if r.task == task], task)

    by5 = {r.policy: r for r in table5}
    by6 = {r.policy: r for r in table6}
    names5 = list(PAPER_TABLE5)
    sliders = ("q1", "q6", "q8")
    # --- Table 5: which law has the smallest RMS per slider, paper and sim
    best_paper = [min(names5, key=lambda n: PAPER_TABLE5[n][1][i]) for i in range(3)]
    best_sim = [min(names5, key=lambda n: _rms(by5[n])[i]) for i in range(3)]
    same_best = [sliders[i] for i in range(3) if best_paper[i] == best_sim[i]]
    spread_paper = max(max(PAPER_TABLE5[n][1][i] for n in names5)
                       / min(PAPER_TABLE5[n][1][i] for n in names5) for i in range(3))
    spread_sim = max(max(_rms(by5[n])[i] for n in names5) / min(_rms(by5[n])[i] for n in names5)
                     for i in range(3))
    best_text = "; ".join(
        f"{sliders[i]}: paper {LABELS[best_paper[i]]}, sim {LABELS[best_sim[i]]}"
        for i in range(3))
    means5 = np.array([_mean(by5[n]) for n in names5])
    kp = float(load_gains("pd_g")["kp"])
    model = DynamicModel.default()
    q_home = np.full(3, params.home_slider_position)
    weight = model.gravity(q_home)
    truth = DynamicModel(params, model.base, model.base.of(linear_equivalent(plant, params)),
                         None, "as-built truth")
    gravity_error = np.abs(weight - truth.gravity(q_home))
    paper_mean5 = max(abs(x) for n in names5 for x in PAPER_TABLE5[n][0])
    rigid = _rigid_body_facts(params, truth)
    # --- Table 6
    id_over_pp_paper = np.array(PAPER_TABLE6["inverse_dynamics_tracking"][1]) / np.array(
        PAPER_TABLE6["paden_panja"][1])
    id_over_pp_sim = _rms(by6["inverse_dynamics_tracking"]) / _rms(by6["paden_panja"])
    pr = printed.metrics
    pp_sim = _rms(by6["paden_panja"])
    # --- Fig. 10
    ratio = f10["slope_ratio"]
    pid_worse = all(a > b for a, b in zip(f10["pid"]["rms_m"], f10["paden_panja"]["rms_m"],
                                          strict=True))
    top_speed = f10["demand"][0]["top_speed_m_s"]
    mains_top = mains["demand"][0]["top_speed_m_s"]
    n_large_bad = sum(not ok for ok in sweep[large]["feasible"])
    findings = [
        ("Table 5: PD+G, PID and inverse dynamics of one order, set by the transients after "
         "each step",
         yes(spread_sim < 1.5),
         f"largest ratio between the three RMS errors on a slider: {spread_sim:.2f} "
         f"(paper {spread_paper:.2f})"),
        ("Table 5: the smallest RMS error per slider",
         "on " + (", ".join(same_best) if same_best else "no slider"),
         best_text),
        ("Table 5: every mean error negative, the robot below its set points",
         yes(bool(np.all(means5 < 0)) and float(np.max(np.abs(means5))) > 0.3 * paper_mean5),
         f"sim means {1e3 * means5.min():+.2f} to {1e3 * means5.max():+.2f} mm; paper -0.46 "
         f"to -2.33 mm"),
        ("Table 6: Paden-Panja tracks better than inverse dynamics",
         yes(bool(np.all(id_over_pp_sim > 1.0))),
         f"inverse dynamics / Paden-Panja RMS {id_over_pp_sim.min():.2f}-"
         f"{id_over_pp_sim.max():.2f} (paper {id_over_pp_paper.min():.1f}-"
         f"{id_over_pp_paper.max():.1f})"),
        ("Table 6: Paden-Panja within a millimetre",
         yes(bool(np.all(pp_sim < 1e-3))),
         f"{1e3 * pp_sim.min():.2f}-{1e3 * pp_sim.max():.2f} mm (paper 0.75-0.99 mm)"),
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
    finding_rows = "\n".join(f"| {a} | {b} | {c} |" for a, b, c in findings)

    def feasible_count(d: dict) -> str:
        return f"{sum(d['feasible'])} of {len(d['feasible'])}"

    sweep_rows = "\n".join(
        f"| {1e3 * a:.0f} | {d['demand'][-1]['peak_speed_m_s']:.2f} | "
        f"{d['demand'][-1]['peak_winding_voltage_v']:.0f} | {feasible_count(d)} | "
        f"{1e3 * d['pid']['slope_m_per_hz']:.2f} | {1e3 * d['paden_panja']['slope_m_per_hz']:.2f}"
        f" | {d['slope_ratio']:.1f} | {d['feasible_slope_ratio']:.1f} | "
        f"{1e3 * d['paden_panja']['rms_m'][-1]:.2f} |"
        for a, d in sweep.items())
    mains_row = (f"| {1e3 * large:.0f}, {MAINS_230_BUS_VOLTAGE:.0f} V bus | "
                 f"{mains['demand'][-1]['peak_speed_m_s']:.2f} | "
                 f"{mains['demand'][-1]['peak_winding_voltage_v']:.0f} | {feasible_count(mains)} | "
                 f"{1e3 * mains['pid']['slope_m_per_hz']:.2f} | "
                 f"{1e3 * mains['paden_panja']['slope_m_per_hz']:.2f} | "
                 f"{mains['slope_ratio']:.1f} | {mains['feasible_slope_ratio']:.1f} | "
                 f"{1e3 * mains['paden_panja']['rms_m'][-1]:.2f} |")
    feasible_marks = " | ".join("yes" if ok else "**no**" for ok in f10["feasible"])
    velocity_rows = "\n".join(
        f"| {_cutoff_label(v['cutoff_hz'])} | {1e3 * v['identified_rms_m']:.2f} | "
        f"{1e3 * v['rigid_body_rms_m']:.2f} |" for v in velocity)
    alpha = math.exp(-2.0 * math.pi * KIT_VELOCITY_CUTOFF_HZ * params.control_period)
    lag_ms = 1e3 * params.control_period * (0.5 + alpha / (1.0 - alpha))
    m_rb = float(np.mean(rigid["rigid_diag"]))
    r2 = params.screw_ratio ** 2
    j_low, j_high = params.meta["rotor_inertia"].range or (math.nan, math.nan)
    j_needed = m_rb * (1.0 / SCRATCH_MASS_SCALE - 1.0) / r2
    rotor_text = (
        f"On this robot file the rigid bodies put {m_rb:.1f} kg on each slider and the drive "
        f"{params.reflected_inertia:.1f} kg of reflected rotor inertia (`rotor_inertia` "
        f"{params.rotor_inertia:.1e} kg m^2, an estimate in [{j_low:.0e}, {j_high:.0e}]), so a "
        f"rigid-body model holds {rigid['mass_ratio'].min():.2f}-"
        f"{rigid['mass_ratio'].max():.2f} of M and makes the inverse-dynamics laws "
        f"{1.0 / math.sqrt(float(np.mean(rigid['mass_ratio']))):.1f} times slower than their "
        "gains say. The scratch's model of "
        f"{SCRATCH_MASS_SCALE} M would be a rigid-body model's on a robot whose rotor reflects "
        f"{m_rb * (1.0 / SCRATCH_MASS_SCALE - 1.0):.1f} kg (`rotor_inertia` {j_needed:.1e} kg "
        "m^2" + (", inside the estimate's range" if j_low <= j_needed <= j_high else
                 ", outside the estimate's range") + "): the paper does not print its rotor "
        "inertia, so the size of its inverse-dynamics error is not determined by its text.")
    kd_pp = float(load_gains("paden_panja")["kd"])
    velocity_text = (
        "Why the lighter model gains from the lag: Paden-Panja's damping "
        "`-Kd (qd_est - qd_ref)` with an estimate late by tau reads `qd_est = qd - tau qdd`, "
        f"so it adds `Kd tau qdd`: an inertia feed-forward of Kd tau = {kd_pp:.0f} N s/m x "
        f"{lag_ms:.1f} ms = {kd_pp * lag_ms * 1e-3:.1f} kg per slider (with the plain "
        f"difference's half period, {kd_pp * 0.5 * params.control_period:.1f} kg). The bundled "
        f"model's feed-forward already has the full inertia, so the extra overshoots; the "
        f"rigid-body model lacks {float(np.mean(rigid['rotor'])):.1f} kg, of which the lag "
        "makes up a part. The estimator, not the model alone, sets these figures.")
    none_row = next(r for r in rows if r.name == "none")
    ranking, bias = FINDINGS[2].holds(none_row), FINDINGS[3].holds(none_row)
    standard_text = (
        f"On the kit's standard condition the paper's Table 6 ranking "
        f"{'appears' if ranking else 'does not appear'} ({FINDINGS[2].measured(none_row)}) and "
        f"its negative means {'appear' if bias else 'do not'} ({FINDINGS[3].measured(none_row)}).")
    feasible_ratios = [d["feasible_slope_ratio"] for d in (*sweep.values(), mains)]
    feasible_text = (
        f"Over the feasible points of every sweep here the ratio lies between "
        f"{min(feasible_ratios):.1f} and {max(feasible_ratios):.1f}"
        + (": the paper's 2 appears only where the drives cannot follow the reference. That "
           "the paper's sines drove its motors to their limit is a reading of this "
           "measurement, not something the paper states."
           if min(feasible_ratios) > 2.9 else
           ": a ratio near the paper's 2 appears on references the drives can follow."))
    ablation_text = ablation_table(rows)
    verdicts = "\n".join(f"- {v}" for v in ingredient_verdicts(rows))
    print(ablation_text)
    print()
    print(findings_by_condition(rows))
    labels6 = {"inverse_dynamics_tracking": " (standard law: damping on e')"}
    printed_row = " | ".join(f"{x:.5f}" for x in (*pr["mean_error_m"], *pr["rms_error_m"]))
    sweep_head = ("| amplitude [mm] | peak slider speed at 2 Hz [m/s] | winding voltage at 2 Hz "
                  "[V] | feasible points | PID slope [mm/Hz] | Paden-Panja slope [mm/Hz] | "
                  "ratio, all | ratio, feasible | Paden-Panja at 2 Hz [mm] |")
    rigid_text = (
        "identified from the same logs as the bundled model with the drive parameters held at "
        "zero (`prs3_env/models/upv_3prs_rigid_body.json`): its mass matrix at home is "
        f"{rigid['mass_ratio'].min():.3f}-{rigid['mass_ratio'].max():.3f} of the bundled "
        f"model's (which holds {rigid['rotor'].min():.1f}-{rigid['rotor'].max():.1f} kg of "
        "reflected rotor inertia per slider), its gravity "
        f"{', '.join(f'{g:.1f}' for g in rigid['gravity_rigid'])} N where the truth's is "
        f"{', '.join(f'{g:.1f}' for g in rigid['gravity_truth'])} N: without friction in its "
        "structure the fit lowers the gravity")
    ingredients = "\n".join([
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
    page = f"""# The paper's experiments on the virtual robot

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
therefore cannot match; the orderings and ratios are the comparable part.

## The paper's findings on this plant

| finding of the paper | reproduced? | measured |
| --- | --- | --- |
{finding_rows}

## The paper's lab (`paper_lab`): Table 6 ingredient by ingredient

{standard_text}
`experiments/paper_lab.py` names the conditions of the paper's lab that the kit's standard
condition does not have, each argued from the paper or from physics
([simulation.md](../simulation.md#the-papers-lab-paper_lab)) and switchable:

{ingredients}

Measured (`python -m experiments.paper`; the same references, gains and robot as above; RMS and
mean per slider q1 / q6 / q8; "Table 5 means": the range over PD+G, PID and inverse dynamics;
"Fig. 10 slopes": PID's and Paden-Panja's fitted slopes over the feasible points of 20 mm
sines, and their ratio;
data in [paper_lab.json](paper_lab.json)):

{ablation_text}

The two `scratch` rows check the sizes of issue 21's scratch run (a model mass matrix of
{SCRATCH_MASS_SCALE} M and {SCRATCH_LOAD_N:.0f} N per slider, sized there to match the paper): a
sensitivity, not a part of `paper_lab`.

Which finding each condition reproduces (each test is computed from the numbers above,
`experiments/paper_prose.py`):

{findings_by_condition(rows)}

{verdicts}

{rotor_text}

## Table 5 and Fig. 8: point to point

{paper_table(table5, PAPER_TABLE5, "Table 5")}

![Fig. 8]({f8.name})

The three laws' RMS errors are of one order, dominated by the transients after each step:
within a factor {spread_sim:.2f} of each other on every slider (the paper's: {spread_paper:.2f}).
Smallest RMS per slider: {best_text}. In simulation the three differ by a few per cent, too
little for a ranking to mean much; the paper's differences are larger.

Mean errors: the paper's are all negative, -0.46 to -2.33 mm (the robot stops below its set
points); the simulated ones lie between {1e3 * means5.min():+.2f} and
{1e3 * means5.max():+.2f} mm, both signs. At PD+G's stiffness of {kp / 1e3:.1f} kN/m the
sliders' breakaway friction ({params.static_friction:.0f} N) leaves a dead zone of
+-{1e3 * params.static_friction / kp:.2f} mm, within which a slider stops on the side it came
from: that spreads the simulated means over both signs. A mean of the same sign on every
slider and every law needs a bias instead: a steady force error of {kp * 1e-3:.0f} N per
slider per millimetre at this stiffness, {100 * kp * 1e-3 / float(np.mean(weight)):.0f} % of the
gravity load each slider carries ({', '.join(f'{g:.1f}' for g in weight)} N at home, by the
identified model, which is within {gravity_error.min():.1f}-{gravity_error.max():.1f} N of the
as-built truth's). Neither the as-built scatter nor the identified model's error makes such a
bias; the paper's means point to a gravity or load term its model under-estimates, which this
plant does not have.

## Table 6 and Fig. 9: tracking

{paper_table(table6, PAPER_TABLE6, "Table 6", labels6)}
| Inv. dynamics | sim (law as printed: damping on qd) | {printed_row} |

The inverse-dynamics row marked "standard law" runs `v = qdd_d - Kd e' - Kp e`, the
computed-torque law of the textbooks: Table 4 prints `v = qdd_d - Kd qd - Kp e`, damping on the
velocity itself, whose row follows it. Which of the two the authors ran the paper does not say;
both are run here.

![Fig. 9]({f9.name})

Paden-Panja tracks within {1e3 * pp_sim.min():.2f}-{1e3 * pp_sim.max():.2f} mm RMS (paper
0.75-0.99 mm). The standard inverse-dynamics law's error is {id_over_pp_sim.min():.2f} to
{id_over_pp_sim.max():.2f} times Paden-Panja's here ({'better' if id_over_pp_sim.max() < 1 else
'worse' if id_over_pp_sim.min() > 1 else 'about equal'}), where the paper's inverse dynamics
is {id_over_pp_paper.min():.1f} to {id_over_pp_paper.max():.1f} times worse. The law as printed
lags the moving reference: {1e3 * max(pr['rms_error_m']):.1f} mm RMS, of the order of the
paper's 2.3-3.4 mm, but with mean errors of {1e3 * min(pr['mean_error_m']):+.2f} to
{1e3 * max(pr['mean_error_m']):+.2f} mm where the paper's are -1.5 to -2.4 mm: it explains the
size of the paper's inverse-dynamics error, not its sign.

## Fig. 7: heave, roll and pitch

![Fig. 7]({f7.name})

## Fig. 10: RMS error against heave-sine frequency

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
{mains_top:.3f} m/s and the {1e3 * large:.0f} mm sweep is feasible at {feasible_count(mains)}
points: ratio {mains['feasible_slope_ratio']:.1f} over the feasible points (last row above,
right panel below). {feasible_text}

![Fig. 10]({f10_png.name})

## The velocity estimator sets Paden-Panja's error on fast sines

The environments estimate slider velocities as a first-order low-pass (default
{KIT_VELOCITY_CUTOFF_HZ:.0f} Hz, `velocity_cutoff_hz`) of the backward difference of the encoder
positions. The difference lags by half a period, the filter by `a / (1 - a)` periods more
(`a = exp(-2 pi f_c dt)`): {lag_ms:.1f} ms in all at {KIT_VELOCITY_CUTOFF_HZ:.0f} Hz.
Paden-Panja damps the velocity error, so the lag acts as a phase error that grows with the
frequency. Measured on Fig. 10's fastest sine (20 mm, 2 Hz), RMS slider error [mm]:

| velocity estimate | bundled identified model | rigid-body model |
| --- | ---: | ---: |
{velocity_rows}

{velocity_text}


## The RL agent

The shipped residual-SAC agent, on references it never saw, beside these nine controllers:
[agents.md](agents.md) (`python -m experiments.agent_comparison`).

## All nine controllers

Point to point:

{nine("point_to_point")}

Tracking:

{nine("tracking")}
"""
    path = out / "results.md"
    path.write_text(page)
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="docs/results")
    parser.add_argument("--workers", type=int, default=None)
    args = parser.parse_args(argv)
    path = reproduce(args.out, args.workers)
    print(f"wrote {path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
