"""The paced 10 ms loop's timing on this host, quiet and under the load the tests put on it.

``python -m experiments.paced_timing --duration 120 --load none busy tests`` runs, for each
load in turn, ``prs3 deploy --backend emulated --realtime --timing-only`` (the hold reference,
Paden-Panja; ``--with-stops``: the safety rules as on the robot, which stop a run on late
cycles) and reads every cycle's timing from its log. The loads:

* ``none``: the host as it is (other users' work included: the load average is recorded);
* ``busy``: one busy loop (``while True: pass``) pinned to each CPU but the loop's, where the
  supervisor and the emulated cards run;
* ``tests``: the bridge's own fast tests (``pytest -m "not slow"`` on ``tests/test_hw_*.py``)
  run over and over, unpinned, as ``make test`` loads the host.

Figures per run: the wake-up lateness and the DAC write's lateness against the cycle's deadline
(median, p99, p99.9, worst, in seconds; printed in ms), deadlines missed (a DAC write more than
half a period late), how the run ended; what :func:`hw_bridge.realtime.check_host_timing` (the
check ``prs3 deploy --realtime`` makes before moving) measured under the same load, and the
emulated cards' round trips (:func:`card_round_trips`). Written as JSON (schema
:data:`~experiments.results_schema.PACED_TIMING`, :func:`document`).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from experiments.results_schema import PACED_TIMING, require

LOADS = ("none", "busy", "tests")
_BUSY = "import os, sys\nos.sched_setaffinity(0, {int(sys.argv[1])})\nwhile True:\n    pass\n"


def start_load(load: str, loop_cpu: int) -> list[subprocess.Popen]:
    """Start the processes of ``load`` (:data:`LOADS`); the caller stops them (:func:`stop`)."""
    if load == "none":
        return []
    if load == "busy":
        others = sorted(set(os.sched_getaffinity(0)) - {loop_cpu}) or [loop_cpu]
        return [subprocess.Popen([sys.executable, "-c", _BUSY, str(cpu)]) for cpu in others]
    if load == "tests":
        tests = sorted(str(p) for p in Path("tests").glob("test_hw_*.py"))
        script = ("import subprocess, sys\nwhile True:\n    subprocess.call([sys.executable, "
                  "'-m', 'pytest', '-q', '-x', '-p', 'no:cacheprovider', '-m', 'not slow', "
                  f"*{tests!r}], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)\n")
        return [subprocess.Popen([sys.executable, "-c", script], start_new_session=True)]
    raise ValueError(f"load {load!r}: choose one of {LOADS}")


def stop(processes: list[subprocess.Popen]) -> None:
    """End the load's processes (and, for ``tests``, the pytest each started)."""
    for proc in processes:
        try:
            os.killpg(proc.pid, 15) if os.getpgid(proc.pid) == proc.pid else proc.terminate()
        except ProcessLookupError:
            pass
        proc.wait(30)


def _stats_s(values: np.ndarray) -> dict[str, float]:
    """Median, p99, p99.9 and worst of lateness ``values`` [s], in seconds."""
    return {"median": float(np.median(values)), "p99": float(np.percentile(values, 99)),
            "p99.9": float(np.percentile(values, 99.9)), "worst": float(values.max())}


def read_log(path: str | Path, period: float) -> dict[str, Any]:
    """Timing figures of a deploy log (its ``lateness_s`` and ``write_late_s`` columns [s]):
    the cycles, the wake-up's and the DAC write's lateness [s], the missed deadlines."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    wake = np.array([float(r["lateness_s"]) for r in rows])
    write = np.array([float(r["write_late_s"]) for r in rows])
    return {"cycles": len(rows), "wake_s": _stats_s(wake), "write_s": _stats_s(write),
            "missed": int(np.sum(write > 0.5 * period)),
            "missed_share": float(np.mean(write > 0.5 * period))}


def card_round_trips(cpu: int, n: int = 300) -> dict[str, float]:
    """Medians and 99th percentiles [s] of a counter read and of a DAC write (with its flush)
    through the emulated cards' server, the server on the CPU the paced deploy gives it and
    the platform resting at 0x800 (nothing moves: the plant is never advanced)."""
    from hw_bridge.backends import EmulatedBackend
    from hw_bridge.card_server import EmulatorSpec, RemoteCards, start_card_server
    from hw_bridge.motion import rest_pose, rest_positions
    from prs3_env.robot.params import RobotParams

    params = RobotParams.default()
    side = sorted(set(os.sched_getaffinity(0)) - {cpu}) or [cpu]
    z, roll, pitch = (float(x) for x in rest_pose(params))
    spec = EmulatorSpec(RobotParams.default_as_built().to_toml_string(), (z, roll, pitch), {})
    server, address = start_card_server(spec, realtime=(70, side[0]))
    cards = RemoteCards(address)
    try:
        backend = EmulatedBackend(params, cards, realtime=True)
        backend.start(rest_positions(params))
        reads, writes = [], []
        for _ in range(n):
            t0 = time.perf_counter()
            backend.read()
            t1 = time.perf_counter()
            backend.write(np.zeros(3))
            cards.flush()
            reads.append(t1 - t0)
            writes.append(time.perf_counter() - t1)
    finally:
        cards.shutdown()
        server.join(30)
    return {"read_median_s": float(np.median(reads)), "read_p99_s": float(np.percentile(reads, 99)),
            "write_median_s": float(np.median(writes)),
            "write_p99_s": float(np.percentile(writes, 99))}


def measure(load: str, duration: float, with_stops: bool, check_seconds: float,
            cpu: int) -> dict[str, Any]:
    """One paced deploy of ``duration`` [s] under ``load``, then the start-up check under it."""
    from hw_bridge.realtime import MonotonicClock, check_in_realtime_thread, cycle_work
    from prs3_env.robot.params import RobotParams

    params = RobotParams.default()
    env = dict(os.environ, PYTHONPATH=os.getcwd())
    load_procs = start_load(load, cpu)
    try:
        time.sleep(2.0)   # let the load start
        before = os.getloadavg()[0]
        with tempfile.TemporaryDirectory(prefix="prs3-timing-") as tmp:
            log = Path(tmp) / "run.csv"
            command = [sys.executable, "-m", "prs3_cli.main", "deploy", "--policy",
                       "paden_panja", "--backend", "emulated", "--realtime", "--duration",
                       str(duration), "--reference", "hold", "--log", str(log), "--cpu",
                       str(cpu), "--realtime-check", "0"]
            if not with_stops:
                command += ["--timing-only", "--watchdog-timeout", "1"]
            done = subprocess.run(command, env=env, capture_output=True, text=True,
                                  timeout=duration + 600)
            ended = next((line for line in done.stdout.splitlines() if " cycles (" in line),
                         done.stderr.strip().splitlines()[-1:] or ["(no summary)"])
            figures = read_log(log, params.control_period) if log.exists() else {}
            takeover = log.with_suffix(".supervisor.json")
            if not isinstance(ended, str) and takeover.exists():
                # the supervisor took over: why, from its report
                ended = [f"the supervisor took over: {json.loads(takeover.read_text())['why']}"]
            elif not isinstance(ended, str) and done.returncode < 0:
                ended = [f"the deploy process ended on signal {-done.returncode}"]
        after = os.getloadavg()[0]
        # the start-up check, in a thread scheduled and pinned as the loop is (as deploy
        # makes it, before its cards open)
        check, missing = check_in_realtime_thread(
            MonotonicClock(), params.control_period,
            round(check_seconds / params.control_period), cycle_work(params), cpu=cpu)
        cards = card_round_trips(cpu)
    finally:
        stop(load_procs)
    return {"load": load, "duration_s": duration, "with_stops": with_stops,
            "loadavg": [before, after], "exit_code": done.returncode,
            "ended": ended if isinstance(ended, str) else ended[0], **figures,
            "check": check.as_dict(), "not_granted": missing, "cards": cards}


def document(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """The JSON document of the runs (:func:`measure`'s, times in seconds)."""
    return {"schema": PACED_TIMING, "runs": runs}


def format_result(r: dict[str, Any]) -> str:
    """A run's figures as printed, times in ms (the cards' line when it measured them)."""
    if "write_s" not in r:
        return f"{r['load']}: no log ({r['ended']})"
    w = {k: 1e3 * v for k, v in r["wake_s"].items()}
    k = {key: 1e3 * v for key, v in r["write_s"].items()}
    c = r["check"]
    text = (f"{r['load']:5s} load avg {r['loadavg'][0]:.1f}-{r['loadavg'][1]:.1f}: "
            f"{r['cycles']} cycles; wake-up median {w['median']:.3f} p99 {w['p99']:.2f} "
            f"p99.9 {w['p99.9']:.1f} worst {w['worst']:.0f} ms; DAC write median "
            f"{k['median']:.2f} p99 {k['p99']:.2f} p99.9 {k['p99.9']:.1f} worst "
            f"{k['worst']:.0f} ms; missed {r['missed']} ({100 * r['missed_share']:.2f} %); "
            f"{r['ended']}\n      start-up check ({c['periods']} periods): missed "
            f"{c['missed']} ({100 * c['missed_share']:.2f} %), sample-to-write median "
            f"{1e3 * c['latency_median_s']:.3f} p99 {1e3 * c['latency_p99_s']:.2f} worst "
            f"{1e3 * c['latency_worst_s']:.1f} ms")
    if "cards" not in r:  # the runs made before the script measured them
        return text
    return (f"{text}\n      emulated cards: counter read median "
            f"{1e3 * r['cards']['read_median_s']:.2f} p99 {1e3 * r['cards']['read_p99_s']:.2f} "
            f"ms, DAC write median {1e3 * r['cards']['write_median_s']:.2f} p99 "
            f"{1e3 * r['cards']['write_p99_s']:.2f} ms")


def format_document(doc: dict[str, Any]) -> str:
    """Every run of a :data:`~experiments.results_schema.PACED_TIMING` document as printed
    (:func:`format_result`); :class:`~experiments.results_schema.SchemaError` for another."""
    require(doc, PACED_TIMING)
    return "\n".join(format_result(r) for r in doc["runs"])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=120.0, help="seconds per run")
    parser.add_argument("--load", nargs="+", choices=LOADS, default=list(LOADS))
    parser.add_argument("--with-stops", action="store_true",
                        help="the safety rules as on the robot (late cycles stop the run)")
    parser.add_argument("--check-seconds", type=float, default=3.0,
                        help="length of the start-up timing check measured under each load")
    parser.add_argument("--cpu", type=int, default=max(os.sched_getaffinity(0)),
                        help="the loop's CPU (default: the highest)")
    parser.add_argument("--out", default="results/paced_timing.json")
    args = parser.parse_args(argv)
    results = []
    for load in args.load:
        results.append(measure(load, args.duration, args.with_stops, args.check_seconds,
                               args.cpu))
        print(format_result(results[-1]), flush=True)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(document(results), indent=1) + "\n")
    print(f"saved to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
