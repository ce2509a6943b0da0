"""``prs3 compare`` (``make run``): every controller and the shipped agent on the robustness
protocol (or, with ``--nominal``, one episode per standard task)."""

from __future__ import annotations

import argparse
import sys
import time

from prs3_cli.common import unknown_names


def add_parser(sub: argparse._SubParsersAction) -> None:
    comp = sub.add_parser("compare", help="compare the paper's controllers (and RL agents) on "
                                          "the robustness protocol and write the tables")
    comp.add_argument("--out", default="results/compare", help="output folder")
    comp.add_argument("--workers", type=int, default=None, help="processes (default: cores)")
    comp.add_argument("--controllers", nargs="*", help="subset of the controllers")
    comp.add_argument("--gains", default="tuned", metavar="SET|FILE",
                      help="the controllers' gains: a set's name (tuned, hand) or a gain file "
                           "(prs3 tune --out) (default: %(default)s)")
    comp.add_argument("--agent", action="append", default=None, metavar="[NAME=]FILE",
                      help="an agent file to compare beside the controllers, under the table "
                           "name NAME (default rl_agent, or agent_K for several; repeatable; "
                           "default: the shipped agent; 'none' for no agent)")
    comp.add_argument("--conditions", type=int, default=8,
                      help="eval plants and loops drawn from the protocol's distribution")
    comp.add_argument("--references", type=int, default=1,
                      help="random eval references per task family, beside the standard ones")
    comp.add_argument("--no-margins", action="store_true",
                      help="skip the delay and model-error margins")
    comp.add_argument("--no-common-gains", action="store_true",
                      help="run the laws at their tuned gains only (not also at the common "
                           "(w, zeta), Paden-Panja's tuned pair)")
    comp.add_argument("--nominal", action="store_true",
                      help="only one episode per standard task on the nominal robot (fast)")
    comp.add_argument("--seed", type=int, default=0, help="episode seed of --nominal")
    comp.add_argument("--ray-address", help="run the episodes on a Ray cluster at this address "
                                            "('local' starts a local Ray instance)")
    comp.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import baselines

    names = args.controllers or list(baselines.NAMES)
    unknown = unknown_names("controllers", names, list(baselines.NAMES))
    if unknown:
        print(f"prs3 compare: {unknown}", file=sys.stderr)
        return 2
    executor = "ray" if args.ray_address else "vector"
    ray_address = None if args.ray_address == "local" else args.ray_address
    start = time.perf_counter()
    print("prs3 compare: reading the gain set and the agent files", flush=True)
    try:
        # every agent file read before the first episode: a bad one is one line, not a
        # traceback after the controllers' runs (with --nominal only the ones named)
        agents = [] if args.nominal and args.agent is None else agent_specs(args.agent, names)
        check_agents(agents)
        laws = law_specs(names, args.gains)
    except (ValueError, KeyError) as err:
        print(f"prs3 compare: {err.args[0] if err.args else err}", file=sys.stderr)
        return 2
    if args.nominal:
        return _nominal(args, laws, agents, executor, ray_address, start)
    from experiments.robustness import (
        ProtocolSize,
        common_gain_policies,
        delay_margin,
        model_margin,
        run_protocol,
        write_report,
    )

    try:
        common = [] if args.no_common_gains else common_gain_policies(names, args.gains)
    except KeyError as err:
        print(f"prs3 compare: --gains {args.gains}: {err.args[0] if err.args else err}; "
              "pass --no-common-gains to run without them", file=sys.stderr)
        return 2
    policies = laws + agents + common
    size = ProtocolSize(conditions=args.conditions, random_references=args.references)
    print(f"prs3 compare: {len(names) + len(agents)} policies"
          + ("" if args.no_common_gains else
             f" (the {len(names)} laws also at the common gains, w = {common[0].omega:.2f} "
               f"rad/s, zeta = {common[0].zeta:g})")
          + " on the robustness protocol "
          f"({size.conditions} eval plants x {2 * (1 + size.random_references)} references; "
          f"{args.workers or 'all'} worker processes)")
    phases = 1 if args.no_margins else 3
    results, conditions, refs = run_protocol(policies, size, workers=args.workers,
                                             executor=executor, ray_address=ray_address,
                                             progress=f"1/{phases} robustness protocol")
    delays: dict = {}
    models: dict = {}
    if not args.no_margins:
        delays = delay_margin(laws + agents, workers=args.workers,
                              progress="2/3 delay margins")
        models = model_margin([n for n in names if n != "pid"], args.gains,
                              workers=args.workers, progress="3/3 model-error margins")
    agent_names = [a.name for a in agents]
    from experiments.progress import heartbeat

    with heartbeat("writing the tables (bootstrap intervals) and figures"):
        written = write_report(results, conditions, refs, delays, models, args.out,
                               agents=agent_names, gains=args.gains)
    print(written.tables)
    print(f"wrote {', '.join(str(p) for p in written.paths.values())} in "
          f"{time.perf_counter() - start:.1f} s")
    return 0


def agent_specs(given: list[str] | None, controllers: list[str]) -> list:
    """The ``--agent`` arguments as :class:`~experiments.robustness.AgentSpec` (``NAME=FILE``
    or ``FILE``; None: the shipped agent; ``["none"]``: no agent), or a ``ValueError`` naming
    the argument that is not a fresh table name."""
    from experiments.robustness import AgentSpec

    if given == ["none"]:
        return []
    entries: list[str | None] = list(given) if given else [None]
    specs: list = []
    for k, entry in enumerate(entries):
        default = "rl_agent" if len(entries) == 1 else f"agent_{k}"
        path: str | None
        if entry is not None and "=" in entry:
            name, path = entry.split("=", 1)
            if not name.isidentifier():
                raise ValueError(f"--agent {entry!r}: NAME must be an identifier (letters, "
                                 "digits, _)")
        else:
            name, path = default, entry
        if name in controllers or name in (s.name for s in specs):
            raise ValueError(f"--agent {entry!r}: the table name {name!r} is taken; give "
                             "NAME=FILE with another name")
        specs.append(AgentSpec(path, name))
    return specs


def law_specs(names: list[str], gains: str) -> list:
    """The controllers as the harness runs them: their names at the tuned set, else each at
    the gain set ``gains`` (:class:`baselines.WithGains`); every law's gains read first, so a
    file without one is an error before any episode (``KeyError``/``ValueError``)."""
    import baselines

    if gains == "tuned":
        return list(names)
    for name in names:
        baselines.load_gains(name, gains)
    return [baselines.WithGains(name, gains) for name in names]


def check_agents(specs: list) -> None:
    """Read every agent file of ``specs``: ``ValueError`` naming the ``--agent`` argument whose
    file is missing or is not a prs3 agent file."""
    import agents

    for spec in specs:
        try:
            agents.load(spec.path)
        except ValueError as err:             # agents.AgentError
            raise ValueError(f"--agent {spec.path or '(the shipped agent)'}: {err}") from None


def _nominal(args: argparse.Namespace, names: list, agents: list, executor: str,
             ray_address: str | None, start: float) -> int:
    from experiments.harness import run_comparison
    from experiments.outputs import markdown_table, write_outputs
    from experiments.standard import standard_tasks

    tasks = standard_tasks(seed=args.seed)
    print(f"prs3 compare --nominal: {len(names)} controllers"
          + (f" and {len(agents)} agent{'s' if len(agents) > 1 else ''}" if agents else "")
          + f" x {len(tasks)} tasks on the nominal virtual robot ({args.workers or 'all'} "
          "worker processes)")
    results = run_comparison([*names, *agents], tasks, workers=args.workers,
                             executor=executor, ray_address=ray_address)
    paths = write_outputs(results, args.out, tasks)
    for task in tasks:
        print(f"\n{task.name}: errors e = q - q_d per slider [m] (Tables 5-6's columns)")
        print(markdown_table(results, task.name))
    print(f"\nwrote {', '.join(str(p) for p in paths.values())} in "
          f"{time.perf_counter() - start:.1f} s")
    return 0
