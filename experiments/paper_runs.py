"""The runs behind ``make paper`` (``experiments/paper.py``): the paper's numbers, Fig. 10's sweep
with each point's drive demand, and the paper_lab ablation (``experiments/paper_lab.py``);
:func:`run_all` runs every one the page reports into one :class:`PaperRuns`.

Everything returns plain data (dicts of SI values, episode results); the page's tables and
sentences are made from them in ``experiments/paper_prose.py`` and ``experiments/paper_page.py``,
its figures in ``experiments/paper_figures.py``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from baselines.controllers import InverseDynamicsTracking
from baselines.registry import resolve_model
from experiments.harness import EpisodeResult, Task, evaluate, run_comparison
from experiments.paper_lab import (
    KIT_VELOCITY_CUTOFF_HZ,
    LabPolicy,
    PaperLab,
    ablation_conditions,
    with_payload,
)
from experiments.standard import point_to_point_reference, tracking_reference
from prs3_env.observation import ObsLayout
from prs3_env.references import HeaveSine, paper_fig10_periods
from prs3_env.robot.dynamics import DynamicModel, DynamicTerms
from prs3_env.robot.params import RobotParams

PAPER_TABLE5 = {  # point to point: mean and RMS error per slider q1, q6, q8 [m]
    "pd_g": ((-0.00111, -0.00117, -0.00108), (0.01126, 0.01325, 0.01364)),
    "pid": ((-0.00124, -0.00046, -0.00124), (0.00856, 0.00949, 0.00965)),
    "inverse_dynamics_ptp": ((-0.00233, -0.00142, -0.00177), (0.01016, 0.00925, 0.01030)),
}
PAPER_TABLE6 = {  # tracking
    "inverse_dynamics_tracking": ((-0.00239, -0.00145, -0.00186), (0.00343, 0.00300, 0.00234)),
    "paden_panja": ((-0.00061, -0.00057, -0.00059), (0.00080, 0.00099, 0.00075)),
}
LABELS = {"pd_g": "PD+G", "pid": "PID", "inverse_dynamics_ptp": "Inv. dynamics",
          "inverse_dynamics_tracking": "Inv. dynamics", "paden_panja": "Passivity (Paden-Panja)",
          "printed_inverse_dynamics": "Inv. dynamics, as printed (-Kd qd)"}
#: Fig. 10's heave-sine amplitudes [m] (the paper does not print its own).
SWEEP_AMPLITUDES = (0.01, 0.02, 0.04, 0.05)
#: The bus voltage [V] of a 230 V mains line rectified: its peak, 230 sqrt(2).
MAINS_230_BUS_VOLTAGE = 230.0 * math.sqrt(2.0)
#: The issue's scratch check (issue 21): the model's mass matrix scaled by this, with a payload
#: making about 13 N per slider. Sized there to match the paper, not argued: a sensitivity row.
SCRATCH_MASS_SCALE = 0.26
SCRATCH_LOAD_N = 13.0


class PrintedInverseDynamicsTracking(InverseDynamicsTracking):
    """Table 4's tracking law exactly as printed: ``v = qdd_d - Kd qd - Kp e`` (damping on the
    velocity itself, not on its error): a hypothesis for the paper's larger inverse-dynamics
    errors in Table 6."""

    def law(self, q, qd, pose, q_ref, qd_ref, qdd_ref, i):
        t = self.model.terms(q, qd, pose)
        v = qdd_ref - self.gains["kd"] * qd - self.gains["kp"] * (q - q_ref)
        return t.mass_matrix @ v + t.coriolis + t.gravity


def printed_inverse_dynamics(params: RobotParams, layout: ObsLayout | None):
    """The printed law as a policy factory for the harness (``(params, layout) -> Policy``)."""
    return PrintedInverseDynamicsTracking(params, resolve_model(params, None), None, layout)


printed_inverse_dynamics.__name__ = "printed_inverse_dynamics"


@dataclass(frozen=True)
class BundledModelPolicy:
    """A baseline with the bundled identified model carried over to a robot file that differs
    from the bundled drawing only in its drive's limits (a picklable policy factory)."""

    controller: str

    @property
    def __name__(self) -> str:
        return self.controller

    def __call__(self, params: RobotParams, layout: ObsLayout | None):
        import baselines

        bundled = DynamicModel.default()
        model = DynamicModel(params, bundled.base, bundled.values, bundled.std, bundled.source,
                             bundled.metadata)
        return baselines.make(self.controller, model=model, params=params, layout=layout)


@dataclass(frozen=True)
class ScaledInertiaModel(DynamicModel):
    """A model whose mass matrix is ``inertia_scale`` times another's (C and G unchanged): the
    issue's scratch hypothesis of a model with too little inertia."""

    inertia_scale: float = 1.0

    def terms(self, q, qd, pose=None, *, velocities=(), coriolis=True) -> DynamicTerms:
        t = super().terms(q, qd, pose, velocities=velocities, coriolis=coriolis)
        return DynamicTerms(self.inertia_scale * t.mass_matrix, t.coriolis, t.gravity,
                            t.coriolis_times)


@dataclass(frozen=True)
class ScaledInertiaPolicy:
    """A baseline with the bundled model's mass matrix scaled (a picklable policy factory)."""

    controller: str
    inertia_scale: float

    @property
    def __name__(self) -> str:
        return self.controller

    def __call__(self, params: RobotParams, layout: ObsLayout | None):
        import baselines

        m = DynamicModel.default()
        model = ScaledInertiaModel(m.params, m.base, m.values, m.std,
                                   f"{m.source}, M x {self.inertia_scale}", m.metadata,
                                   inertia_scale=self.inertia_scale)
        return baselines.make(self.controller, model=model, params=params, layout=layout)


# --- Fig. 10: the sweep, and what each point asks of the drives ------------------------------

def drive_demand(params: RobotParams, amplitude: float, frequency: float,
                 model: DynamicModel | None = None, samples: int = 200) -> dict[str, float]:
    """What a heave sine about home asks of the drives, by the model's inverse dynamics
    (friction included) over one period: peak slider speed [m/s], peak current [A] and peak
    winding voltage ``|R I + K_e w|`` [V] (a pure heave moves every slider with the heave,
    ``dq/dz = 1``), beside the drive's limits: the peak current and the bus voltage; the
    drive's no-load top speed ``V_bus / (K_e 2 pi / lead)`` [m/s]. ``feasible``: 1.0 when the
    reference stays within both limits, else 0.0."""
    model = model or DynamicModel.default()
    w = 2.0 * math.pi * frequency
    t = np.linspace(0.0, 1.0 / frequency, samples, endpoint=False)
    q = params.home_slider_position + amplitude * np.sin(w * t)
    qd = amplitude * w * np.cos(w * t)
    qdd = -amplitude * w * w * np.sin(w * t)
    ones = np.ones(3)
    force = model.inverse_dynamics(np.outer(q, ones), np.outer(qd, ones), np.outer(qdd, ones))
    current = force / params.force_per_current
    emf = params.motor_back_emf_constant * params.screw_ratio
    volts = params.motor_winding_resistance * current + emf * np.outer(qd, ones)
    peak_current, peak_volts = float(np.max(np.abs(current))), float(np.max(np.abs(volts)))
    feasible = (peak_current <= params.amplifier_peak_current
                and peak_volts <= params.amplifier_bus_voltage)
    return {"peak_speed_m_s": float(np.max(np.abs(qd))), "peak_current_a": peak_current,
            "peak_winding_voltage_v": peak_volts,
            "top_speed_m_s": params.amplifier_bus_voltage / emf,
            "peak_current_limit_a": params.amplifier_peak_current,
            "bus_voltage_v": params.amplifier_bus_voltage, "feasible": float(feasible)}


def _slope(freq: NDArray, rms: NDArray) -> tuple[float, float]:
    if len(freq) < 2:
        return math.nan, math.nan
    slope, intercept = np.polyfit(freq, rms, 1)
    return float(slope), float(intercept)


def fig10(params: RobotParams, amplitude: float = 0.02, periods_run: int = 6,
          workers: int | None = None, policies: tuple = ("pid", "paden_panja"),
          env_kwargs: dict | None = None, demand_robot: RobotParams | None = None,
          progress: bool | str = False) -> dict:
    """RMS error against heave-sine frequency, PID and Paden-Panja, with fitted slopes.

    ``amplitude`` [m] of the heave sines, ``periods_run`` periods each; ``policies``: the
    point-to-point and the tracking controller (names or factories named ``pid`` and
    ``paden_panja``); ``env_kwargs``: the environment's arguments (default: the kit's);
    ``demand_robot``: the drawing whose drive limits decide which points are feasible
    (default: the environment's robot's drawing, else ``params``). Slopes and their ratio are
    given over all ten points and over the feasible ones only (``feasible_*``). ``progress``:
    as :func:`~experiments.harness.run_comparison`'s."""
    periods = paper_fig10_periods()
    kwargs = dict(env_kwargs or {})
    tasks = [Task(f"heave_{p:.3f}s", "PRS3-Track-v0",
                  HeaveSine.about_home(params, amplitude, p, periods_run * p), seed=0,
                  env_kwargs=kwargs)
             for p in periods]
    results = run_comparison(list(policies), tasks, workers=workers,
                             keep_traces=False, progress=progress)
    freq = 1.0 / periods
    robot = kwargs.get("robot")
    limits = demand_robot or (robot.design() if isinstance(robot, RobotParams) else params)
    demand = [drive_demand(limits, amplitude, f) for f in freq]
    feasible = np.array([d["feasible"] > 0.5 for d in demand])
    out: dict[str, Any] = {"frequency_hz": freq.tolist(), "amplitude_m": amplitude,
                           "demand": demand, "feasible": feasible.tolist()}
    for name in ("pid", "paden_panja"):
        rms = np.array([np.sqrt(np.mean(np.square(r.metrics["rms_error_m"])))
                        for r in results if r.policy == name])
        slope, intercept = _slope(freq, rms)
        f_slope, f_intercept = _slope(freq[feasible], rms[feasible])
        out[name] = {"rms_m": rms.tolist(), "slope_m_per_hz": slope, "intercept_m": intercept,
                     "feasible_slope_m_per_hz": f_slope, "feasible_intercept_m": f_intercept}
    out["slope_ratio"] = out["pid"]["slope_m_per_hz"] / out["paden_panja"]["slope_m_per_hz"]
    out["feasible_slope_ratio"] = (out["pid"]["feasible_slope_m_per_hz"]
                                   / out["paden_panja"]["feasible_slope_m_per_hz"])
    out["failures"] = sorted({r.metrics["failure"] for r in results if r.metrics["failure"]})
    return out


def velocity_estimator_effect(params: RobotParams, cutoffs_hz: tuple[float, ...],
                              amplitude: float = 0.02, period: float = 0.5,
                              workers: int | None = None, progress: bool | str = False
                              ) -> list[dict[str, float]]:
    """Paden-Panja's RMS slider error [m] on a heave sine (default Fig. 10's fastest: 20 mm,
    2 Hz), with the bundled identified model and with the rigid-body model, for each velocity
    filter cut-off [Hz] (``math.inf``: the plain backward difference)."""
    ref = HeaveSine.about_home(params, amplitude, period, 6 * period)
    rows = []
    for cutoff in cutoffs_hz:
        task = Task("sine", "PRS3-Track-v0", ref, env_kwargs={"velocity_cutoff_hz": cutoff})
        full, rigid = run_comparison([LabPolicy("paden_panja", False),
                                      LabPolicy("paden_panja", True)], [task], workers=workers,
                                     keep_traces=False,
                                     progress=_phase(progress, f"cut-off {cutoff:g} Hz"))
        rows.append({"cutoff_hz": cutoff,
                     "identified_rms_m": float(np.sqrt(np.mean(np.square(
                         full.metrics["rms_error_m"])))),
                     "rigid_body_rms_m": float(np.sqrt(np.mean(np.square(
                         rigid.metrics["rms_error_m"]))))})
    return rows


# --- the paper_lab ablation ------------------------------------------------------------------

@dataclass(frozen=True)
class AblationRow:
    """One condition of the ablation: its name, what it is, and its measured tables."""

    name: str
    description: str
    table5: dict[str, dict[str, list[float]]]   # law -> {"mean_m": [3], "rms_m": [3]}
    table6: dict[str, dict[str, list[float]]]
    fig10: dict[str, Any]
    failures: list[str]


def _summaries(results: list[EpisodeResult]) -> dict[str, dict[str, list[float]]]:
    return {r.policy: {"mean_m": list(r.metrics["mean_error_m"]),
                       "rms_m": list(r.metrics["rms_error_m"])} for r in results}


def _phase(progress: bool | str, part: str) -> bool | str:
    """The progress label of one part of a phase (False: none)."""
    if not progress:
        return False
    return f"{progress}: {part}" if isinstance(progress, str) else part


def _ablation_row(name: str, description: str, policy, env_kwargs: dict, params: RobotParams,
                  workers: int | None, fig10_periods: int, progress: bool | str = False
                  ) -> AblationRow:
    p2p = Task("point_to_point", "PRS3-PointToPoint-v0", point_to_point_reference(params),
               env_kwargs=env_kwargs)
    track = Task("tracking", "PRS3-Track-v0", tracking_reference(params), env_kwargs=env_kwargs)
    t5 = run_comparison([policy(n) for n in PAPER_TABLE5], [p2p], workers=workers,
                        keep_traces=False, progress=_phase(progress, f"{name}, Table 5"))
    t6 = run_comparison([policy(n) for n in PAPER_TABLE6], [track], workers=workers,
                        keep_traces=False, progress=_phase(progress, f"{name}, Table 6"))
    f10 = fig10(params, 0.02, fig10_periods, workers, (policy("pid"), policy("paden_panja")),
                env_kwargs, progress=_phase(progress, f"{name}, Fig. 10"))
    failures = sorted({r.metrics["failure"] for r in t5 + t6 if r.metrics["failure"]}
                      | set(f10["failures"]))
    return AblationRow(name, description, _summaries(t5), _summaries(t6), f10, failures)


def ablation(params: RobotParams | None = None, workers: int | None = None,
             conditions: list[PaperLab] | None = None, fig10_periods: int = 6,
             scratch: bool = True, progress: bool | str = False) -> list[AblationRow]:
    """Tables 5 and 6 and Fig. 10 (20 mm sines) under each paper_lab condition (default: none,
    each ingredient alone, all), plus with ``scratch`` the issue's scratch check: the bundled
    model's mass matrix times :data:`SCRATCH_MASS_SCALE` with a payload of
    :data:`SCRATCH_LOAD_N` per slider, alone and with the rest of paper_lab's loop."""
    from experiments.paper_lab import LABELS as INGREDIENT_LABELS

    params = params or RobotParams.default()
    rows = []
    for lab in conditions or ablation_conditions():
        text = ("the kit's standard condition" if not lab.on else
                "; ".join(INGREDIENT_LABELS[i] for i in lab.on))
        rows.append(_ablation_row(lab.name, text, lab.policy, lab.env_kwargs(), params, workers,
                                  fig10_periods, progress))
    if scratch:
        payload = SCRATCH_LOAD_N * 3.0 / params.gravity
        heavy = with_payload(RobotParams.default_as_built(), payload)

        def scaled(name: str) -> ScaledInertiaPolicy:
            return ScaledInertiaPolicy(name, SCRATCH_MASS_SCALE)

        rows.append(_ablation_row(
            "scratch", f"issue 21's scratch sizes: model M x {SCRATCH_MASS_SCALE}, payload "
            f"{payload:.1f} kg ({SCRATCH_LOAD_N:.0f} N per slider); 5 ms, 20 Hz",
            scaled, {"robot": heavy}, params, workers, fig10_periods, progress))
        lab = PaperLab(rigid_body_model=False, payload=False)
        rows.append(_ablation_row(
            "scratch+timing+estimator", "the scratch sizes with paper_lab's loop timing and "
            "velocity estimator", scaled, {**lab.env_kwargs(), "robot": heavy}, params,
            workers, fig10_periods, progress))
    return rows


# --- every run of the page ------------------------------------------------------------------

@dataclass(frozen=True)
class PaperRuns:
    """Every measurement ``make paper``'s page reports, on the robot file's drawing ``params``
    (what the controllers know) and the as-built robot ``plant`` (what they control).

    ``table5``/``table6``: the paper's laws on the standard point-to-point and tracking tasks
    (with traces, for Figs. 7-9); ``printed``: inverse dynamics as Table 4 prints it, on the
    tracking task; ``everything``: the nine controllers on both tasks (no traces); ``sweep``:
    Fig. 10 (:func:`fig10`) at each of :data:`SWEEP_AMPLITUDES` [m]; ``no_limit``/``mains``:
    the largest amplitude's sweep with the speed limit removed (a 5 kV bus) and with a 230 V
    mains bus (:data:`MAINS_230_BUS_VOLTAGE`); ``velocity``: :func:`velocity_estimator_effect`
    at the kit's cut-off, 50 Hz and none; ``ablation``: :func:`ablation`'s rows; ``elapsed_s``:
    the wall time of all of it [s]."""

    params: RobotParams
    plant: RobotParams
    table5: list[EpisodeResult]
    table6: list[EpisodeResult]
    printed: EpisodeResult
    everything: list[EpisodeResult]
    sweep: dict[float, dict[str, Any]]
    no_limit: dict[str, Any]
    mains: dict[str, Any]
    velocity: list[dict[str, float]]
    ablation: list[AblationRow]
    elapsed_s: float

    @property
    def fig10(self) -> dict[str, Any]:
        """Fig. 10 at the paper's scale: the 20 mm sweep."""
        return self.sweep[0.02]

    @property
    def largest_amplitude(self) -> float:
        return max(self.sweep)


def run_all(workers: int | None = None, progress: bool = False) -> PaperRuns:
    """Run every experiment of the page (:class:`PaperRuns`), ``workers`` processes at a time
    (default: one per core); ``progress``: report each part's episodes and steps on stderr as
    it runs (:class:`~experiments.progress.Progress`, named ``paper: <part>``)."""
    say: bool | str = "paper" if progress else False
    import baselines

    params = RobotParams.default()
    plant = RobotParams.default_as_built()
    start = time.perf_counter()
    p2p = Task("point_to_point", "PRS3-PointToPoint-v0", point_to_point_reference(params))
    track = Task("tracking", "PRS3-Track-v0", tracking_reference(params))
    table5 = run_comparison(list(PAPER_TABLE5), [p2p], workers=workers,
                            progress=_phase(say, "Table 5"))
    table6 = run_comparison(list(PAPER_TABLE6), [track], workers=workers,
                            progress=_phase(say, "Table 6"))
    printed = evaluate(printed_inverse_dynamics, track)
    everything = run_comparison(list(baselines.NAMES), [p2p, track], workers=workers,
                                keep_traces=False, progress=_phase(say, "the nine laws"))
    sweep = {a: fig10(params, amplitude=a, workers=workers,
                      progress=_phase(say, f"Fig. 10, {1e3 * a:g} mm sines"))
             for a in SWEEP_AMPLITUDES}
    large = max(SWEEP_AMPLITUDES)
    bundled = (BundledModelPolicy("pid"), BundledModelPolicy("paden_panja"))
    no_limit = fig10(params, amplitude=large, workers=workers, policies=bundled,
                     env_kwargs={"robot": plant.replace(amplifier_bus_voltage=5000.0)},
                     progress=_phase(say, "Fig. 10 without the bus limit"))
    mains = fig10(params, amplitude=large, workers=workers, policies=bundled,
                  env_kwargs={"robot": plant.replace(
                      amplifier_bus_voltage=MAINS_230_BUS_VOLTAGE)},
                  progress=_phase(say, "Fig. 10 on a 230 V bus"))
    velocity = velocity_estimator_effect(params, (KIT_VELOCITY_CUTOFF_HZ, 50.0, math.inf),
                                         workers=workers,
                                         progress=_phase(say, "velocity estimator"))
    rows = ablation(params, workers, progress=_phase(say, "the lab"))
    return PaperRuns(params, plant, table5, table6, printed, everything, sweep, no_limit, mains,
                     velocity, rows, time.perf_counter() - start)


def short_reference_task(params: RobotParams, duration: float, env_kwargs: dict) -> Task:
    """The standard tracking task cut to ``duration`` [s] (for tests of the mechanism)."""
    return Task("tracking", "PRS3-Track-v0",
                replace(tracking_reference(params), duration=duration), env_kwargs=env_kwargs)


__all__ = ["LABELS", "MAINS_230_BUS_VOLTAGE", "PAPER_TABLE5", "PAPER_TABLE6", "SWEEP_AMPLITUDES",
           "AblationRow", "BundledModelPolicy", "PaperRuns", "ScaledInertiaModel",
           "ScaledInertiaPolicy", "ablation", "drive_demand", "fig10", "printed_inverse_dynamics",
           "run_all", "velocity_estimator_effect"]
