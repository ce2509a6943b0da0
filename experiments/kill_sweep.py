"""SIGKILL of the bridge's loop at moments spread over a whole run, and the supervisor's landing.

``python -m experiments.kill_sweep [--kills 20] [--dac-delay 0.005] [--parallel 1] [--json FILE]``

One run of the Paden-Panja controller on the emulated cards (served by a card server, as for
``prs3 deploy``; the bundled robot as built, the bridge knowing its drawing; simulated time, so
no figure depends on the host's speed): the platform rises off its lower stops at 30 mm/s to a
low centre pose, tracks heave, roll and pitch sines there (94 mm/s of heave at most) for 1 s,
and lands (the supervisor with the default motions: a 10 mm/s descent). A first run without a
kill, on the emulator in this process, gives the schedule (which cycle is in which phase: the
run is deterministic in simulated time). Then, for each of ``kills`` moments spread over it
(the rise, the run, the stop's brake, hold and descent, the settling and the release), a fresh
run whose loop sends itself SIGKILL at that cycle, either just after its DAC write and
heartbeat (the command on the DAC, the period not yet run) or just before its write (the
encoders sampled, the command not written). The supervisor takes over; each row gives the phase
of the kill, the periods from the last heartbeat's sample to the supervisor's first, the
predicted speed at the takeover, the largest slider speed over the brake's two periods and
after it (from the supervisor's log), and whether the platform ended on its lower stops with
0x800 on all four DAC channels (the card server's final state and its register journal).

The loop runs in a process forked from this one (nothing to import again), the supervisor and
the card server in processes of their own (spawned, as ``prs3 deploy`` starts them).
"""

from __future__ import annotations

import argparse
import csv
import json
import multiprocessing as mp
import os
import signal
import sys
import tempfile
import time
import traceback
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

import baselines
from hw_bridge.access import CardAccess
from hw_bridge.backends import EmulatedBackend
from hw_bridge.card_server import EmulatorSpec, RemoteCards, ServerAddress, start_card_server
from hw_bridge.cards import last_dac_codes
from hw_bridge.loop import START_REST, Watchdog, run
from hw_bridge.motion import MotionConfig, rest_pose
from hw_bridge.ports import journal_from_csv
from hw_bridge.safety import SafetyConfig
from hw_bridge.stopping import largest_speed
from hw_bridge.supervisor import Supervisor
from prs3_env.references.sines import MultiSine
from prs3_env.robot.params import RobotParams
from prs3_env.sim.plant import DEFAULT_COMPUTE_DELAY

P = RobotParams.default()
#: where the loop kills itself within its cycle
AFTER_WRITE, BEFORE_WRITE = "after write", "before write"
#: the tracking sines are faster than the default speed limit allows near their peaks
SAFETY = SafetyConfig(max_volts=10.0, max_slew=1e4, max_speed=0.34)
WAIT = 600.0  # [s] of wall clock: only keeps a hung host from hanging the sweep
#: the loop's motions: a rise at 30 mm/s (a short run-up to the kills); the supervisor lands
#: with the defaults, as ``prs3 deploy``'s does
LOOP_MOTION = MotionConfig(rise_speed=0.03)


def low_tracking(params: RobotParams = P, duration: float = 1.0) -> MultiSine:
    """Heave 15 mm at 1 s (94 mm/s at most), roll and pitch 0.03 rad at 1.5 and 1.7 s, about
    the pose 30 mm of slider travel above the lower stops (a short rise and landing)."""
    centre = rest_pose(params) + np.array([0.03, 0.0, 0.0])
    z, roll, pitch = (float(x) for x in centre)
    return MultiSine(center=(z, roll, pitch), amplitude=(0.015, 0.03, 0.03),
                     period=(1.0, 1.5, 1.7), phase=(0.0, 0.0, 0.0), duration=duration)


@dataclass(frozen=True)
class Kill:
    """A SIGKILL of the loop at its ``cycle``, ``where`` in it (:data:`AFTER_WRITE`,
    :data:`BEFORE_WRITE`); ``cycle`` None: no kill (the schedule's run)."""

    cycle: int | None
    where: str = AFTER_WRITE


class _KillingBackend(EmulatedBackend):
    """The emulated cards through a card server; the process kills itself just before the
    DAC write of cycle ``kill_cycle`` (None: never)."""

    def __init__(self, params: RobotParams, cards: RemoteCards, kill_cycle: int | None,
                 max_dac_delay: float) -> None:
        super().__init__(params, cards, max_dac_delay=max_dac_delay)
        self.kill_cycle, self.writes = kill_cycle, 0

    def write(self, volts: NDArray) -> NDArray:
        if self.writes == self.kill_cycle:
            os.kill(os.getpid(), signal.SIGKILL)
        self.writes += 1
        return super().write(volts)


class _KillingWatchdog:
    """The supervisor's heartbeat; the process kills itself just after the beat of cycle
    ``kill_cycle`` (None: never)."""

    def __init__(self, inner: Supervisor, kill_cycle: int | None) -> None:
        self.inner, self.kill_cycle = inner, kill_cycle

    def beat(self, mode: str, cycle: int, *args: Any, **kwargs: Any) -> None:
        self.inner.beat(mode, cycle, *args, **kwargs)
        if cycle == self.kill_cycle:
            os.kill(os.getpid(), signal.SIGKILL)

    def lost(self) -> str:
        return self.inner.lost()

    def abandon(self) -> None:
        self.inner.abandon()

    def finish(self) -> None:
        self.inner.finish()


def _loop(address: ServerAddress, kill: Kill, folder: str, duration: float) -> None:
    """The loop's process (forked): a run that kills itself as ``kill`` says."""
    code = 1
    try:
        cards = RemoteCards(address)
        backend = _KillingBackend(P, cards, kill.cycle if kill.where == BEFORE_WRITE else None,
                                  max_dac_delay=0.008)
        log = Path(folder) / "run.csv"
        supervisor = Supervisor(P, CardAccess(False, server=address), MotionConfig(), SAFETY,
                                log)
        watchdog: Watchdog = _KillingWatchdog(
            supervisor, kill.cycle if kill.where == AFTER_WRITE else None)
        try:
            summary = run(baselines.make("paden_panja", params=P), backend,
                          low_tracking(P, duration), safety=SAFETY, motion=LOOP_MOTION,
                          log_path=log, start=START_REST, watchdog=watchdog)
        finally:
            supervisor.close()
        (Path(folder) / "summary.json").write_text(json.dumps(asdict(summary)))
        cards.shutdown()
        code = 0
    except BaseException:  # noqa: BLE001 - the parent reads why from stderr
        traceback.print_exc()
    finally:
        os._exit(code)


def _wait(predicate: Any, what: str) -> None:
    start = time.monotonic()
    while not predicate():
        if time.monotonic() - start > WAIT:
            raise TimeoutError(f"the kill sweep waited {WAIT:.0f} s for {what}")
        time.sleep(0.02)


def one_run(kill: Kill, dac_delay: float = DEFAULT_COMPUTE_DELAY,
            duration: float = 1.0) -> dict[str, Any]:
    """One run on fresh emulated cards, its loop killed as ``kill`` says; returns the
    supervisor's report and log rows (or, without a kill, the loop's log rows and summary), and
    the cards' final state and last DAC codes."""
    with tempfile.TemporaryDirectory(prefix="prs3-kill-") as folder:
        f = Path(folder)
        built = RobotParams.default_as_built()
        z, roll, pitch = (float(x) for x in rest_pose(P))
        spec = EmulatorSpec(built.to_toml_string(), (z, roll, pitch),
                            {"dac_delay": dac_delay})
        server, address = start_card_server(spec, str(f / "journal.csv"), str(f / "state.json"))
        loop = mp.get_context("fork").Process(target=_loop, args=(address, kill, folder,
                                                                  duration))
        loop.start()
        try:
            loop.join(WAIT)
            if kill.cycle is None and loop.exitcode != 0:
                raise RuntimeError(f"the run without a kill ended with {loop.exitcode}")
            if kill.cycle is not None and loop.exitcode != -signal.SIGKILL:
                raise RuntimeError(f"the loop killed at {kill} ended with {loop.exitcode}")
            server.join(WAIT)
            _wait(lambda: (f / "state.json").exists(), "the card server's final state")
            out: dict[str, Any] = {"state": json.loads((f / "state.json").read_text()),
                                   "dac": last_dac_codes(journal_from_csv(f / "journal.csv"))}
            if kill.cycle is None:
                out["rows"] = _rows(f / "run.csv")
                out["summary"] = json.loads((f / "summary.json").read_text())
            else:
                out["report"] = json.loads((f / "run.supervisor.json").read_text())
                out["supervisor_rows"] = _rows(f / "run.supervisor.csv")
        finally:
            for process in (loop, server):
                if process.is_alive():
                    process.kill()
                    process.join(10.0)
    return out


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path) as fh:
        return list(csv.DictReader(fh))


def kill_cycles(phases: list[str], kills: int) -> list[Kill]:
    """``kills`` moments spread over a run whose cycles have ``phases`` (the log's): the stop's
    first cycle twice (sampled but its brake not written; the brake written), and the others
    evenly over all cycles but the first and the last, alternately just after the write and
    just before it."""
    n = len(phases)
    stop = next(i for i, p in enumerate(phases) if p.startswith("stop"))
    even = [c for c in np.linspace(1, n - 2, max(kills - 2, 1)).round().astype(int).tolist()
            if c != stop]
    moments = [Kill(c, AFTER_WRITE if i % 2 == 0 else BEFORE_WRITE) for i, c in enumerate(even)]
    return sorted([*moments, Kill(stop, BEFORE_WRITE), Kill(stop, AFTER_WRITE)],
                  key=lambda k: (k.cycle, k.where))


def landing_figures(kill: Kill, phases: list[str], outcome: dict[str, Any]) -> dict[str, Any]:
    """One row of the sweep: the kill, its phase, the takeover and the landing's figures."""
    assert kill.cycle is not None
    report, rows, state = outcome["report"], outcome["supervisor_rows"], outcome["state"]
    t = [float(r["t"]) for r in rows]
    q = [[float(r[f"q{i}"]) for i in range(3)] for r in rows]
    stop = next(i for i, p in enumerate(phases) if p.startswith("stop"))
    phase = "stop:brake" if kill.cycle == stop else phases[kill.cycle]
    return {"cycle": kill.cycle, "where": kill.where, "phase": phase,
            "why": report.get("why", ""), "stop_kind": report.get("stop_kind", ""),
            "error": report.get("error", ""),
            "periods_after_beat": report.get("takeover", {}).get("periods_after_beat"),
            "speed_at_takeover": report.get("takeover", {}).get("speed_at_takeover_m_s"),
            "brake": largest_speed(t[:3], q[:3]), "after_brake": largest_speed(t[2:], q[2:]),
            "landed": bool(report.get("landed")),
            "on_stops": max(state["q"]) < P.slider_min + 1e-4,
            "still": max(abs(v) for v in state["qd"]) < 1e-3,
            "dac_0x800": state["dac_codes"] == [0x800] * 4
            and outcome["dac"] == {0: 0x800, 1: 0x800, 2: 0x800, 3: 0x800}}


def schedule(dac_delay: float = DEFAULT_COMPUTE_DELAY, duration: float = 1.0) -> list[str]:
    """The phase of each cycle of the run without a kill (the emulator in this process: the
    same plant and loop as through a card server, cycle for cycle)."""
    from hw_bridge.emulator import CardEmulator
    from prs3_env.sim.plant import Plant

    plant = Plant(RobotParams.default_as_built())
    plant.reset(rest_pose(P))
    backend = EmulatedBackend(P, CardEmulator(plant, dac_delay=dac_delay), max_dac_delay=0.008)
    with tempfile.TemporaryDirectory(prefix="prs3-kill-") as folder:
        log = Path(folder) / "run.csv"
        summary = run(baselines.make("paden_panja", params=P), backend,
                      low_tracking(P, duration), safety=SAFETY, motion=LOOP_MOTION,
                      log_path=log, start=START_REST)
        if summary.ended != "completed" or not summary.landed:
            raise RuntimeError(f"the run without a kill did not complete and land: {summary}")
        return [r["phase"] for r in _rows(log)]


def _kill_row(kill: Kill, phases: list[str], dac_delay: float,
              duration: float) -> dict[str, Any]:
    return landing_figures(kill, phases, one_run(kill, dac_delay, duration))


def sweep(kills: int = 20, dac_delay: float = DEFAULT_COMPUTE_DELAY,
          duration: float = 1.0, parallel: int = 1,
          progress: bool = False) -> tuple[list[str], list[dict]]:
    """The schedule's run, then ``kills`` killed runs, ``parallel`` at a time (each in a
    process of its own, with its own card server and supervisor: they share nothing): (the
    phases of the schedule's cycles, one row per kill, :func:`landing_figures`)."""
    phases = schedule(dac_delay, duration)
    moments = kill_cycles(phases, kills)
    if parallel <= 1:
        rows = []
        for kill in moments:
            rows.append(_kill_row(kill, phases, dac_delay, duration))
            if progress:
                _print(rows[-1])
        return phases, rows
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(parallel, mp_context=mp.get_context("spawn")) as pool:
        futures = [pool.submit(_kill_row, kill, phases, dac_delay, duration)
                   for kill in moments]
        rows = []
        for future in futures:
            rows.append(future.result())
            if progress:
                _print(rows[-1])
    return phases, rows


def _print(row: dict[str, Any]) -> None:
    print(f"cycle {row['cycle']:5d} {row['where']:12s} {row['phase']:14s} takeover "
          f"{row['periods_after_beat']} period(s) after the beat at "
          f"{(row['speed_at_takeover'] or 0.0) * 1e3:6.1f} mm/s; brake {row['brake'] * 1e3:6.1f}"
          f", after it {row['after_brake'] * 1e3:5.1f} mm/s; {row['stop_kind']}, landed "
          f"{row['landed']}, on stops {row['on_stops']}, 0x800 {row['dac_0x800']}"
          f"{'  ' + row['error'] if row['error'] else ''}", flush=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--kills", type=int, default=20)
    parser.add_argument("--dac-delay", type=float, default=DEFAULT_COMPUTE_DELAY,
                        help="[s] from the encoders' sample to the DAC write, each period")
    parser.add_argument("--parallel", type=int, default=1,
                        help="kills run at a time (each with its own cards and supervisor)")
    parser.add_argument("--json", help="also write the rows to this file")
    args = parser.parse_args(argv)
    start = time.monotonic()
    phases, rows = sweep(args.kills, args.dac_delay, parallel=args.parallel, progress=True)
    worst = max(r["after_brake"] for r in rows)
    print(f"{len(rows)} kills over {len(phases)} cycles ({len(phases) * P.control_period:.1f} s "
          f"of simulated time): largest speed after the brake {worst * 1e3:.1f} mm/s; all on "
          f"their stops with 0x800: {all(r['on_stops'] and r['dac_0x800'] for r in rows)} "
          f"({time.monotonic() - start:.0f} s of wall clock)")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())


__all__ = ["AFTER_WRITE", "BEFORE_WRITE", "Kill", "kill_cycles", "landing_figures",
           "low_tracking", "main", "one_run", "schedule", "sweep"]
