"""Compiled kernels of the kit and their on-disk cache, kept fresh across modules.

The step pipeline runs as numba-compiled functions that call one another across modules (the
drives from the control period, the control period and the observation from the environments'
step). numba caches each compiled function beside its module and checks only that module's
source before reusing it: a function cached after calling another module's function would go
on running the old version of it after that module changed. :func:`jit` compiles with a cache
whose freshness stamp covers every module listed in :data:`KERNEL_MODULES` at once (a content
hash), so that a change to any of them recompiles all of them. Every module whose functions
use :func:`jit` must be listed (``tests/test_architecture.py`` checks it). Where numba's cache
machinery is not the one this was written for, :func:`jit` compiles without a cache: slower to
start, never stale.

Compiled functions hold no GIL (``nogil``) and use no fast-math, so they give the same numbers
as the same arithmetic in Python; a division by zero gives inf or NaN as in numpy.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable
from functools import cache
from pathlib import Path
from typing import Any

import numba as nb

#: The modules whose functions are compiled with :func:`jit` (paths inside ``prs3_env``).
KERNEL_MODULES = (
    "robot/compiled.py",
    "robot/rows.py",
    "robot/kinematics/forward.py",
    "robot/kinematics/motion.py",
    "robot/kinematics/trajectory.py",
    "robot/sensors.py",
    "robot/dynamics/kernel.py",
    "robot/dynamics/slider.py",
    "action.py",
    "observation.py",
    "references/random_smooth.py",
    "sim/native.py",
    "sim/drive.py",
    "sim/period.py",
    "envs/kernel.py",
)

PACKAGE = Path(__file__).resolve().parents[1]


@cache
def kernel_files() -> frozenset[str]:
    """The absolute paths of :data:`KERNEL_MODULES`."""
    return frozenset(str(PACKAGE / name) for name in KERNEL_MODULES)


@cache
def sources_stamp() -> str:
    """SHA-256 of the contents of every kernel module (those that exist), in listed order."""
    digest = hashlib.sha256()
    for name in KERNEL_MODULES:
        path = PACKAGE / name
        digest.update(name.encode())
        if path.exists():
            digest.update(path.read_bytes())
    return digest.hexdigest()


def _install_locators() -> bool:
    """Put locators whose stamp is :func:`sources_stamp` first in numba's list for the kernel
    modules (their cache beside them, or in the user's cache folder when the package's folder
    is read-only). False when numba's cache classes are not the expected ones."""
    try:
        from numba.core import caching

        impl = caching.CacheImpl
        bases = (caching.InTreeCacheLocator, caching.UserWideCacheLocator)
        classes: list[Any] = impl._locator_classes
    except AttributeError:
        return False
    if any(getattr(c, "prs3_kernel_locator", False) for c in classes):
        return True

    def locator(base: type) -> type:
        class KernelLocator(base):
            prs3_kernel_locator = True

            @classmethod
            def from_function(cls, py_func: Any, py_file: str) -> Any:
                if os.path.abspath(py_file) not in kernel_files():
                    return None
                return super().from_function(py_func, py_file)

            def get_source_stamp(self) -> str:
                return sources_stamp()

        KernelLocator.__name__ = f"Prs3Kernel{base.__name__}"
        return KernelLocator

    classes[:0] = [locator(b) for b in bases]
    return True


#: Whether :func:`jit` caches (the locators are in place).
CACHE = _install_locators()


class CompileNotice:
    """One line on stderr when this process starts to compile (not load) the kit's kernels:
    after an install that did not warm the cache, or after a kernel module changed; a fresh
    clone's ``make venv`` compiles them once and later processes only load them. A numba event
    listener (``numba:compile``); the kernels of other code pass unannounced."""

    #: What the line says to expect: every kernel, compiled on this 2-core machine.
    EXPECTED = "about 1-2 min on 2 cores, once; cached beside the modules"

    def __init__(self, stream: Any = None) -> None:
        self.stream = stream
        self.announced = False
        self.compiled = 0

    def notify(self, py_file: str) -> None:
        """A compile of a function defined in ``py_file`` starts."""
        if os.path.abspath(py_file) not in kernel_files():
            return
        self.compiled += 1
        if not self.announced:
            self.announced = True
            import sys

            print(f"prs3: compiling the kit's kernels ({self.EXPECTED})",
                  file=self.stream if self.stream is not None else sys.stderr, flush=True)


#: Set to ``0`` to silence :class:`CompileNotice` (the test suite does: a test that checks a
#: command's stderr line by line must not see it when its process compiles first).
NOTICE_VARIABLE = "PRS3_COMPILE_NOTICE"


def _install_notice() -> CompileNotice | None:
    try:
        from numba.core import event
    except ImportError:
        return None
    notice = CompileNotice()

    class Listener(event.Listener):
        def on_start(self, ev: Any) -> None:
            if os.environ.get(NOTICE_VARIABLE) == "0":
                return
            dispatcher = (ev.data or {}).get("dispatcher")
            code = getattr(getattr(dispatcher, "py_func", None), "__code__", None)
            if code is not None:
                notice.notify(code.co_filename)

        def on_end(self, ev: Any) -> None:
            pass

    event.register("numba:compile", Listener())
    return notice


#: The process's compile notice (None where numba has no event API).
NOTICE = _install_notice()


def jit(function: Callable[..., Any]) -> Any:
    """``numba.njit`` with the kit's options: no GIL, no fast-math, the kernel cache, and
    numpy's floating-point error model (a division by zero gives inf or NaN, as in arrays,
    which the kernels check for, rather than raising)."""
    return nb.njit(cache=CACHE, nogil=True, fastmath=False, error_model="numpy")(function)
