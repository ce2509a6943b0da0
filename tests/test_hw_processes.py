"""How the bridge starts its helper processes (hw_bridge.processes): from a fork server that
preloads the kit, or with spawn when asked; anything else is refused naming the variable."""

from __future__ import annotations

from multiprocessing import forkserver

import pytest

from hw_bridge.processes import PRELOAD, START_VARIABLE, helper_context


def test_helpers_start_from_a_fork_server_that_preloads_the_kit(monkeypatch):
    monkeypatch.delenv(START_VARIABLE, raising=False)
    ctx = helper_context()
    assert ctx.get_start_method() == "forkserver"
    assert forkserver._forkserver._preload_modules == list(PRELOAD)  # what the server imports
    assert PRELOAD == ("hw_bridge.preload",)


def test_spawn_when_asked_and_a_clear_error_for_anything_else(monkeypatch):
    monkeypatch.setenv(START_VARIABLE, "spawn")
    assert helper_context().get_start_method() == "spawn"
    monkeypatch.setenv(START_VARIABLE, "fork")  # a fork of the loop is what this avoids
    with pytest.raises(ValueError, match="PRS3_HELPER_START='fork': the bridge starts its "
                                         "helpers with one of forkserver, spawn"):
        helper_context()


def test_the_fork_server_loads_no_simulation():
    """The robot's PC has no MuJoCo: what the fork server preloads imports neither MuJoCo nor
    Gymnasium (a card server imports its plant itself)."""
    import subprocess
    import sys

    code = ("import sys, hw_bridge.preload; "
            "print(sorted(m for m in ('mujoco', 'gymnasium') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "[]"
