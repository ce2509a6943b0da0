"""How the bridge starts its helper processes: the supervisor, the card server, the log writer
and the policy worker.

Each is a fresh process, not a fork of the loop (a fork would inherit the loop's threads, locks
and open cards): :func:`helper_context` gives multiprocessing's ``forkserver`` context, whose
server is started once per run (``spawn``: a new interpreter) with this kit's modules imported
and its compiled kernels loaded (:mod:`hw_bridge.preload`), and forks every helper from that
clean, single-threaded process. A helper then starts in tens of milliseconds (a card server,
which imports its simulation itself, in a fifth of a second) where a ``spawn`` of its own took
one to three seconds of the host's CPU (Python's imports, numba's start-up and its cache:
``prs3 bench`` measures both). Like a spawned one, a helper
inherits nothing of the loop but the arguments it is given, and it outlives the loop and the
fork server alike: the supervisor lands the platform after a SIGKILL of the loop, whose fork
server then ends with it.

A process forked from one whose fork server runs (a test or script that forks a loop) starts
a server of its own: Python 3.11's fork server serves only the process that started it and that
process's helpers (a fork asking it fails in ``waitpid``), so :func:`_forget_inherited_server`
runs in every forked child.

``PRS3_HELPER_START=spawn`` (:data:`START_VARIABLE`) starts each helper with ``spawn`` instead
(no shared server at all; slower).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import threading
from multiprocessing import forkserver
from multiprocessing.context import ForkServerContext, SpawnContext
from typing import Any, cast

#: the environment variable that chooses the start method ("forkserver", the default, or
#: "spawn")
START_VARIABLE = "PRS3_HELPER_START"
#: what the fork server imports before it forks a helper
PRELOAD = ("hw_bridge.preload",)
_METHODS = ("forkserver", "spawn")


def _forget_inherited_server() -> None:
    """In a forked child of a process that started the fork server: forget that server (not
    this process's child, :mod:`multiprocessing.forkserver` cannot wait for it), so that this
    process's first helper starts a server of its own. The server's own children (the helpers)
    inherit no such state and keep it."""
    server: Any = forkserver._forkserver  # multiprocessing's own, private
    if getattr(server, "_forkserver_pid", None) is None:
        return
    alive = server._forkserver_alive_fd
    server._forkserver_pid = server._forkserver_address = server._forkserver_alive_fd = None
    server._lock = threading.Lock()  # a parent's thread may have held it at the fork
    if alive is not None:
        os.close(alive)  # the parent's server then ends with the parent, not with this child


os.register_at_fork(after_in_child=_forget_inherited_server)


def helper_context() -> ForkServerContext | SpawnContext:
    """The multiprocessing context the bridge's helper processes are started with
    (:data:`START_VARIABLE` chooses; the fork server preloads :data:`PRELOAD`)."""
    method = os.environ.get(START_VARIABLE, "forkserver") or "forkserver"
    if method not in _METHODS:
        raise ValueError(f"{START_VARIABLE}={method!r}: the bridge starts its helpers with one "
                         f"of {', '.join(_METHODS)}")
    ctx = cast(ForkServerContext | SpawnContext, mp.get_context(method))
    if isinstance(ctx, ForkServerContext):
        # takes effect when the server starts (the first helper); a server another library
        # started first (stable-baselines3's SubprocVecEnv) serves without it, only slower
        ctx.set_forkserver_preload(list(PRELOAD))
    return ctx
