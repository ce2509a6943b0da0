"""How fast the bridge's stops land the platform on the emulated cards, over computation delays.

``python -m experiments.bridge_landings [--delays 0 0.005 0.008] [--sigkill [--realtime]]
[--plant drawing]``

For each delay [s] (the time from the encoders' sample to the DAC write, which the emulator
applies each period) and each way a run ends, a tracking run of the Paden-Panja controller on
the emulated cards in simulated time (no figure depends on the host's speed): the largest
slider speed [m/s] over the stop's first two periods (the brake) and after them, from the run
log's positions (``RunSummary``), and whether the platform ended on its lower stops with 0x800
on the DAC. Sensing stops are judged on the emulated robot's true speeds instead (the encoder
they distrust may read anything): after the brake, and over the steps down and the release.
The inverted encoder reports how far its slider really rose. ``--sigkill`` adds the SIGKILL of
a ``prs3 deploy`` loop and the supervisor's landing (subprocesses; the kill's moment depends on
the host, the landing's figures do not; ``--realtime`` paces those runs by the wall clock, and
then the takeover's periods after the last beat depend on the host too). The emulated robot is
the bundled robot as built (its friction 0.84-1.33 times the robot file's, 3 % heavier, its
motors within 4 %), the bridge knowing only its drawing; ``--plant drawing`` emulates the
drawing itself.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

import baselines
from experiments.faulty_policies import HangsAfter
from experiments.standard import tracking_reference
from hw_bridge.backends import EmulatedBackend
from hw_bridge.emulator import CardEmulator
from hw_bridge.loop import START_POSE, START_REST, run
from hw_bridge.motion import rest_pose
from hw_bridge.safety import SafetyConfig
from prs3_env.robot.params import RobotParams
from prs3_env.sim.plant import DEFAULT_COMPUTE_DELAY, Plant

P = RobotParams.default()
#: the robots the emulator may move: the bridge knows ``P``, their drawing
PLANTS = {"as-built": RobotParams.default_as_built(), "drawing": P}
#: a tracking reference the controller follows at up to 0.3 m/s: the loop's speed limit is
#: raised to 0.34 m/s for it (as in tests/test_hw_loop.py)
LOOSE = SafetyConfig(max_volts=10.0, max_slew=1e4, max_speed=0.34)
AFTER = 50  # policy calls before a fault


class Misbehaving:
    """The Paden-Panja controller that, after ``after`` calls, raises, sends itself a signal
    (``kind`` "SIGINT", ...), or fails an encoder of ``emulator`` ("glitch": slider 1's jumps
    50 mm; "freeze": slider 0's stops counting)."""

    def __init__(self, kind: str, emulator: CardEmulator, after: int = AFTER) -> None:
        self.inner = baselines.make("paden_panja", params=P)
        self.obs_layout = self.inner.obs_layout
        self.kind, self.emulator, self.after, self.calls = kind, emulator, after, 0

    def reset(self) -> None:
        self.inner.reset()
        self.calls = 0

    def predict(self, obs, state=None, episode_start=None, deterministic=True):  # noqa: ANN001, ANN201, ARG002
        self.calls += 1
        if self.calls == self.after + 1:
            if self.kind == "raise":
                raise RuntimeError("the policy failed")
            if self.kind.startswith("SIG"):
                os.kill(os.getpid(), getattr(signal, self.kind))
            if self.kind == "glitch":
                self.emulator.glitch_encoder(1, 20_000)
            if self.kind == "freeze":
                self.emulator.freeze_encoder(0)
        return self.inner.predict(obs)


def hangs(params: RobotParams, layout=None) -> HangsAfter:  # noqa: ANN001, ARG001
    """The worker's spec ``experiments.bridge_landings:hangs``."""
    return HangsAfter(params, AFTER)


def one_path(path: str, delay: float, plant_name: str = "as-built") -> dict[str, Any]:
    """One run ending by ``path`` with the DAC written ``delay`` [s] into each period, on the
    emulated robot ``plant_name`` (a key of :data:`PLANTS`)."""
    reference = dataclasses.replace(tracking_reference(P), duration=3.0)
    start = START_REST if path == "inverted encoder" else START_POSE
    plant = Plant(PLANTS[plant_name])
    plant.reset(rest_pose(P) if start == START_REST else reference.initial_pose())
    emulator = CardEmulator(plant, dac_delay=delay,
                            encoder_sign=(-1, 1, 1) if path == "inverted encoder" else 1)
    backend = EmulatedBackend(P, emulator)
    truth: list[tuple[NDArray, float]] = []
    advance = emulator.advance

    def watched(dt=None):  # noqa: ANN001, ANN202
        advance(dt)
        truth.append((emulator.plant.q.copy(), float(np.abs(emulator.plant.qd).max())))

    emulator.advance = watched  # type: ignore[method-assign]
    safety = SafetyConfig(max_volts=1.0) if path in ("freeze", "inverted encoder") else LOOSE
    runner: Any
    if path == "hang":
        import functools

        from agents.resolve import make_policy
        from hw_bridge.policy_worker import ProcessRunner

        runner = ProcessRunner(functools.partial(make_policy,
                                                 "experiments.bridge_landings:hangs",
                                                 P), P, backend.clock, hang_timeout=2.0)
    elif path in ("completed", "inverted encoder"):
        runner = baselines.make("paden_panja", params=P)
    else:
        runner = Misbehaving(path, emulator)
    with tempfile.TemporaryDirectory() as folder:
        log = Path(folder) / "run.csv"
        summary = run(runner, backend, reference, safety=safety, log_path=log, start=start)
        with open(log) as fh:
            rows = list(csv.DictReader(fh))
    stop = [i for i, r in enumerate(rows) if r["mode"] == "stop"]
    out: dict[str, Any] = {"plant": plant_name, "path": path, "delay_ms": delay * 1e3,
                           "kind": summary.stop_kind,
                           "ended": summary.ended[:60],
                           "brake": summary.brake_speed_m_s,
                           "after_brake": summary.stop_max_speed_m_s,
                           "on_stops": bool(emulator.plant.q.max() < P.slider_min + 1e-4),
                           "dac_0x800": bool(np.all(emulator.dac_codes == 0x800))}
    if summary.stop_kind == "sensing":
        first = stop[0]
        descent = [i for i in stop if rows[i]["phase"] in ("stop:step", "stop:release")]
        out["true_after_brake"] = max(t[1] for t in truth[first + 2:])
        out["true_descent"] = max(truth[i][1] for i in descent) if descent else float("nan")
        out["landing_s"] = len(stop) * P.control_period
    if path == "inverted encoder":
        out["rise_mm"] = (max(q[0] for q, _ in truth) - P.slider_min) * 1e3
    if path == "freeze":
        frozen = truth[AFTER - 1][0][0]
        out["travel_after_freeze_mm"] = max(abs(q[0] - frozen)
                                            for q, _ in truth[AFTER:summary.run_cycles + 1]) * 1e3
    return out



def sigkill(delay: float, plant_name: str = "as-built", realtime: bool = False) -> dict[str, Any]:
    """``prs3 deploy`` on the emulated cards (robot ``plant_name``; ``realtime``: paced by the
    wall clock), its loop killed with SIGKILL after 200 logged cycles: the supervisor's landing
    (its report and log) and its takeover (periods from the last beat's sample to its first,
    and the wall-clock time from that beat until it saw the loop gone)."""
    root = Path(__file__).resolve().parents[1]
    with tempfile.TemporaryDirectory() as folder:
        f = Path(folder)
        cmd = [sys.executable, "-m", "prs3_cli.main", "deploy", "--policy", "paden_panja",
               "--backend", "emulated", "--start", "pose", "--duration", "8",
               "--dac-delay", str(delay), "--log", str(f / "run.csv"),
               "--emulator-state", str(f / "state.json")]
        if plant_name == "drawing":
            drawing = f / "drawing.toml"
            drawing.write_text(P.to_toml_string())
            cmd += ["--emulated-robot", str(drawing)]
        if realtime:
            cmd.append("--realtime")
        proc = subprocess.Popen(cmd, cwd=root, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
        try:
            deadline = time.monotonic() + 240.0
            while time.monotonic() < deadline:
                log = f / "run.csv"
                if log.exists() and len(log.read_text().splitlines()) > 200:
                    break
                time.sleep(0.05)
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(30)
            report = f / "run.supervisor.json"
            while not report.exists() and time.monotonic() < deadline:
                time.sleep(0.05)
            outcome = json.loads(report.read_text())
            while not (f / "state.json").exists() and time.monotonic() < deadline:
                time.sleep(0.05)
            state = json.loads((f / "state.json").read_text())
        finally:
            if proc.poll() is None:
                proc.kill()
    takeover = outcome.get("takeover", {})
    return {"plant": plant_name,
            "path": "SIGKILL (supervisor)" + (", paced" if realtime else ""),
            "delay_ms": delay * 1e3,
            "kind": outcome["stop_kind"], "ended": outcome["why"][:60],
            "brake": outcome["brake_speed_m_s"], "after_brake": outcome["stop_max_speed_m_s"],
            "on_stops": max(state["q"]) < P.slider_min + 1e-4,
            "dac_0x800": state["dac_codes"] == [0x800] * 4,
            "takeover_periods": takeover.get("periods_after_beat", -1),
            "seen_after_beat_ms": takeover.get("seen_after_beat_s", float("nan")) * 1e3}


PATHS = ("completed", "SIGINT", "SIGTERM", "SIGHUP", "raise", "hang", "glitch", "freeze",
         "inverted encoder")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--delays", type=float, nargs="+",
                        default=[0.0, DEFAULT_COMPUTE_DELAY, 0.008])
    parser.add_argument("--paths", nargs="+", default=list(PATHS), choices=PATHS)
    parser.add_argument("--sigkill", action="store_true")
    parser.add_argument("--realtime", action="store_true",
                        help="the --sigkill runs paced by the wall clock")
    parser.add_argument("--plant", choices=sorted(PLANTS), default="as-built",
                        help="the robot the emulator moves (the bridge knows the drawing)")
    parser.add_argument("--json", help="also write the rows to this file")
    args = parser.parse_args(argv)
    rows = []
    for delay in args.delays:
        for path in args.paths:
            rows.append(one_path(path, delay, args.plant))
            _print(rows[-1])
        if args.sigkill:
            rows.append(sigkill(delay, args.plant, args.realtime))
            _print(rows[-1])
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1) + "\n")
    return 0


def _print(row: dict[str, Any]) -> None:
    extra = "".join(f" {k}={v:.4g}" if isinstance(v, float) else f" {k}={v}"
                    for k, v in row.items()
                    if k not in ("plant", "path", "delay_ms", "kind", "ended", "brake",
                                 "after_brake", "on_stops", "dac_0x800"))
    print(f"{row['delay_ms']:4.1f} ms  {row['path']:22s} {row['kind']:10s} brake "
          f"{row['brake']:.4f}  after {row['after_brake']:.4f} m/s  on stops {row['on_stops']}"
          f"  0x800 {row['dac_0x800']}{extra}   ({row['ended']})", flush=True)


if __name__ == "__main__":
    sys.exit(main())


__all__ = ["PATHS", "main", "one_path", "sigkill"]
