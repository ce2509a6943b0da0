"""The classical controllers of Vallés et al. (2012) as policies (Tables 2-4).

``baselines.make(name, env=env)`` builds one, using the bundled identified dynamic model by
default, with the gains of ``baselines/gains.toml``; ``baselines.NAMES`` lists them. Every
controller has the policy interface of the RL agents (:class:`prs3_env.policy.Policy`:
``predict``/``reset`` and its ``obs_layout``) and reads the observation only through that layout.

* :mod:`baselines.controller`: the base class; :mod:`baselines.controllers`: the nine laws;
* :mod:`baselines.gains`: the gain file; :mod:`baselines.registry`: ``make`` by name.
"""

from baselines.controller import ClassicalController
from baselines.gains import load_gains
from baselines.registry import (
    CONTROLLERS,
    NAMES,
    POINT_TO_POINT,
    TRACKING,
    WithGains,
    make,
    resolve_model,
)

__all__ = ["CONTROLLERS", "NAMES", "POINT_TO_POINT", "TRACKING", "ClassicalController",
           "WithGains", "load_gains", "make", "resolve_model"]
