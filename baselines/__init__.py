"""The classical controllers of Vallés et al. (2012) as policies (Tables 2-4).

``baselines.make(name, env=env)`` builds one, using the bundled identified dynamic model by
default, with the gains of ``baselines/gains.toml``; ``baselines.NAMES`` lists them. Every
controller has the policy interface of the RL agents (``predict``/``reset``, see
:mod:`baselines.common`) and reads the observation only through the environment's layout.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from baselines.common import ClassicalController, Policy, load_gains
from baselines.controllers import CONTROLLERS, POINT_TO_POINT, TRACKING
from prs3_env.dynamics import DynamicModel, robot_hash
from prs3_env.params import RobotParams

NAMES: tuple[str, ...] = tuple(CONTROLLERS)


def resolve_model(params: RobotParams, model: DynamicModel | str | Path | None
                  ) -> DynamicModel:
    """The dynamic model a controller uses.

    ``None`` or ``"identified"``: the bundled identified model (only for the bundled robot
    file); ``"truth"``: the robot file's own ground-truth model; a path: an identified-model
    file (``prs3 identify``); or a :class:`DynamicModel`.
    """
    if isinstance(model, DynamicModel):
        chosen = model
    elif model is None or model == "identified":
        chosen = DynamicModel.default()
        if robot_hash(chosen.params) != robot_hash(params):
            raise ValueError("the bundled identified model is of the bundled robot file, not "
                             "of this robot: identify yours (prs3 identify --robot FILE --out "
                             "MODEL) and pass model=MODEL, or pass model='truth'")
    elif model == "truth":
        chosen = DynamicModel.from_params(params)
    else:
        chosen = DynamicModel.load(model)
    if robot_hash(chosen.params) != robot_hash(params):
        raise ValueError("the dynamic model was made for another robot file than the "
                         "environment's")
    return chosen


def make(name: str, env: Any = None, model: DynamicModel | str | Path | None = None,
         gains: Mapping[str, float] | None = None,
         params: RobotParams | None = None) -> ClassicalController:
    """A controller by name (see ``NAMES``) for an environment (or a robot file ``params``)."""
    if name not in CONTROLLERS:
        raise KeyError(f"unknown controller {name!r}; choose one of {list(NAMES)}")
    layout = None
    if env is not None:
        unwrapped = env.unwrapped
        params = unwrapped.params
        layout = unwrapped.obs_layout
    params = params or RobotParams.default()
    return CONTROLLERS[name](params, resolve_model(params, model), gains, layout)


__all__ = ["NAMES", "POINT_TO_POINT", "TRACKING", "ClassicalController", "Policy",
           "load_gains", "make", "resolve_model"]
