"""The nine controllers as registry entries: build one by name (safe-control-gym style).

``make(name, env=env)`` builds a controller for an environment (its robot file and observation
layout), or for a robot file and layout given directly, with the bundled identified dynamic
model by default and the gains of ``baselines/gains.toml``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from baselines.controller import ClassicalController
from baselines.controllers import (
    PDG,
    PDG0,
    PID,
    InverseDynamicsIntegral,
    InverseDynamicsPTP,
    InverseDynamicsTracking,
    PadenPanja,
    SadeghHorowitz,
    SlotineLi,
)
from prs3_env.observation import ObsLayout
from prs3_env.robot.dynamics import DynamicModel
from prs3_env.robot.params import RobotParams

CONTROLLERS: dict[str, type[ClassicalController]] = {
    cls.name: cls for cls in (PDG, PDG0, PID, PadenPanja, SlotineLi, SadeghHorowitz,
                              InverseDynamicsPTP, InverseDynamicsTracking,
                              InverseDynamicsIntegral)}
NAMES: tuple[str, ...] = tuple(CONTROLLERS)
POINT_TO_POINT = ("pd_g", "pd_g0", "pid", "inverse_dynamics_ptp")
TRACKING = ("paden_panja", "slotine_li", "sadegh_horowitz", "inverse_dynamics_tracking",
            "inverse_dynamics_integral")


def resolve_model(params: RobotParams, model: DynamicModel | str | Path | None
                  ) -> DynamicModel:
    """The dynamic model a controller uses.

    ``None`` or ``"identified"``: the bundled identified model (only for the bundled robot
    file); ``"truth"``: the robot file's own model; a path: an identified-model file
    (``prs3 identify``); or a :class:`~prs3_env.robot.dynamics.DynamicModel`.
    """
    if isinstance(model, DynamicModel):
        chosen = model
    elif model is None or model == "identified":
        chosen = DynamicModel.default()
        if chosen.params.file_hash() != params.file_hash():
            raise ValueError("the bundled identified model is of the bundled robot file, not "
                             "of this robot: identify yours (prs3 identify --robot FILE --out "
                             "MODEL) and pass model=MODEL, or pass model='truth'")
    elif model == "truth":
        chosen = DynamicModel.from_params(params)
    else:
        chosen = DynamicModel.load(model)
    if chosen.params.file_hash() != params.file_hash():
        raise ValueError("the dynamic model was made for another robot file than the "
                         "environment's")
    return chosen


def make(name: str, env: Any = None, model: DynamicModel | str | Path | None = None,
         gains: Mapping[str, float] | str | Path | None = None,
         params: RobotParams | None = None,
         layout: ObsLayout | None = None) -> ClassicalController:
    """A controller by name (see ``NAMES``) for an environment, or for a robot file ``params``
    (default: the bundled one) and an observation ``layout`` (default: the standard one);
    ``gains``: a gain set's name, a gain file's path or values (:class:`ClassicalController`)."""
    if name not in CONTROLLERS:
        raise KeyError(f"unknown controller {name!r}; choose one of {list(NAMES)}")
    if env is not None:
        unwrapped = env.unwrapped
        params, layout = unwrapped.params, unwrapped.obs_layout
    params = params or RobotParams.default()
    return CONTROLLERS[name](params, resolve_model(params, model), gains, layout)


@dataclass(frozen=True)
class WithGains:
    """Baseline ``name`` at the gain set ``gains`` (a set's name or a gain file's path,
    ``prs3 tune --out``): a picklable policy factory for the harness and the bridge, named as
    the law so that result tables keep the law's name."""

    name: str
    gains: str

    def __post_init__(self) -> None:
        if self.name not in CONTROLLERS:
            raise KeyError(f"unknown controller {self.name!r}; choose one of {list(NAMES)}")

    @property
    def __name__(self) -> str:
        return self.name

    def __call__(self, params: RobotParams, layout: ObsLayout | None = None
                 ) -> ClassicalController:
        return make(self.name, params=params, layout=layout, gains=self.gains)
