"""The gains of the nine controllers: one derivation rule, and the named gain sets.

**The rule.** Each slider behaves like a mass ``M0`` (the robot file's
``slider_effective_mass``: reflected rotor, carriage, rod and a third of the platform). Every
law's gains are set so that its nominal error dynamics are the same second-order system,
``e'' + 2 zeta w e' + w^2 e = 0``, at a closed-loop bandwidth ``w`` [rad/s] and damping ratio
``zeta`` (:func:`derive_gains`):

=============================  ==============================================================
law                            gains from (w, zeta)
=============================  ==============================================================
PD+G, PD+G0, Paden-Panja       ``Kp = M0 w^2``, ``Kd = 2 zeta w M0``
PID                            as PD, ``Ki = Kp w / 5`` (integral corner a fifth of w)
Slotine-Li                     ``Kd = 2 zeta w M0``, ``lambda = w / (2 zeta)``: the sliding
                               term ``-Kd (e' + lambda e)`` is that PD
Sadegh-Horowitz                ``Kd = 2 zeta w M0``, ``lambda = w / (4 zeta)``,
                               ``Kp = M0 w^2 / 2``: ``Kp + Kd lambda = M0 w^2``
inverse dynamics (ptp, track)  ``Kp = w^2``, ``Kd = 2 zeta w`` (the outer loop acts on
                               accelerations)
inverse dynamics + integral    as inverse dynamics, ``Ki = Kp w / 5``
=============================  ==============================================================

so that no two laws differ by gain bookkeeping: at equal (w, zeta) every law has the same
stiffness and damping, and what remains is the law's structure. Integral terms are clamped at
:data:`INTEGRAL_LIMIT`.

**The gain sets.** ``"tuned"`` (``baselines/gains.toml``, the default): each law's (w, zeta)
chosen by ``prs3 tune`` with one objective on the robustness protocol's training plants and
references; the file records how (``[provenance.<law>]``). ``"hand"``
(``baselines/gains_hand.toml``): the kit's earlier hand-picked gains, kept for comparison.
A gain set may also be the path of a gain file ``prs3 tune --out FILE`` wrote.
"""

from __future__ import annotations

import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

from prs3_env.robot.params import RobotParams

GAIN_SETS = {"tuned": "gains.toml", "hand": "gains_hand.toml"}
#: Clamp of the integral laws' integral force [N]: about five times the weight a slider carries.
INTEGRAL_LIMIT = 150.0
#: Integral corner of the integral laws, as a fraction of the bandwidth.
INTEGRAL_CORNER = 1.0 / 5.0

_FORCE_PD = ("pd_g", "pd_g0", "paden_panja")
_ACCEL_PD = ("inverse_dynamics_ptp", "inverse_dynamics_tracking")


def derive_gains(name: str, params: RobotParams, omega: float,
                 zeta: float = 1.0) -> dict[str, float]:
    """The gains of law ``name`` for error dynamics at bandwidth ``omega`` [rad/s] and damping
    ratio ``zeta`` on the robot ``params`` (see the module table), SI units."""
    if not (math.isfinite(omega) and omega > 0.0):
        raise ValueError(f"omega must be a positive bandwidth in rad/s, got {omega!r}")
    if not (math.isfinite(zeta) and zeta > 0.0):
        raise ValueError(f"zeta must be a positive damping ratio, got {zeta!r}")
    m0 = params.slider_effective_mass
    kp_force, kd_force = m0 * omega**2, 2.0 * zeta * omega * m0
    if name in _FORCE_PD:
        return {"kp": kp_force, "kd": kd_force}
    if name == "pid":
        return {"kp": kp_force, "kd": kd_force, "ki": kp_force * omega * INTEGRAL_CORNER,
                "integral_limit": INTEGRAL_LIMIT}
    if name == "slotine_li":
        return {"kd": kd_force, "lambda": omega / (2.0 * zeta)}
    if name == "sadegh_horowitz":
        return {"kp": kp_force / 2.0, "kd": kd_force, "lambda": omega / (4.0 * zeta)}
    if name in _ACCEL_PD:
        return {"kp": omega**2, "kd": 2.0 * zeta * omega}
    if name == "inverse_dynamics_integral":
        return {"kp": omega**2, "kd": 2.0 * zeta * omega,
                "ki": omega**3 * INTEGRAL_CORNER, "integral_limit": INTEGRAL_LIMIT}
    raise KeyError(f"no gain rule for controller {name!r}")


#: A gain set: a name of :data:`GAIN_SETS`, or the path of a gain file (``prs3 tune --out``).
GainSet = str | Path


def gain_set_label(gain_set: GainSet) -> str:
    """Where a gain set's values come from, for messages: the package file or the path."""
    return f"baselines/{GAIN_SETS[gain_set]}" if gain_set in GAIN_SETS else str(gain_set)


def _read(gain_set: GainSet) -> dict[str, Any]:
    if isinstance(gain_set, str) and gain_set in GAIN_SETS:
        text = resources.files("baselines").joinpath(GAIN_SETS[gain_set]).read_text()
        return tomllib.loads(text)
    path = Path(gain_set)
    if not path.is_file():
        raise KeyError(f"unknown gain set {str(gain_set)!r}: neither a set's name "
                       f"({', '.join(sorted(GAIN_SETS))}) nor a gain file")
    try:
        return tomllib.loads(path.read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ValueError(f"gain file {path}: not a readable TOML file ({exc})") from exc


def load_gains(name: str | None = None, gain_set: GainSet = "tuned") -> dict[str, Any]:
    """The gains of a gain set (a name of :data:`GAIN_SETS` or a gain file's path): every
    law's (a dict per law), or law ``name``'s (SI units)."""
    doc = _read(gain_set)
    doc.pop("provenance", None)
    if name is None:
        return doc
    if name not in doc:
        raise KeyError(f"no gains for controller {name!r} in {gain_set_label(gain_set)}")
    return dict(doc[name])


def gain_provenance(name: str, gain_set: GainSet = "tuned") -> dict[str, Any]:
    """How law ``name``'s gains in a gain set were obtained (``[provenance.<law>]``), or an
    empty dict for a set without provenance records."""
    return dict(_read(gain_set).get("provenance", {}).get(name, {}))
