"""MuJoCo's C library called from compiled code, and the memory it works on.

The plant's control period (the drives' update, ``mj_step`` and ``mj_kinematics`` at every
physics step, the loop-closure check) runs in one numba-compiled function per period
(:mod:`prs3_env.sim.period`) that calls MuJoCo's C functions directly, without the Python
bindings and without holding the GIL, so that threads can step several plants truly in parallel.

* :data:`mj_step` and :data:`mj_kinematics` are the C functions, declared to numba by name
  (resolved in MuJoCo's own shared library, which this module makes visible to numba's linker),
  so that functions calling them can be cached like any other.
* The compiled code reads and writes MuJoCo's buffers through their addresses: :func:`f64_at`
  and :func:`i32_at` turn an address into a pointer that ``numba.carray`` views as an array.
  Addresses come from :func:`array_address` and :func:`timestep_address` at the time of use:
  they belong to one ``MjModel`` / ``MjData`` pair and are never stored in a pickle.
"""

from __future__ import annotations

import ctypes
import glob
import os
from functools import cache
from typing import Any

import llvmlite.binding as llvm
import mujoco
import numpy as np
from numba import types
from numba.extending import intrinsic


@cache
def library_path() -> str:
    """The path of the MuJoCo shared library the ``mujoco`` package loads."""
    folder = os.path.dirname(mujoco.__file__)
    names = sorted(glob.glob(os.path.join(folder, "libmujoco.so*"))
                   + glob.glob(os.path.join(folder, "libmujoco*.dylib"))
                   + glob.glob(os.path.join(folder, "mujoco*.dll")))
    if not names:
        raise RuntimeError(f"MuJoCo's shared library was not found in {folder}")
    return names[-1]


llvm.load_library_permanently(library_path())

#: ``void mj_step(const mjModel* m, mjData* d)``, addresses passed as integers (one machine
#: word, as a pointer is).
mj_step = types.ExternalFunction("mj_step", types.void(types.intp, types.intp))
#: ``void mj_kinematics(const mjModel* m, mjData* d)``.
mj_kinematics = types.ExternalFunction("mj_kinematics", types.void(types.intp, types.intp))


def _pointer_at(element: Any) -> Any:
    """An intrinsic that turns an integer address into a pointer to ``element`` values."""
    pointer = types.CPointer(element)

    def typer(typingctx: Any, address: Any) -> Any:
        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            return builder.inttoptr(args[0], context.get_value_type(pointer))

        return pointer(types.intp), codegen

    return intrinsic(typer)


#: ``f64_at(address)``: a float64 pointer at an integer address (compiled code only).
f64_at: Any = _pointer_at(types.float64)
#: ``i32_at(address)``: an int32 pointer at an integer address (compiled code only).
i32_at: Any = _pointer_at(types.int32)


def array_address(array: np.ndarray) -> int:
    """The address of an array's first element (a MuJoCo buffer: the C memory itself)."""
    return int(array.__array_interface__["data"][0])


def timestep_address(model: mujoco.MjModel) -> int:
    """The address of ``model.opt.timestep`` inside the C ``mjModel``.

    The bindings give ``opt`` no address, so it is found: two distinct values are written to
    ``opt.timestep`` in turn, and the one float64 slot of the struct's first 4 kB that follows
    both is it (the original value is restored). Raises ``RuntimeError`` when that is not
    exactly one slot.
    """
    original = model.opt.timestep
    slots = 512  # the struct's first 4 kB: sizes, then mjOption (timestep first)
    raw = np.ctypeslib.as_array((ctypes.c_double * slots).from_address(model._address))
    found: set[int] | None = None
    try:
        for probe in (0.0123456789012345, 0.0987654321098765):
            model.opt.timestep = probe
            hits = set(np.flatnonzero(raw == probe).tolist())
            found = hits if found is None else found & hits
    finally:
        model.opt.timestep = original
    if found is None or len(found) != 1:
        raise RuntimeError("the physics step's place in MuJoCo's model was not found")
    return int(model._address) + 8 * found.pop()
