"""The README's environment example runs as printed and tracks its reference."""

from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

import numpy as np

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_environment_example_runs_and_tracks():
    text = README.read_text()
    match = re.search(r"## The environments\n\n```python\n(.*?)```", text, re.S)
    assert match, "the README lost its environment example"
    namespace: dict = {}
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(match.group(1), str(README), "exec"), namespace)
    info = namespace["info"]
    assert info["time"] == 10.0 and info["failure"] == ""
    # a plain PD with gravity compensation tracks the random reference within a millimetre
    assert np.max(np.abs(info["q"] - info["q_ref"])) < 1e-3
    assert info["constraint_violation"] < 10e-6
