"""The bridge assembled in one function: :func:`deploy` is what ``prs3 deploy`` runs, and what a
test runs in its own process.

The order is the safety of it:

1. everything that can be checked before the cards are touched is checked first, and a run
   that cannot be made is refused with one message (:class:`DeployError`): the settings, the
   hardware file, the reference against the workspace and the drives' speed, the policy, the
   log (not another run's, a folder that can be written and holds the run's logs:
   :func:`~hw_bridge.cycle_log.check_log_target`);
2. the cards are locked (:mod:`hw_bridge.ownership`): a second run on them is refused with the
   holder's PID; the lock goes with the card access to the supervisor;
3. the log's writer, the cards (the emulator's server, or the real ones), the policy's worker
   and the supervisor are started, and the loop runs (:func:`hw_bridge.loop.run`);
4. whatever happened, every process started here is stopped, each with a timeout and then
   killed (:class:`_Processes`), so the call returns within seconds of the run's end.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from hw_bridge.card_server import ServerAddress
from hw_bridge.cycle_log import CycleLog, LogError, LogSpace, check_log_target
from hw_bridge.log_writer import FileFault
from hw_bridge.loop import RunSummary
from hw_bridge.motion import MotionConfig, model_for
from hw_bridge.ownership import CardLock, CardsBusy, card_names
from hw_bridge.phases import PhaseReporter
from hw_bridge.realtime import MAX_LATENCY
from hw_bridge.safety import SafetyConfig
from prs3_env.references import Reference, periods_in, sample_reference
from prs3_env.robot.params import RobotParams

BACKENDS = ("emulated", "devport", "comedi")
#: exit codes: refused before the cards were touched; the run stopped (landed) before its end;
#: an error during the run (the supervisor landed the platform, or 0 V was written)
REFUSED, STOPPED, FAILED = 2, 3, 5


class DeployError(RuntimeError):
    """A run that could not be made or ended in an error: ``message`` (one line) and the exit
    ``code``."""

    def __init__(self, message: str, code: int = REFUSED) -> None:
        super().__init__(message)
        self.code = code


@dataclass(frozen=True)
class DeploySettings:
    """One run of a policy on the cards (the options of ``prs3 deploy``; SI units).

    ``params``: the bridge's robot file; ``emulated_robot``: the robot the emulated cards move
    (default ``params``); ``reference``; ``policy``: a baseline name, an agent file or
    ``module:callable``; ``gains``: a baseline's gain set (a set's name or a gain file,
    ``prs3 tune --out``; None: the tuned set); ``log``: the per-cycle CSV (``overwrite``:
    replace another run's); ``card_server``: emulated, run on that server's cards instead of
    starting one (it is left running); ``log_fault``: a disk that fails under the log
    (rehearsals). The others
    are ``prs3 deploy``'s options of the same names (``prs3 deploy --help``).
    """

    policy: str
    reference: Reference
    params: RobotParams
    gains: str | None = None
    backend: str = "emulated"
    emulated_robot: RobotParams | None = None
    duration: float | None = None
    log: str | None = None
    overwrite: bool = False
    journal: str | None = None
    emulator_state: str | None = None
    max_volts: float = 3.0
    start: str = "rest"
    lower_speed: float = 0.010
    rise_speed: float = 0.010
    realtime: bool = False
    dac_delay: float | None = None
    cpu: int | None = None
    max_late_cycles: int = 3
    timing_only: bool = False
    in_process: bool = False
    watchdog_timeout: float | None = None
    hang_timeout: float = 2.0
    dry_run: bool = False
    amplifiers_disabled: bool = False
    hardware: str | None = None
    force: bool = False
    pci_resource: str | None = None
    comedi_device: str = "/dev/comedi0"
    pcl_base: int = 0x300
    isa_access: str = "auto"
    robot_id: str | None = None
    realtime_check: float = 3.0
    realtime_max_missed: float = 0.02
    realtime_max_latency: float = MAX_LATENCY
    card_server: ServerAddress | None = None
    log_fault: FileFault | None = None

    @property
    def real(self) -> bool:
        return self.backend != "emulated"


def _quiet(text: str) -> None:  # noqa: ARG001
    pass


def _print(text: str, stream: Any = None) -> None:
    """Print, unless the terminal is gone (SIGHUP: an SSH session that dropped)."""
    try:
        print(text, file=stream or sys.stdout, flush=True)
    except OSError:
        pass


# --- 1. checks before the cards -------------------------------------------------------------
def _hardware_problem(s: DeploySettings) -> str:
    """Why the run may not start for want of a commissioned hardware file ("" if it may)."""
    from hw_bridge.commission import resource_problem
    from hw_bridge.hardware_file import HardwareFileError, load_checked

    if s.backend == "devport" and s.pci_resource and not s.dry_run and not s.force:
        problem = resource_problem(s.pci_resource)
        if problem:
            return problem + " (--force runs anyway)"
    if s.hardware:
        try:
            load_checked(s.hardware, s.params, s.pcl_base, s.pci_resource if s.real else None,
                         s.robot_id, require_id=s.real)
        except HardwareFileError as exc:
            return f"--hardware {s.hardware}: {exc}" + (" (--force runs anyway)" if s.real
                                                        else "")
        return ""
    if s.real and not s.dry_run and not s.force:
        return ("the real cards need the hardware file of `prs3 commission` (--hardware FILE): "
                "wiring, encoder signs and the cards' addresses checked before the first run "
                "(--force runs without it)")
    return ""


def _configs(s: DeploySettings, say: Callable[[str], None],
             warn: Callable[[str], None]) -> tuple[SafetyConfig, MotionConfig]:
    params = s.params
    if s.backend not in BACKENDS:
        raise DeployError(f"backend must be one of {BACKENDS}, got {s.backend!r}")
    if s.dac_delay is not None and not 0.0 <= s.dac_delay < params.control_period:
        raise DeployError(f"--dac-delay must lie in [0, {params.control_period}) s (a DAC write "
                          f"within the period of its sample), got {s.dac_delay}")
    if s.dry_run and not s.amplifiers_disabled:
        raise DeployError("--dry-run writes 0 V, which lets a powered robot fall: it needs "
                          "--amplifiers-disabled", 1)
    if s.timing_only and s.real:
        raise DeployError("--timing-only is for the emulator: on the real cards overruns and "
                          "late cycles always stop the run")
    if s.duration is not None and not (math.isfinite(s.duration) and s.duration > 0.0):
        raise DeployError(f"--duration must be a positive number of seconds, got {s.duration}")
    problem = _hardware_problem(s)
    if problem and not (s.force and s.real):
        raise DeployError(problem)
    # the sensing stop plans on each slider's friction as commissioned, when its file passed
    from hw_bridge.hardware_file import HardwareReport, sensing_friction

    if s.hardware and not problem:
        friction_scale, friction_tolerance = sensing_friction(params,
                                                              HardwareReport.load(s.hardware))
        say("each slider's friction as commissioned: " + ", ".join(
            f"{x:.2f}" for x in friction_scale) + " times the robot file's")
    else:
        if s.hardware:
            warn(f"--hardware {s.hardware} did not pass its checks: the sensing stop plans on "
                 "the robot file's friction")
        friction_scale, friction_tolerance = sensing_friction(params, None)
    try:
        safety = SafetyConfig(max_volts=s.max_volts)
        motion = MotionConfig(lower_speed=s.lower_speed, rise_speed=s.rise_speed,
                              friction_scale=friction_scale,
                              friction_tolerance=friction_tolerance)
    except ValueError as exc:
        raise DeployError(str(exc)) from exc
    return safety, motion


def _run_duration(s: DeploySettings) -> float:
    return s.reference.duration if s.duration is None else min(s.duration,
                                                               s.reference.duration)


def check_reference(s: DeploySettings, safety: SafetyConfig) -> None:
    """The reference over the run's duration inside the workspace (reach, stroke, joint
    limits) and its slider speeds under the safety layer's ``max_speed`` (the drives'):
    :class:`DeployError` naming the time and the limit otherwise."""
    params = s.params
    dt = params.control_period
    n = periods_in(_run_duration(s), dt)
    times = np.arange(n + 1) * dt
    try:
        samples = sample_reference(params, s.reference, times)
    except ValueError as exc:
        raise DeployError(f"--reference: {exc}; the bridge only follows references inside the "
                          "workspace") from exc
    speed = np.abs(samples.qd)
    if speed.max() > safety.max_speed:
        row, slider = np.unravel_index(int(np.argmax(speed)), speed.shape)
        raise DeployError(f"--reference: slider {slider} would move at "
                          f"{speed[row, slider]:.3f} m/s at t = {times[row]:.2f} s, above the "
                          f"safety layer's {safety.max_speed} m/s (the drives' limit); slow the "
                          "reference down")


def landing_time_bound(params: RobotParams, motion: MotionConfig) -> float:
    """An upper bound [s] of one landing from anywhere on the stroke: the sensing stop's
    descent (its plan from mid-stroke, scaled to the full stroke) with its release and one
    second for the brake and the hold, or the controlled stop's lowering and settling,
    whichever is longer."""
    from hw_bridge.stopping import SensingStop

    model = model_for(params)
    home = np.full(3, params.home_slider_position)
    plan = SensingStop(model, motion, home, np.zeros(3), np.zeros(3))
    scale = (params.stroke + motion.overtravel) / (home[0] - params.slider_min
                                                    + motion.overtravel)
    sensing = plan.descent_time * scale + motion.sensing_release_time + 1.0
    controlled = ((params.stroke + motion.max_overtravel) / motion.lower_speed
                  + 2.0 * motion.rest_time + motion.release_time + 1.0)
    return max(sensing, controlled)


def cycles_bound(s: DeploySettings, motion: MotionConfig) -> int:
    """Cycles the run's logs may hold: the rise over the whole stroke, the run, and two
    landings (the loop's, and the supervisor's should it take over)."""
    params = s.params
    rise = 0.0 if (s.dry_run or s.start == "pose") else (
        params.stroke / motion.rise_speed + motion.hold_time + motion.liftoff_time + 1.0)
    landings = 0.0 if s.dry_run else 2.0 * landing_time_bound(params, motion)
    return int(math.ceil((rise + _run_duration(s) + landings) / params.control_period))


def check_host_timing(s: DeploySettings, cpu: int, say: Callable[[str], None]) -> None:
    """``--realtime``'s timing check before any card opens (paced runs but dry runs, which move
    nothing and put no deadline on the policy): for ``realtime_check`` seconds the host paces
    the loop's periods in a thread scheduled as the loop will be, running a cycle's
    computation (:func:`hw_bridge.realtime.cycle_work`) between each wake-up and the moment
    that stands for the DAC write; the figures are said, and :class:`DeployError` refuses the
    run when more than ``realtime_max_missed`` of the deadlines were missed, more periods in a
    row than ``max_late_cycles``, or the computation's p99 took longer than
    ``realtime_max_latency`` [s]."""
    from agents.resolve import make_policy
    from hw_bridge.realtime import MonotonicClock, check_in_realtime_thread, cycle_work

    seconds, share, latency = s.realtime_check, s.realtime_max_missed, s.realtime_max_latency
    if not (math.isfinite(seconds) and seconds >= 0.0):
        raise DeployError(f"--realtime-check must be a number of seconds >= 0, got {seconds}")
    if not 0.0 <= share <= 1.0:
        raise DeployError(f"--realtime-max-missed must be a share in [0, 1], got {share}")
    if not latency > 0.0:
        raise DeployError("--realtime-max-latency must be a positive number of seconds, got "
                          f"{latency}")
    periods = round(seconds / s.params.control_period)
    if periods == 0:
        return
    # the policy's own computation counts too: a copy of it, never the run's
    work = cycle_work(s.params, make_policy(policy_spec(s), s.params))
    result, missing = check_in_realtime_thread(MonotonicClock(), s.params.control_period,
                                               periods, work, cpu=cpu)
    say(f"host timing on CPU {cpu}" + (f" (without {', '.join(missing)})" if missing else "")
        + f": {result.describe()}")
    problem = result.problem(share, s.max_late_cycles, latency)
    if problem:
        raise DeployError(
            f"not started: this host cannot hold the {1e3 * s.params.control_period:g} ms "
            f"deadline now: {problem}. Stop what else runs on it (or give the loop a CPU of its "
            "own, --cpu), use a PREEMPT_RT kernel, or set --realtime-max-missed and "
            "--realtime-max-latency if you accept it (docs/hardware.md)")


def policy_spec(s: DeploySettings) -> Any:
    """The policy the run resolves (:func:`agents.resolve.make_policy`): ``s.policy``, or a
    baseline at the gain set ``s.gains`` (:class:`baselines.WithGains`, picklable for the
    policy's process). ``DeployError`` when gains are given for a policy that is no baseline."""
    import baselines

    if s.gains is None:
        return s.policy
    if s.policy not in baselines.NAMES:
        raise DeployError(f"--gains {s.gains}: gains are a baseline's, and --policy "
                          f"{s.policy} is not one ({', '.join(baselines.NAMES)})")
    return baselines.WithGains(s.policy, s.gains)


def _check_policy(s: DeploySettings) -> None:
    from agents.resolve import make_policy
    from prs3_env.policy import PolicyError

    spec = policy_spec(s)
    try:
        make_policy(spec, s.params)  # a bad spec fails here, with its message
    except (PolicyError, OSError, ValueError, KeyError) as exc:
        what = f"--gains {s.gains}" if s.gains is not None else f"--policy {s.policy}"
        raise DeployError(f"{what}: {exc.args[0] if exc.args else exc}") from exc


def check_outputs(s: DeploySettings) -> None:
    """The emulator's journal and state files can be written where asked (a file made and
    removed in their folder: a read-only mount refuses it, whatever the permission bits say
    to root)."""
    import tempfile
    from pathlib import Path

    for option, path in (("--journal", s.journal), ("--emulator-state", s.emulator_state)):
        if path is None or s.real:
            continue
        folder = Path(path).parent
        try:
            folder.mkdir(parents=True, exist_ok=True)
            with tempfile.NamedTemporaryFile(dir=folder, prefix=".prs3-probe-"):
                pass
        except OSError as exc:
            raise DeployError(f"{option} {path}: the folder {folder} cannot be written "
                              f"({exc.strerror or exc}); choose a writable folder") from exc


def check_log(s: DeploySettings, motion: MotionConfig) -> LogSpace | None:
    """The log's target (:func:`~hw_bridge.cycle_log.check_log_target`) for this run."""
    if s.log is None:
        return None
    try:
        return check_log_target(s.log, cycles_bound(s, motion), s.overwrite, s.log_fault)
    except LogError as exc:
        raise DeployError(str(exc)) from exc


# --- 2.-4. the processes -----------------------------------------------------------------
class _Processes:
    """What :func:`deploy` started, stopped in reverse order whatever happens, each with a
    timeout: problems are collected, never raised."""

    def __init__(self) -> None:
        self.lock: CardLock | None = None
        self.log: CycleLog | None = None
        self.server: Any = None
        self.address: ServerAddress | None = None
        self.runner: Any = None
        self.watchdog: Any = None
        self.backend: Any = None      # opened, and not yet handed to the loop (which closes it)
        self.problems: list[str] = []

    def stop(self) -> None:
        from hw_bridge.card_server import stop_card_server

        steps: list[tuple[str, Callable[[], Any]]] = []
        if self.backend is not None:
            steps.append(("the cards' backend", self.backend.close))
        if self.runner is not None:
            steps.append(("the policy worker", self.runner.close))
        if self.watchdog is not None:
            steps.append(("the supervisor", self._stop_watchdog))
        if self.log is not None:
            steps.append(("the log writer", self.log.close))
        if self.server is not None and self.address is not None:
            server, address = self.server, self.address
            steps.append(("the card server", lambda: stop_card_server(server, address, 10.0)))
        if self.lock is not None:
            steps.append(("the cards' lock", self.lock.release))
        for what, step in steps:
            try:
                problem = step()
                if isinstance(problem, str) and problem:
                    self.problems.append(problem)
            except Exception as exc:  # noqa: BLE001 - stop the others, then say it
                self.problems.append(f"stopping {what}: {type(exc).__name__}: {exc}")

    def _stop_watchdog(self) -> None:
        watchdog = self.watchdog
        process = watchdog.process
        process.join(10.0)  # it ends by itself once the loop finished or it landed
        if process.is_alive():
            process.kill()
            process.join(5.0)
        watchdog.close()


def _open_cards(s: DeploySettings, procs: _Processes, side_cpu: int, reference: Reference,
                confirm: Callable[[str], bool] | None) -> tuple[Any, Any]:
    """(access, backend) on the cards; the cards locked first."""
    from hw_bridge.access import CardAccess

    if not s.real:
        from hw_bridge.backends import EmulatedBackend
        from hw_bridge.card_server import EmulatorSpec, RemoteCards, start_card_server
        from hw_bridge.motion import rest_pose

        address = s.card_server
        if s.emulator_state is not None or address is not None:
            # the emulator by its state file and its server: a run on either is refused
            procs.lock = _lock(card_names(emulator_state=s.emulator_state,
                                          card_server=None if address is None
                                          else address.path))
        if address is None:
            pose = rest_pose(s.params) if s.start == "rest" else reference.initial_pose()
            z, roll, pitch = (float(x) for x in pose)
            options: dict[str, object] = {"amplifiers_enabled": not s.dry_run}
            if s.dac_delay is not None:
                options["dac_delay"] = s.dac_delay
            built = s.emulated_robot or s.params
            spec = EmulatorSpec(built.to_toml_string(), (z, roll, pitch), options)
            procs.server, address = start_card_server(
                spec, s.journal, s.emulator_state,
                realtime=(70, side_cpu) if s.realtime else None)
            procs.address = address
            procs.lock = _lock(card_names(card_server=address.path), procs.lock)
        access = CardAccess(s.realtime, server=address, owner=procs.lock)
        return access, EmulatedBackend(s.params, RemoteCards(address), realtime=s.realtime)
    from hw_bridge.cards import check_isa_base
    from hw_bridge.comedi import ComediError
    from hw_bridge.ports import PortOpenError

    if s.backend == "devport" and not s.pci_resource:
        raise DeployError("--backend devport needs --pci-resource (the PCI-1720's BAR2 resource "
                          "file in /sys/bus/pci/devices/...)")
    try:
        check_isa_base(s.pcl_base)
    except ValueError as exc:
        raise DeployError(f"--pcl-base: {exc}") from exc
    pci = s.pci_resource if s.backend == "devport" else None
    comedi = s.comedi_device if s.backend == "comedi" else None
    procs.lock = _lock(card_names(pci_resource=pci, comedi_device=comedi, pcl_base=s.pcl_base))
    if confirm is not None and not s.dry_run and not confirm(
            f"The robot will rise off its lower stops, run for {_run_duration(s)} s under "
            f"{s.policy} (commands clamped at {s.max_volts} V) and land. Is the emergency "
            "stop in reach?"):
        raise DeployError("not started", 1)
    access = CardAccess(True, pci_resource=pci, comedi_device=comedi, pcl_base=s.pcl_base,
                        isa_access=s.isa_access, owner=procs.lock)
    try:
        return access, access.open(s.params)
    except (PortOpenError, ComediError, ValueError) as exc:
        raise DeployError(str(exc)) from exc


def _takeover(watchdog: Any) -> str:
    """What became of the platform after the loop gave the cards up."""
    import json

    if watchdog is None:
        return "0 V written (no supervisor)"
    try:
        outcome = json.loads(watchdog.report.read_text())
    except (OSError, ValueError):
        return "the supervisor took over (its report could not be read)"
    if outcome.get("landed"):
        return (f"the supervisor landed the platform "
                f"({1e3 * outcome.get('stop_max_speed_m_s', float('nan')):.1f} mm/s after the "
                "brake)")
    return f"the supervisor could not land it: {outcome.get('error', 'rest not confirmed')}"


def _unclaim(log: str) -> None:
    try:
        os.unlink(log)
    except OSError:
        pass


def _lock(names: list[str], lock: CardLock | None = None) -> CardLock:
    """``names`` locked (into ``lock``, or a new lock); :class:`DeployError` if held."""
    try:
        if lock is None:
            return CardLock(names, role="prs3 deploy")
        lock.add(names)
        return lock
    except CardsBusy as exc:
        raise DeployError(str(exc)) from exc
    except OSError as exc:
        raise DeployError(f"the cards' lock could not be taken ({exc}); the lock folder must "
                          "be writable") from exc


def deploy(s: DeploySettings, say: Callable[[str], None] = _print,
           warn: Callable[[str], None] | None = None,
           confirm: Callable[[str], bool] | None = None) -> RunSummary:
    """Run ``s.policy`` on the cards (see the module's docstring for the order of things).

    ``say`` and ``warn``: one line each for the operator (standard output and error);
    ``confirm``: asked before the real cards move (None: go ahead). Returns the loop's
    :class:`~hw_bridge.loop.RunSummary` (its ``ended`` is "completed" or why it stopped, its
    ``log_lost`` why the log stopped being written); raises :class:`DeployError` (one line and
    an exit code) when the run was refused or failed. Every process started here has ended
    when it returns or raises.
    """
    from agents.resolve import make_policy
    from hw_bridge.loop import run as run_loop
    from hw_bridge.policy_worker import ProcessRunner, WorkerError
    from hw_bridge.realtime import default_loop_cpu, realtime_setup
    from hw_bridge.supervisor import Supervisor
    from prs3_env.policy import Policy, PolicyError

    warn = warn or (lambda text: _print(text, sys.stderr))
    safety, motion = _configs(s, say, warn)
    check_reference(s, safety)
    _check_policy(s)
    check_outputs(s)
    space = check_log(s, motion)
    if space is not None:
        say(f"log: {s.log}, up to {space.needed / 1e6:.1f} MB for at most {space.cycles} cycles "
            f"(rise, run and two landings); {space.free / 1e6:.1f} MB free")
    cpu = default_loop_cpu() if s.cpu is None else s.cpu
    # paced: the loop (and its policy) on its CPU, the supervisor and the emulated cards on
    # another where there is one
    others = sorted(set(os.sched_getaffinity(0)) - {cpu})
    side_cpu = others[0] if others else cpu
    if (s.realtime or s.real) and not s.dry_run:
        check_host_timing(s, cpu, say)
    procs = _Processes()
    summary: RunSummary | None = None
    try:
        access, backend = _open_cards(s, procs, side_cpu, s.reference, confirm)
        procs.backend = backend
        if s.log is not None:
            procs.log = CycleLog(s.log, survives_the_loop=True, fault=s.log_fault,
                                 cpu=side_cpu if backend.paced else None)
            if procs.log.lost:
                raise DeployError(f"--log: {procs.log.lost}")
        paced = backend.paced
        policy: Policy | ProcessRunner
        try:
            if s.in_process:
                policy = make_policy(policy_spec(s), s.params)
            else:
                policy = procs.runner = ProcessRunner(
                    functools.partial(make_policy, policy_spec(s), s.params), s.params,
                    backend.clock, hang_timeout=s.hang_timeout,
                    realtime=(79, cpu) if paced else None)
        except (PolicyError, WorkerError) as exc:
            raise DeployError(str(exc)) from exc
        if not s.dry_run:
            procs.watchdog = Supervisor(s.params, access, motion, safety, s.log,
                                        timeout=s.watchdog_timeout,
                                        cpu=side_cpu if paced else None)
        if paced:
            for item in realtime_setup(cpu=cpu):
                warn(f"running without {item}")
        procs.backend = None  # the loop closes it
        phases = PhaseReporter(say)  # the loop's phases, printed by a thread of their own
        try:
            summary = run_loop(policy, backend, s.reference, duration=s.duration,
                               safety=safety, motion=motion, log_path=s.log,
                               dry_run=s.dry_run, start=s.start, watchdog=procs.watchdog,
                               max_late_cycles=s.max_late_cycles,
                               timing_stops=not s.timing_only, log=procs.log,
                               on_phase=phases)
        except Exception as exc:
            raise DeployError(f"the run failed ({type(exc).__name__}: {exc}); "
                              f"{_takeover(procs.watchdog)}", FAILED) from exc
        finally:
            phases.close()
    finally:
        procs.stop()
        for problem in procs.problems:
            warn(problem)
        if summary is None and s.log is not None and (procs.log is None
                                                      or procs.log.rows_added == 0):
            _unclaim(s.log)  # refused before the first cycle: the log was never this run's
    return dataclasses.replace(summary, log_lost=procs.log.lost if procs.log else "")
