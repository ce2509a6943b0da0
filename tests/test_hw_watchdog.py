"""The watchdog outside the loop: ``prs3 deploy`` on the emulated cards, served by a process of
their own, with the loop's process killed (SIGKILL), stopped (a hang) or hung up on (SIGHUP).

Each test waits for the run to be under way and for the landing to end; the waits only bound
how long a test may take (the landing itself runs in simulated time, so its verdict does not
depend on how fast the host is).
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import HANG_GUARD, wait_for

from hw_bridge.cards import last_dac_codes
from hw_bridge.ports import journal_from_csv
from hw_bridge.stopping import largest_speed
from prs3_env.robot.params import RobotParams

ROOT = Path(__file__).resolve().parents[1]
P = RobotParams.default()


def launch(tmp_path: Path, *extra: str) -> tuple[subprocess.Popen, dict[str, Path]]:
    paths = {name: tmp_path / name for name in ("run.csv", "journal.csv", "state.json")}
    cmd = [sys.executable, "-m", "prs3_cli.main", "deploy", "--policy", "paden_panja",
           "--backend", "emulated", "--start", "pose", "--duration", "8",
           "--log", str(paths["run.csv"]), "--journal", str(paths["journal.csv"]),
           "--emulator-state", str(paths["state.json"]), *extra]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    return proc, paths


def rows_of(path: Path) -> list[dict[str, str]]:
    if not path.exists():
        return []
    with open(path) as fh:
        return list(csv.DictReader(fh))


def assert_cards_at_rest(paths: dict[str, Path]) -> None:
    wait_for(lambda: paths["state.json"].exists(), "the card server's final state")
    state = json.loads(paths["state.json"].read_text())
    assert state["dac_codes"] == [0x800] * 4 and state["output_volts"] == [0.0] * 4
    assert max(state["q"]) < P.slider_min + 1e-4       # resting on the lower stops
    assert max(abs(v) for v in state["qd"]) < 1e-3
    assert last_dac_codes(journal_from_csv(paths["journal.csv"])) == {0: 0x800, 1: 0x800,
                                                                  2: 0x800, 3: 0x800}


def assert_landing_log(rows: list[dict[str, str]]) -> None:
    t = [float(r["t"]) for r in rows][2:]
    q = [[float(r[f"q{i}"]) for i in range(3)] for r in rows][2:]
    assert largest_speed(t, q) < 0.03                  # after the brake's two periods
    assert max(q[-1]) < P.slider_min + 0.5e-3


def kill_all(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.kill()
        proc.wait(30)


@pytest.mark.slow
@pytest.mark.parametrize("delay", ["0", "0.005", "0.008"])
def test_sigkill_of_the_loop_is_followed_by_the_supervisors_landing(tmp_path, delay):
    # the emulator writes the DAC ``delay`` seconds into each period (0.005 by default)
    proc, paths = launch(tmp_path, "--dac-delay", delay)
    try:
        wait_for(lambda: len(rows_of(paths["run.csv"])) >= 200, "the run to be under way", proc)
        os.kill(proc.pid, signal.SIGKILL)
        assert proc.wait(30) == -signal.SIGKILL
        report = tmp_path / "run.supervisor.json"
        wait_for(report.exists, "the supervisor's report")
        outcome = json.loads(report.read_text())
        assert "ended without landing" in outcome["why"]
        assert outcome["takeover"]["periods_after_beat"] == 1   # no blind period
        assert outcome["stop_kind"] == "controlled" and outcome["landed"]
        assert outcome["stop_max_speed_m_s"] < 0.03
        assert_landing_log(rows_of(tmp_path / "run.supervisor.csv"))
        assert_cards_at_rest(paths)
    finally:
        kill_all(proc)


@pytest.mark.slow
def test_a_hung_loop_is_killed_and_landed_by_the_supervisor(tmp_path):
    # simulated time: no wall-clock deadline, the stopped process itself is the hang
    proc, paths = launch(tmp_path)
    try:
        wait_for(lambda: len(rows_of(paths["run.csv"])) >= 200, "the run to be under way", proc)
        os.kill(proc.pid, signal.SIGSTOP)   # the loop hangs: no more heartbeats
        report = tmp_path / "run.supervisor.json"
        wait_for(report.exists, "the supervisor's report")
        assert proc.wait(30) == -signal.SIGKILL  # the supervisor killed it first
        outcome = json.loads(report.read_text())
        assert "stopped (state T)" in outcome["why"] and "the loop hangs" in outcome["why"]
        assert outcome["landed"] and outcome["stop_max_speed_m_s"] < 0.03
        # the plant went on under the last command for the 50 ms a paced supervisor waits
        assert outcome["takeover"]["periods_after_beat"] == 6
        assert_landing_log(rows_of(tmp_path / "run.supervisor.csv"))
        assert_cards_at_rest(paths)
    finally:
        kill_all(proc)


@pytest.mark.slow
def test_sighup_lands_the_platform_and_the_run_log_goes_on_to_the_rest(tmp_path):
    proc, paths = launch(tmp_path)
    try:
        wait_for(lambda: len(rows_of(paths["run.csv"])) >= 200, "the run to be under way", proc)
        os.kill(proc.pid, signal.SIGHUP)
        assert proc.wait(HANG_GUARD) == 3, proc.stderr.read() if proc.stderr else ""
        rows = rows_of(paths["run.csv"])
        stop = [r for r in rows if r["mode"] == "stop"]
        assert stop and stop[-1]["phase"] in ("stop:release", "stop:done")
        assert_landing_log(stop)
        assert not (tmp_path / "run.supervisor.json").exists()  # the loop landed it itself
        assert_cards_at_rest(paths)
    finally:
        kill_all(proc)


def test_a_heartbeat_torn_by_a_kill_mid_write_leaves_the_previous_beat(tmp_path):
    import struct

    import numpy as np

    from hw_bridge.heartbeat import _SLOT, Heartbeat

    hb = Heartbeat(tmp_path / "hb")
    assert hb.read() is None
    z = np.zeros(3)
    hb.beat("run", 41, [1, 2, 3], [10, 20, 30], z, z + 0.1, z, z)
    hb.beat("run", 42, [4, 5, 6], [40, 50, 60], z, z + 0.2, z, z)
    reader = Heartbeat(tmp_path / "hb")
    assert reader.read().cycle == 42
    # the writer dies after marking its next slot busy (odd sequence), before finishing it
    torn = hb._seq + 1 | 1
    slot = (torn // 2 % 2) * _SLOT
    struct.pack_into("<Q", hb._map, slot, torn)
    beat = reader.read()
    assert beat is not None and beat.cycle == 42 and beat.counts.tolist() == [40, 50, 60]
    hb.set_mode("done")
    assert Heartbeat(tmp_path / "hb").read().mode == "done"
