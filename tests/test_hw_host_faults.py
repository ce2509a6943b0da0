"""The host's faults, not the policy's: a log disk that fills or is read-only, a reference that
leaves the workspace, a second run on the same cards, a policy worker told to end.

The runs are on the emulated cards in simulated time (their verdicts do not depend on the host's
speed); the wall-clock waits only bound how long a test may hang. A real tmpfs stands for a
full or read-only disk where this host lets the test mount one; a failing writer stands in for
it everywhere (:class:`hw_bridge.log_writer.FileFault`).
"""

from __future__ import annotations

import csv
import errno
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import HANG_GUARD, wait_for

from hw_bridge.cycle_log import CYCLE_BYTES, CycleLog, LogError, check_log_target
from hw_bridge.log_writer import FileFault
from hw_bridge.ownership import CardLock, CardsBusy, card_names
from prs3_cli.main import main
from prs3_env.robot.params import RobotParams

ROOT = Path(__file__).resolve().parents[1]
P = RobotParams.default()


def row(k: int) -> list:
    """A cycle-log row of cycle ``k`` (its numbers are the cycle's, to check them back)."""
    return [k, 0.01 * k, k, -k, 2 * k, 2048, 2049, 2050, *([0.001 * k] * 18), "run", "run"]


def rows_of(path: Path) -> list[dict[str, str]]:
    if not path.exists():
        return []
    with open(path) as fh:
        return list(csv.DictReader(fh))


# --- the log ---------------------------------------------------------------------------------
@pytest.mark.parametrize("in_process", [False, True])
def test_a_disk_that_fills_marks_the_log_lost_and_adding_never_raises(tmp_path, in_process):
    log = CycleLog(tmp_path / "run.csv", survives_the_loop=in_process,
                   fault=FileFault(errno.ENOSPC, after_bytes=20_000))
    for k in range(400):
        log.add(row(k), np.zeros(3), np.zeros(3))   # never raises, the disk full or not
        time.sleep(0.0005)
    log.close()
    assert "No space left on device" in log.lost and "run.csv" in log.lost
    written = rows_of(tmp_path / "run.csv")
    # the rows before the failure are on disk, whole, in order
    assert 10 < len(written) < 400
    assert [int(r["k"]) for r in written] == list(range(len(written)))
    assert float(written[-1]["q0"]) == pytest.approx(0.001 * (len(written) - 1))
    assert log.rows_added == 400                     # the run log (.npz) keeps every cycle
    malformed = CycleLog(tmp_path / "short.csv")
    malformed.add(row(0)[:-3], np.zeros(3), np.zeros(3))   # a caller's bug: lost, no raise
    malformed.close()
    assert "malformed (28 columns expected, got 25)" in malformed.lost


def test_a_writer_a_whole_ring_behind_marks_the_log_lost(tmp_path, monkeypatch):
    from hw_bridge import log_writer

    hung = threading.Event()

    def hung_disk(ring, path, columns, int_columns, stop_requested, fault=None):  # noqa: ANN001
        hung.wait(60.0)   # a write that does not return: the writer takes no row
        return 0

    monkeypatch.setattr(log_writer, "drain", hung_disk)
    log = CycleLog(tmp_path / "run.csv", slots=8)
    for k in range(8):
        log.add(row(k), np.zeros(3), np.zeros(3))
    assert log.lost == ""                               # the ring holds 8 rows
    log.add(row(8), np.zeros(3), np.zeros(3))            # the ninth finds it full
    assert "fell 8 rows behind" in log.lost and "from cycle 8 on" in log.lost
    hung.set()
    log.close()


def test_the_log_writer_writes_every_row_after_a_sigkill_of_the_loop(tmp_path):
    """The writer process outlives the loop's SIGKILL and writes every row it published."""
    path = tmp_path / "run.csv"
    code = f'''
import os, signal, sys
sys.path.insert(0, {str(ROOT / "tests")!r})
import numpy as np
from hw_bridge.cycle_log import CycleLog
from test_hw_host_faults import row
if __name__ == "__main__":
    log = CycleLog({str(path)!r}, survives_the_loop=True)
    for k in range(700):
        log.add(row(k), np.zeros(3), np.zeros(3))
    os.kill(os.getpid(), signal.SIGKILL)
'''
    script = tmp_path / "loop.py"
    script.write_text(code)
    result = subprocess.run([sys.executable, str(script)], cwd=ROOT, timeout=HANG_GUARD,
                            capture_output=True, text=True)
    assert result.returncode == -signal.SIGKILL, result.stderr
    wait_for(lambda: len(rows_of(path)) >= 700, "the log writer's 700 rows")
    written = rows_of(path)
    assert [int(r["k"]) for r in written] == list(range(700))


def test_start_refuses_another_runs_log_an_unwritable_folder_and_too_little_space(tmp_path):
    log = tmp_path / "run.csv"
    space = check_log_target(log, 1000)
    assert space.needed >= 1000 * CYCLE_BYTES and log.exists()
    log.with_suffix(".npz").write_bytes(b"earlier run")
    with pytest.raises(LogError, match=r"run.csv exists .*--overwrite"):
        check_log_target(log, 1000)
    check_log_target(log, 1000, overwrite=True)         # its whole family goes
    assert not log.with_suffix(".npz").exists()
    with pytest.raises(LogError, match=r"cannot be written \(Read-only file system\)"):
        check_log_target(tmp_path / "ro" / "run.csv", 10, fault=FileFault(errno.EROFS, 0))
    free = os.statvfs(tmp_path).f_bavail * os.statvfs(tmp_path).f_frsize
    cycles = int(free / CYCLE_BYTES) + 1                # more than the folder holds
    with pytest.raises(LogError, match=r"MB free in .* need up to .* cycles of at most"):
        check_log_target(tmp_path / "big.csv", cycles)
    assert not (tmp_path / "big.csv").exists()


# --- one owner per card set -----------------------------------------------------------------
def _hold(lock: CardLock, conn) -> None:  # noqa: ANN001
    conn.send("holding")
    conn.recv()


def test_the_cards_lock_refuses_a_second_owner_and_is_co_held_by_a_child(tmp_path):
    import multiprocessing as mp

    names = card_names(emulator_state=str(tmp_path / "state.json"))
    first = CardLock(names, folder=tmp_path)
    with pytest.raises(CardsBusy, match=f"held by PID {os.getpid()} \\(prs3 deploy\\)"):
        CardLock(names, folder=tmp_path)
    # handed to a child (as the supervisor gets it), the lock outlives the parent's hold
    ctx = mp.get_context("spawn")
    mine, theirs = ctx.Pipe()
    child = ctx.Process(target=_hold, args=(first, theirs))
    child.start()
    assert mine.poll(120.0) and mine.recv() == "holding"
    first.release()
    with pytest.raises(CardsBusy, match=f"PID {child.pid} \\(supervisor\\)"):
        CardLock(names, folder=tmp_path)
    mine.send("done")
    child.join(30.0)
    CardLock(names, folder=tmp_path).release()          # free once both are gone


def test_commission_is_refused_while_a_run_holds_the_cards(tmp_path, capsys):
    resource = tmp_path / "resource2"
    resource.write_bytes(bytes(0x20))
    held = CardLock(card_names(pci_resource=str(resource), pcl_base=0x300))
    try:
        assert main(["commission", "--out", str(tmp_path / "hw.toml"), "--backend", "devport",
                     "--pci-resource", str(resource), "--robot-id", "lab-1", "--yes"]) == 2
        err = capsys.readouterr().err
        assert f"held by PID {os.getpid()}" in err and len(err.strip().splitlines()) == 1
    finally:
        held.release()
    assert not (tmp_path / "hw.toml").exists()


# --- the policy worker ----------------------------------------------------------------------
def test_the_policy_worker_ends_on_sigterm_while_it_waits_for_an_observation():
    import functools

    from agents.resolve import make_policy
    from hw_bridge.policy_worker import ProcessRunner
    from hw_bridge.realtime import MonotonicClock

    runner = ProcessRunner(functools.partial(make_policy, "pd_g", P), P, MonotonicClock())
    try:
        os.kill(runner.pid, signal.SIGTERM)   # blocked in recv
        runner.process.join(10.0)
        assert runner.process.exitcode == -signal.SIGTERM
    finally:
        runner.close()


# --- deploy on the emulated cards -----------------------------------------------------------
def _settings(tmp_path: Path, **extra):
    from hw_bridge.deploy import DeploySettings
    from prs3_env.references.presets import fig7_tracking

    options = dict(policy="paden_panja", reference=fig7_tracking(P), params=P,
                   emulated_robot=RobotParams.default_as_built(), start="pose", duration=3.0,
                   log=str(tmp_path / "logs" / "run.csv"),
                   journal=str(tmp_path / "journal.csv"),
                   emulator_state=str(tmp_path / "state.json"))
    return DeploySettings(**{**options, **extra})


def assert_cards_at_rest(tmp_path: Path) -> None:
    from hw_bridge.cards import last_dac_codes
    from hw_bridge.ports import journal_from_csv

    # the card server writes its journal, then its final state, once it has been shut down
    # (after the landing, and after the cards' lock is released): wait for them
    wait_for((tmp_path / "state.json").exists, "the card server's final state")
    state = json.loads((tmp_path / "state.json").read_text())
    assert state["dac_codes"] == [0x800] * 4 and state["output_volts"] == [0.0] * 4
    assert max(state["q"]) < P.slider_min + 1e-4       # resting on the lower stops
    assert max(abs(v) for v in state["qd"]) < 1e-3
    assert last_dac_codes(journal_from_csv(tmp_path / "journal.csv")) == {
        0: 0x800, 1: 0x800, 2: 0x800, 3: 0x800}


@pytest.mark.slow
def test_a_log_disk_that_fills_mid_run_lands_the_platform(tmp_path):
    """The disk refuses the log after 40 kB (1.1 s into the run): the run stops, the landing
    goes on without its log, and the cards end at rest with 0x800."""
    from hw_bridge.deploy import deploy

    said: list[str] = []
    summary = deploy(_settings(tmp_path, log_fault=FileFault(errno.ENOSPC, 40_000)),
                     say=said.append, warn=said.append)
    assert summary.ended.startswith("the log was lost") and "No space left" in summary.log_lost
    assert summary.run_cycles < 200                     # stopped 1-2 s into a 3 s run
    assert summary.stop_kind == "controlled" and summary.landed
    assert summary.stop_max_speed_m_s <= 0.03           # after the brake's two periods
    # simulated seconds from the loss to the rest
    assert (summary.cycles - summary.run_cycles) * P.control_period < 30.0
    assert_cards_at_rest(tmp_path)


def _mount_tmpfs(folder: Path, options: str) -> bool:
    folder.mkdir(parents=True, exist_ok=True)
    result = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(folder)],
                            capture_output=True)
    return result.returncode == 0


def _unmount(folder: Path) -> None:
    subprocess.run(["umount", "-l", str(folder)], capture_output=True)


@pytest.mark.slow
def test_a_real_tmpfs_that_fills_mid_run_ends_deploy_with_one_message(tmp_path, capsys):
    logs = tmp_path / "logs"
    if not _mount_tmpfs(logs, "size=40m"):
        pytest.skip("this host does not let the test mount a tmpfs")
    try:
        log = logs / "run.csv"
        filled = threading.Event()

        def fill() -> None:  # another process's file fills the disk once the run is under way
            try:
                wait_for(lambda: log.exists() and log.stat().st_size > 20_000,
                         "the run's first 20 kB of log")
            except AssertionError:
                return
            try:
                with open(logs / "filler", "wb") as fh:
                    while True:
                        fh.write(bytes(1 << 20))
            except OSError:
                filled.set()

        threading.Thread(target=fill, daemon=True).start()
        code = main(["deploy", "--policy", "paden_panja", "--start", "pose", "--duration",
                     "20", "--log", str(log), "--journal", str(tmp_path / "journal.csv"),
                     "--emulator-state", str(tmp_path / "state.json")])
        out, err = capsys.readouterr()
        assert filled.is_set()
        assert code == 3, out + err
        assert "its log was lost" in err and "No space left on device" in err
        assert "landed on the lower stops" in out
        after = float(out.split("mm/s over the brake's two periods, ")[1].split(" mm/s")[0])
        assert after <= 30.0
        assert_cards_at_rest(tmp_path)
    finally:
        _unmount(logs)


@pytest.mark.parametrize("mount", [False, True])
def test_a_read_only_log_folder_is_refused_before_the_cards_are_touched(tmp_path, capsys,
                                                                        mount):
    logs = tmp_path / "logs"
    if mount and not _mount_tmpfs(logs, "ro,size=64k"):
        pytest.skip("this host does not let the test mount a tmpfs")
    try:
        if mount:
            code = main(["deploy", "--policy", "paden_panja", "--duration", "1", "--log",
                         str(logs / "run.csv"), "--journal", str(tmp_path / "journal.csv")])
        else:
            from hw_bridge.deploy import DeployError, deploy

            with pytest.raises(DeployError) as caught:
                deploy(_settings(tmp_path, log_fault=FileFault(errno.EROFS, 0)))
            code = caught.value.code
            print(f"prs3 deploy: {caught.value}", file=sys.stderr)
        err = capsys.readouterr().err
        assert code == 2
        assert len(err.strip().splitlines()) == 1 and "Read-only file system" in err
        assert not (tmp_path / "journal.csv").exists()   # no card server: nothing moved
    finally:
        if mount:
            _unmount(logs)


def test_a_reference_out_of_the_workspace_is_refused_before_the_cards(tmp_path, capsys):
    table = tmp_path / "ref.csv"
    z = P.home_pose[0]
    table.write_text(f"t,z,roll,pitch\n0,{z},0,0\n1,{z},0,0\n2,{z + 0.5},0,0\n")
    code = main(["deploy", "--policy", "pd_g", "--reference", str(table), "--log",
                 str(tmp_path / "run.csv"), "--journal", str(tmp_path / "journal.csv")])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "--reference" in err and "leaves the workspace at t = " in err, err
    assert not (tmp_path / "journal.csv").exists() and not (tmp_path / "run.csv").exists()


def _deploy_in_a_process(log: Path, journal: Path, state: Path,
                         duration: float) -> subprocess.Popen:
    """``prs3 deploy`` of Paden-Panja held at the reference's first pose, in a process of its
    own, on emulated cards named by ``state``."""
    cmd = [sys.executable, "-m", "prs3_cli.main", "deploy", "--policy", "paden_panja",
           "--start", "pose", "--duration", str(duration), "--log", str(log),
           "--journal", str(journal), "--emulator-state", str(state)]
    return subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def _wait_for_rows(proc: subprocess.Popen, log: Path, rows: int) -> None:
    """Until ``log`` holds ``rows`` cycles, the run still going."""
    wait_for(lambda: len(rows_of(log)) >= rows, f"{rows} logged cycles", proc)


@pytest.mark.slow
def test_a_second_deploy_on_cards_a_run_holds_is_refused_with_its_pid(tmp_path, capsys):
    first = tmp_path / "first"
    first.mkdir()
    state = tmp_path / "state.json"
    proc = _deploy_in_a_process(first / "run.csv", tmp_path / "journal.csv", state, 6.0)
    try:
        _wait_for_rows(proc, first / "run.csv", 100)
        # the same card set (the emulator's state file), another log
        code = main(["deploy", "--policy", "paden_panja", "--start", "pose", "--duration", "6",
                     "--log", str(tmp_path / "second.csv"), "--emulator-state", str(state)])
        err = capsys.readouterr().err
        assert code == 2 and f"held by PID {proc.pid} (prs3 deploy)" in err, err
        assert len(err.strip().splitlines()) == 1
        # the first run went on undisturbed and landed
        out, first_err = proc.communicate(timeout=HANG_GUARD)
        assert proc.returncode == 0, out + first_err
        assert "completed" in out and "landed on the lower stops" in out
        assert_cards_at_rest(tmp_path)
        # and the same log again is refused: it is the first run's
        assert main(["deploy", "--policy", "pd_g", "--log", str(first / "run.csv")]) == 2
        assert "--overwrite" in capsys.readouterr().err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(30)


def test_a_second_bridge_on_a_card_server_a_run_holds_is_refused(tmp_path):
    from hw_bridge.card_server import EmulatorSpec, start_card_server, stop_card_server
    from hw_bridge.deploy import DeployError, deploy

    server, address = start_card_server(EmulatorSpec(P.to_toml_string(), P.home_pose),
                                        journal_path=str(tmp_path / "journal.csv"))
    held = CardLock(card_names(card_server=address.path))  # as the run that started it holds
    try:
        with pytest.raises(DeployError, match=f"held by PID {os.getpid()}") as caught:
            deploy(_settings(tmp_path, card_server=address, emulator_state=None))
        assert caught.value.code == 2
    finally:
        held.release()
        stop_card_server(server, address)
    from hw_bridge.ports import journal_from_csv

    assert journal_from_csv(tmp_path / "journal.csv") == []   # no register was written


@pytest.mark.slow
def test_cards_that_die_mid_run_end_deploy_within_seconds_with_nothing_left_running(
        tmp_path):
    """The card server is killed 1 s into the run: the loop cannot read its encoders, gives
    the cards to the supervisor (which cannot reach them either), and deploy raises one error
    with every process it started ended."""
    import multiprocessing as mp

    from hw_bridge.card_server import EmulatorSpec, start_card_server
    from hw_bridge.deploy import FAILED, DeployError, deploy
    from prs3_env.references.presets import fig7_tracking

    pose = tuple(float(x) for x in fig7_tracking(P).initial_pose())
    server, address = start_card_server(EmulatorSpec(
        RobotParams.default_as_built().to_toml_string(), pose))
    log = tmp_path / "logs" / "run.csv"
    killed = []

    def kill_the_cards() -> None:
        wait_for(lambda: len(rows_of(log)) >= 100, "100 logged cycles")
        killed.append(len(rows_of(log)))
        server.kill()

    threading.Thread(target=kill_the_cards, daemon=True).start()
    with pytest.raises(DeployError) as caught:
        deploy(_settings(tmp_path, card_server=address, emulator_state=None, duration=20.0),
               say=lambda text: None, warn=lambda text: None)
    # deploy's own stop timeouts (card server 10 s, supervisor 10 + 5 s) end it
    assert killed
    assert caught.value.code == FAILED and "the run failed" in str(caught.value)
    assert "the supervisor could not land it" in str(caught.value)   # no cards to reach
    assert [p for p in mp.active_children() if p.pid != server.pid] == []
    assert 100 <= len(rows_of(log))                      # the log up to the failure


def _fill(folder: Path) -> None:
    try:
        with open(folder / "filler", "wb") as fh:
            while True:
                fh.write(bytes(1 << 20))
    except OSError:
        pass


@pytest.mark.slow
def test_the_supervisor_lands_on_a_full_disk(tmp_path):
    """The log's disk fills and the loop is killed (SIGKILL) at once: the supervisor lands the
    platform with no disk for its log or its report (it says so on stderr)."""
    logs = tmp_path / "logs"
    if not _mount_tmpfs(logs, "size=40m"):
        pytest.skip("this host does not let the test mount a tmpfs")
    try:
        cmd = [sys.executable, "-m", "prs3_cli.main", "deploy", "--policy", "paden_panja",
               "--start", "pose", "--duration", "8", "--log", str(logs / "run.csv"),
               "--journal", str(tmp_path / "journal.csv"), "--emulator-state",
               str(tmp_path / "state.json")]
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
        _wait_for_rows(proc, logs / "run.csv", 100)
        _fill(logs)
        os.kill(proc.pid, signal.SIGKILL)
        _, err = proc.communicate(timeout=HANG_GUARD)   # ends once the supervisor is gone
        line = next(x for x in err.splitlines() if x.startswith("prs3 supervisor:"))
        assert "No space left on device" in line
        outcome = json.loads(line.split("): ", 1)[1])
        assert outcome["landed"] and outcome["stop_max_speed_m_s"] <= 0.03
        wait_for((tmp_path / "state.json").exists, "the card server's final state")
        assert_cards_at_rest(tmp_path)
    finally:
        if proc.poll() is None:
            proc.kill()
        _unmount(logs)


def _free(names: list[str]) -> bool:
    """Whether no process holds the cards (taking their lock and giving it back at once)."""
    try:
        CardLock(names).release()
    except CardsBusy:
        return False
    return True


@pytest.mark.slow
def test_the_supervisor_holds_the_cards_while_it_lands_after_a_sigkill(tmp_path):
    state = tmp_path / "state.json"
    names = card_names(emulator_state=str(state))
    proc = _deploy_in_a_process(tmp_path / "run.csv", tmp_path / "journal.csv", state, 8.0)
    try:
        _wait_for_rows(proc, tmp_path / "run.csv", 200)
        with pytest.raises(CardsBusy, match=f"PID {proc.pid} \\(prs3 deploy\\)"):
            CardLock(names)
        os.kill(proc.pid, signal.SIGKILL)
        assert proc.wait(30) == -signal.SIGKILL
        with pytest.raises(CardsBusy, match=r"\(supervisor\)"):   # the loop is gone
            CardLock(names)
        report = tmp_path / "run.supervisor.json"
        wait_for(report.exists, "the supervisor's report")
        assert json.loads(report.read_text())["landed"]
        wait_for(lambda: _free(names), "the cards' release by the supervisor")
        assert_cards_at_rest(tmp_path)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(30)
