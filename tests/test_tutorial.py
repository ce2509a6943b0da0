"""docs/tutorial.md runs as written: every command of its ``sh`` blocks, in order, from an
empty folder, and what it says the commands leave behind is there."""

from __future__ import annotations

import json
import re
import shlex
from pathlib import Path

import numpy as np
import pytest

from experiments.results_schema import EPISODES, validate
from prs3_cli.main import main

TUTORIAL = Path(__file__).resolve().parents[1] / "docs" / "tutorial.md"


def commands() -> list[list[str]]:
    """The tutorial's commands: every line of its ``sh`` blocks."""
    blocks = re.findall(r"```sh\n(.*?)```", TUTORIAL.read_text(), flags=re.DOTALL)
    return [shlex.split(line) for block in blocks for line in block.splitlines()
            if line.strip()]


def test_the_tutorial_is_prs3_commands_only():
    cmds = commands()
    assert [c[1] for c in cmds] == ["train", "agent", "compare", "deploy"]
    assert all(c[0] == "prs3" for c in cmds)


@pytest.mark.slow
def test_the_tutorial_runs_from_an_empty_folder(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    for command in commands():
        assert main(command[1:]) == 0, " ".join(command)
    out = capsys.readouterr().out
    assert (tmp_path / "runs/tutorial/agent.zip").stat().st_size > 10_000
    assert "format:      prs3-agent/2" in out                          # prs3 agent
    # a 2048-step residual agent tracks about as its baseline (within 30 % per slider)
    doc = json.loads((tmp_path / "results/tutorial/results.json").read_text())
    assert validate(doc) == EPISODES                              # its schema
    results = doc["episodes"]
    rms = {r["policy"]: np.array(r["metrics"]["rms_error_m"]) for r in results
           if r["task"] == "tracking"}
    assert set(rms) == {"pd_g", "paden_panja", "tutorial"}
    assert np.all(np.abs(rms["tutorial"] / rms["paden_panja"] - 1.0) < 0.3)
    assert np.all(rms["paden_panja"] < 1.5e-3) and np.all(rms["pd_g"] > rms["paden_panja"])
    for name in ("comparison.md", "tracking.png", "rehearsal.csv", "rehearsal.npz"):
        assert (tmp_path / "results/tutorial" / name).exists(), name
    assert (tmp_path / "results/tutorial/rehearsal.png").stat().st_size > 30_000
    assert "landed on the lower stops" in out and "plot: results/tutorial/rehearsal.png" in out
    # the rehearsal told of its phases as the loop entered them
    assert "prs3 deploy: run: the policy along the reference" in out
    assert "prs3 deploy: landing: controlled stop" in out
