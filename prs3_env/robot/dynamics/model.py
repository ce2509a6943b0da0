"""The dynamic model ``M(q) qdd + C(q, qd) qd + G(q) + F(qd) = tau`` of the 3-PRS (eq. 11).

:class:`DynamicModel` holds a robot's geometry and drive constants (its robot file) and the
values of its base parameters (the robot file's own, or identified from logged runs). Two
evaluations of the same parameters:

* one state, for control: :meth:`DynamicModel.terms` (M, C qd, G and ``C(q, qd) v`` in one
  compiled pass, tens of microseconds; :mod:`prs3_env.robot.dynamics.kernel`), and
  :meth:`~DynamicModel.gravity`, :meth:`~DynamicModel.mass_matrix`,
  :meth:`~DynamicModel.coriolis` built on it;
* many states, for identification and feed-forward: :meth:`DynamicModel.inverse_dynamics`
  (the regressor, ``K(q, qd, qdd) Phi``, friction included).

Model files (schema :data:`MODEL_SCHEMA`) are JSON: base-parameter names, values, standard
deviations, their combinations of standard parameters, the robot file and its hash, metadata.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from prs3_env.robot import kinematics
from prs3_env.robot.dynamics.base import BaseParameters, base_parameters
from prs3_env.robot.dynamics.parameters import (
    N_STANDARD,
    standard_parameter_names,
    standard_parameters,
)
from prs3_env.robot.dynamics.regressor import regressor
from prs3_env.robot.params import RobotParams

if TYPE_CHECKING:  # the kernel imports numba: at run time only on first use
    from prs3_env.robot.dynamics.kernel import KernelConstants

MODEL_SCHEMA = "prs3-dynamic-model/1"
BUNDLED_MODEL = Path(__file__).resolve().parents[2] / "models" / "upv_3prs_identified.json"


@dataclass(frozen=True)
class DynamicTerms:
    """The model's terms at one state (slider coordinates, SI units).

    mass_matrix: M(q) (3, 3) [kg], rotor inertia included; coriolis: C(q, qd) qd (3,) [N], or
    None when not asked for; gravity: G(q) (3,) [N]; coriolis_times: ``C(q, qd) v`` [N] for each
    requested ``v``, with the Christoffel-symbol C (``M' - 2 C`` skew-symmetric).
    """

    mass_matrix: NDArray[np.float64]
    coriolis: NDArray[np.float64] | None
    gravity: NDArray[np.float64]
    coriolis_times: tuple[NDArray[np.float64], ...] = ()


@dataclass(frozen=True)
class DynamicModel:
    """``M(q) qdd + C(q, qd) qd + G(q) + F(qd) = tau`` in slider coordinates, SI units.

    ``params`` gives the geometry (kinematics) and the drive constants that turn forces into
    volts; ``base`` and ``values`` the dynamics (the robot file's own or identified); ``std``
    the standard deviations of identified values (NaN for those held at their prior).
    """

    params: RobotParams
    base: BaseParameters
    values: NDArray[np.float64]
    std: NDArray[np.float64] | None = None
    source: str = "ground truth"
    metadata: dict[str, Any] | None = None
    _kernel: KernelConstants | None = field(init=False, repr=False, compare=False)
    _drives: dict[str, NDArray[np.float64]] = field(init=False, repr=False, compare=False)
    _last_gravity: tuple[bytes, NDArray[np.float64]] | None = field(init=False, repr=False,
                                                                    compare=False)

    def __post_init__(self) -> None:
        values = np.array(self.values, dtype=float)  # its own copy, read-only: the caches
        if values.shape != (self.base.rank,) or not np.all(np.isfinite(values)):
            raise ValueError(f"DynamicModel.values must be {self.base.rank} finite numbers")
        values.flags.writeable = False  # below are functions of it
        object.__setattr__(self, "values", values)
        object.__setattr__(self, "_kernel", None)
        object.__setattr__(self, "_drives", {})
        object.__setattr__(self, "_last_gravity", None)

    @classmethod
    def from_params(cls, params: RobotParams) -> DynamicModel:
        """The model of a robot file's own values (ground truth for a simulated robot)."""
        base = base_parameters(params)
        return cls(params, base, base.of(standard_parameters(params)), source="robot file",
                   metadata={"robot_hash": params.file_hash()})

    # --- one state: the compiled kernel ---------------------------------------------------
    def _constants(self) -> KernelConstants:
        """The kernel's constants, built on first use (importing numba only then)."""
        kernel = self._kernel
        if kernel is None:
            from prs3_env.robot.dynamics.kernel import kernel_constants

            # An equivalent standard parameter vector: the kept parameters take the base
            # values, the folded ones zero. It gives exactly the same forces.
            phi = np.zeros(N_STANDARD)
            phi[self.base.independent] = self.values
            kernel = kernel_constants(self.params, phi)
            object.__setattr__(self, "_kernel", kernel)
        return kernel

    def terms(self, q: ArrayLike, qd: ArrayLike, pose: ArrayLike | None = None, *,
              velocities: tuple[ArrayLike, ...] = (), coriolis: bool = True) -> DynamicTerms:
        """M, C qd, G and ``C(q, qd) v`` for each ``v`` in ``velocities``, at one state.

        q [m], qd [m/s]; ``pose`` (z [m], roll, pitch [rad]), if known (e.g. from the
        observation), saves the forward kinematics. ``coriolis=False`` skips ``C qd`` (None),
        which the passivity-based laws do not use. ``C(q, qd) v`` is the Christoffel form:
        with ``c(x) = C(q, x) x`` quadratic in x, ``C(q, qd) v = (c(qd + v) - c(qd - v)) / 4``.
        """
        from prs3_env.robot.dynamics.kernel import terms_kernel

        if pose is None:
            pose = kinematics.forward(self.params, np.asarray(q, dtype=float))
        # always C-contiguous float64: one compiled specialisation serves every caller
        vels = np.ascontiguousarray(np.reshape(np.asarray(velocities, dtype=float), (-1, 3)))
        m_mat, c, g, cv = terms_kernel(*self._constants(),
                                       np.ascontiguousarray(pose, dtype=float),
                                       np.ascontiguousarray(qd, dtype=float), vels,
                                       bool(coriolis))
        return DynamicTerms(m_mat, c if coriolis else None, g, tuple(cv))

    def gravity(self, q: ArrayLike, pose: ArrayLike | None = None) -> NDArray[np.float64]:
        """G(q) [N]: the slider forces that hold the robot still at slider positions q [m],
        shape (3,) or (N, 3) (eq. 13). ``pose``: the task pose(s) of q, if known."""
        q = np.asarray(q, dtype=float)
        if q.ndim == 2:
            poses = [None] * len(q) if pose is None else np.asarray(pose, dtype=float)
            return np.array([self.gravity(qi, pi) for qi, pi in zip(q, poses, strict=True)])
        # the bridge asks for G at one state several times a cycle (its checks, motions and
        # predictions): the last one is kept, keyed by the state's bytes
        key = q.tobytes() + (b"" if pose is None else np.asarray(pose, dtype=float).tobytes())
        last = self._last_gravity
        if last is None or last[0] != key:
            last = (key, self.terms(q, np.zeros(3), pose, coriolis=False).gravity)
            object.__setattr__(self, "_last_gravity", last)
        return last[1].copy()

    def mass_matrix(self, q: ArrayLike, pose: ArrayLike | None = None) -> NDArray[np.float64]:
        """M(q) [kg] (3, 3), rotor inertia included (eqs. 14-17)."""
        return self.terms(q, np.zeros(3), pose, coriolis=False).mass_matrix

    def coriolis(self, q: ArrayLike, qd: ArrayLike,
                 pose: ArrayLike | None = None) -> NDArray[np.float64]:
        """The vector C(q, qd) qd [N] (eq. 18)."""
        c = self.terms(q, qd, pose).coriolis
        assert c is not None
        return c

    # --- many states: the regressor -------------------------------------------------------
    def inverse_dynamics(self, q: ArrayLike, qd: ArrayLike, qdd: ArrayLike) -> NDArray:
        """Slider forces [N] for positions [m], velocities [m/s] and accelerations [m/s^2],
        friction included; shapes (3,) or (N, 3)."""
        single = np.ndim(q) == 1 and np.ndim(qd) == 1 and np.ndim(qdd) == 1
        k_mat = self.base.reduce(regressor(self.params, q, qd, qdd))
        tau = k_mat @ self.values
        return tau[0] if single else tau

    def friction(self, qd: ArrayLike) -> NDArray:
        """F(qd) [N]: viscous and Coulomb friction of the drives at slider rates qd [m/s]."""
        qd = np.asarray(qd, dtype=float)
        fv, fc = self._drive("viscous"), self._drive("coulomb")
        return fv * qd + fc * np.sign(qd)

    def _drive(self, kind: str) -> NDArray:
        """Per-axis drive parameter from the base parameters (0 if it was not identifiable),
        found once per model (a read-only array)."""
        out = self._drives.get(kind)
        if out is None:
            names = standard_parameter_names()
            out = np.zeros(3)
            for i in range(3):
                j = names.index(f"drive{i}.{kind}")
                hit = np.flatnonzero(self.base.independent == j)
                if len(hit):
                    out[i] = self.values[hit[0]]
            out.flags.writeable = False
            self._drives[kind] = out
        return out

    # --- volts -----------------------------------------------------------------------------
    def force_to_volts(self, force: ArrayLike) -> NDArray:
        """Amplifier command [V] for slider forces [N] below current saturation."""
        return np.asarray(force, dtype=float) / self.params.force_per_volt

    def volts_to_force(self, volts: ArrayLike) -> NDArray:
        """Slider forces [N] for amplifier commands [V] (saturation at the peak current)."""
        v = np.asarray(volts, dtype=float)
        peak = self.params.amplifier_peak_current
        current = np.minimum(np.maximum(v * self.params.amplifier_gain, -peak), peak)
        return current * self.params.force_per_current

    # --- files -----------------------------------------------------------------------------
    def save(self, path: str | Path) -> None:
        """Write the model as JSON: base-parameter names, values, std, combination, metadata."""
        stds = self.std if self.std is not None else [math.nan] * len(self.values)
        doc = {
            "schema": MODEL_SCHEMA, "source": self.source,
            "robot": self.params.to_toml_string(), "robot_hash": self.params.file_hash(),
            "standard_names": list(standard_parameter_names()),
            "base": [{"name": n, "unit": u, "index": int(i), "value": float(v),
                      "std": None if self.std is None else float(s)}
                     for n, u, i, v, s in zip(self.base.names, self.base.units,
                                              self.base.independent, self.values, stds,
                                              strict=True)],
            "combination": self.base.combination.tolist(),
            "metadata": self.metadata or {},
        }
        Path(path).write_text(json.dumps(doc, indent=1) + "\n")

    @classmethod
    def default(cls) -> DynamicModel:
        """The bundled identified model of the bundled robot file (``prs3_env/models``), made by
        the command in its metadata (``prs3 identify``); the baselines use it by default."""
        return cls.load(BUNDLED_MODEL)

    @classmethod
    def load(cls, path: str | Path) -> DynamicModel:
        """Read a model file written by :meth:`save` (JSON data only; nothing is executed)."""
        path = Path(path)
        try:
            doc = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"cannot read dynamic model {path}: {exc}") from exc
        if doc.get("schema") != MODEL_SCHEMA:
            raise ValueError(f"{path} is not a prs3 dynamic model (schema "
                             f"{doc.get('schema')!r}, expected {MODEL_SCHEMA!r})")
        if list(doc["standard_names"]) != list(standard_parameter_names()):
            raise ValueError(f"{path} was made for another parameterisation")
        params = RobotParams.from_toml_string(doc["robot"], origin=f"{path} [robot]",
                                              check_ranges=False)
        if params.file_hash() != doc["robot_hash"]:
            raise ValueError(f"{path}: the embedded robot file does not match its hash")
        entries = doc["base"]
        base = BaseParameters(
            independent=np.array([e["index"] for e in entries], dtype=np.intp),
            combination=np.array(doc["combination"], dtype=float),
            names=tuple(e["name"] for e in entries), units=tuple(e["unit"] for e in entries))
        values = np.array([e["value"] for e in entries], dtype=float)
        stds = [e["std"] for e in entries]
        std = None if any(s is None for s in stds) else np.array(stds, dtype=float)
        return cls(params, base, values, std, doc.get("source", "file"), doc.get("metadata"))
