"""A long command is never silent: the progress of its episodes and simulated steps, one line
at the start and then at most every five seconds of the (injected) clock, with the time
elapsed and an estimate of the time left; and the harness reports every step it runs."""

from __future__ import annotations

import io
from dataclasses import replace

import pytest

from experiments.harness import Task, run_comparison
from experiments.progress import LINE_EVERY_S, Progress
from experiments.standard import tracking_reference
from prs3_env.robot.params import RobotParams


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_a_line_at_the_start_then_one_every_five_seconds_and_one_at_the_end():
    clock, out = Clock(), io.StringIO()
    bar = Progress("1/3 robustness protocol", total_steps=1000, total_episodes=4, stream=out,
                   clock=clock, live=False)
    assert out.getvalue() == ("1/3 robustness protocol: 0/4 episodes, 0 % of 1000 steps, "
                              "0 s elapsed, about ? left\n")
    for _ in range(9):                    # 0.5 s apart: one line when 5 s have passed
        clock.t += 0.5
        bar.advance(steps=25)
    assert out.getvalue().count("\n") == 1
    clock.t += 0.5
    bar.advance(steps=25, episodes=1)
    lines = out.getvalue().splitlines()
    assert len(lines) == 2 and LINE_EVERY_S == 5.0
    # 250 of 1000 steps in 5 s: 15 s left at that pace
    assert lines[1] == ("1/3 robustness protocol: 1/4 episodes, 25 % of 1000 steps, 5 s "
                        "elapsed, about 15 s left")
    clock.t += 200.0
    bar.advance(steps=750, episodes=3)
    bar.close()
    last = out.getvalue().splitlines()[-1]
    assert last.startswith("1/3 robustness protocol: 4/4 episodes, 100 % of 1000 steps, "
                           "3.4 min elapsed, about 0 s left")
    with pytest.raises(ValueError, match="totals must not be negative"):
        Progress("x", -1, 0, stream=out, live=False)


def test_the_harness_reports_every_planned_step_of_every_episode(capsys):
    params = RobotParams.default()
    ref = replace(tracking_reference(params), duration=0.5)    # 50 periods of 10 ms
    tasks = [Task(f"t{i}", "PRS3-Track-v0", ref, seed=i) for i in range(2)]
    run_comparison(["pd_g", "paden_panja"], tasks, workers=1, keep_traces=False,
                   progress="check")
    err = capsys.readouterr().err.strip().splitlines()
    assert err[0] == "check: 0/4 episodes, 0 % of 200 steps, 0 s elapsed, about ? left"
    assert err[-1].startswith("check: 4/4 episodes, 100 % of 200 steps, ")


def test_a_compile_of_the_kits_kernels_is_announced_once():
    """The first compile (not a cache load) of a kit kernel in a process says so on one line;
    the rest of the compiles, and other code's, pass silently."""
    from prs3_env.robot import compiled
    from prs3_env.robot.compiled import PACKAGE, CompileNotice

    assert compiled.NOTICE is not None          # listening to numba's compile events
    out = io.StringIO()
    notice = CompileNotice(out)
    notice.notify("/somewhere/else/model.py")
    assert out.getvalue() == "" and notice.compiled == 0
    notice.notify(str(PACKAGE / "envs" / "kernel.py"))
    notice.notify(str(PACKAGE / "sim" / "period.py"))
    assert notice.compiled == 2
    assert out.getvalue() == ("prs3: compiling the kit's kernels (about 1-2 min on 2 cores, "
                              "once; cached beside the modules)\n")


def test_a_step_of_unknown_size_says_it_works_until_it_ends():
    """progress.heartbeat: a line when the block starts, one every ``every_s`` while it runs
    (the block waits for two of them: no wall-clock verdict), one when it ends."""
    import io
    import threading

    from experiments.progress import heartbeat

    class Lines(io.StringIO):
        def __init__(self) -> None:
            super().__init__()
            self.two = threading.Event()

        def write(self, text: str) -> int:
            n = super().write(text)
            if self.getvalue().count("writing: ") >= 2:
                self.two.set()
            return n

    out = Lines()
    with heartbeat("writing", stream=out, every_s=0.01):
        assert out.two.wait(60.0)
    lines = out.getvalue().splitlines()
    assert lines[0] == "writing ..." and lines[-1].startswith("writing: done in ")
    assert all(line.startswith("writing: ") and line.endswith(" s") for line in lines[1:-1])
    assert len(lines) >= 4
