"""The kit's layers import only downward, no import forms a circle, and the robot's PC needs no
simulator (``docs/architecture.md``)."""

from __future__ import annotations

import ast
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("prs3_env", "baselines", "agents", "hw_bridge", "experiments", "prs3_cli")

#: Bottom to top: a module may import its own layer and the layers below, never above. A name
#: covers a module and its submodules; "=name" the module alone.
LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("package entry", ("=prs3_env",)),  # registers the environments once Gymnasium is loaded
    ("robot model", ("prs3_env.robot", "prs3_env.models")),
    ("figures", ("prs3_env.figures",)),  # the one plotting style, for every layer that draws
    ("references, observation, policy", ("prs3_env.references", "prs3_env.observation",
                                         "prs3_env.policy", "prs3_env.action")),
    ("simulation", ("prs3_env.sim",)),
    ("environments", ("prs3_env.envs",)),
    ("identification", ("prs3_env.identification",)),
    ("baselines", ("baselines",)),
    ("agents", ("agents",)),
    ("hardware bridge", ("hw_bridge",)),
    ("experiments", ("experiments",)),
    ("command line", ("prs3_cli",)),
)
#: Third-party packages a layer may not import at all (at module level or in a function).
FORBIDDEN = {
    "robot model": ("mujoco", "gymnasium", "torch", "stable_baselines3", "matplotlib"),
    "references, observation, policy": ("mujoco", "gymnasium", "torch", "stable_baselines3"),
    "baselines": ("mujoco", "gymnasium", "torch", "stable_baselines3"),
}


def layer_of(module: str) -> int:
    """Index of the layer a module belongs to (the longest matching prefix)."""
    best, best_len = -1, -1
    for index, (_, prefixes) in enumerate(LAYERS):
        for prefix in prefixes:
            if prefix.startswith("="):
                hit = module == prefix[1:]
            else:
                hit = module == prefix or module.startswith(prefix + ".")
            if hit and len(prefix) > best_len:
                best, best_len = index, len(prefix)
    if best < 0:
        raise AssertionError(f"{module} belongs to no layer: add it to LAYERS")
    return best


def modules() -> Iterator[tuple[str, Path]]:
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            yield ".".join(parts), path


def imports(path: Path) -> Iterator[tuple[str, int, bool]]:
    """(imported module, line, at module level) for every import statement of a file."""
    tree = ast.parse(path.read_text(), str(path))
    top = {id(node) for node in tree.body}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, node.lineno, id(node) in top
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module, node.lineno, id(node) in top
            for alias in node.names:  # "from package import module" imports the module
                yield f"{node.module}.{alias.name}", node.lineno, id(node) in top


ALL = dict(modules())


def own(name: str) -> str | None:
    """The kit's module that ``name`` is (or None for a third-party one / a plain name)."""
    return name if name in ALL else None


def test_every_import_goes_downward():
    upward = []
    for module, path in ALL.items():
        mine = layer_of(module)
        for name, line, _ in imports(path):
            target = own(name)
            if target is None:
                continue
            theirs = layer_of(target)
            if theirs > mine:
                upward.append(f"{path.relative_to(ROOT)}:{line}: {module} ({LAYERS[mine][0]}) "
                              f"imports {target} ({LAYERS[theirs][0]})")
    assert not upward, "imports going up a layer:\n" + "\n".join(upward)


def test_low_layers_import_no_simulator_learning_library_or_gui():
    found = []
    for module, path in ALL.items():
        banned = FORBIDDEN.get(LAYERS[layer_of(module)][0], ())
        for name, line, _ in imports(path):
            if name.split(".")[0] in banned:
                found.append(f"{path.relative_to(ROOT)}:{line}: {module} imports {name}")
    assert not found, "\n".join(found)


def test_no_import_forms_a_circle():
    graph = {module: sorted({t for n, _, _ in imports(path) if (t := own(n)) and t != module})
             for module, path in ALL.items()}
    # a package's __init__ re-exporting its own modules is not a circle through it
    for module in graph:
        graph[module] = [t for t in graph[module] if not module.startswith(t + ".")]
    state: dict[str, int] = {}
    cycles: list[list[str]] = []

    def visit(node: str, stack: list[str]) -> None:
        state[node] = 1
        stack.append(node)
        for nxt in graph[node]:
            if state.get(nxt) == 1:
                cycles.append(stack[stack.index(nxt):] + [nxt])
            elif nxt not in state:
                visit(nxt, stack)
        stack.pop()
        state[node] = 2

    for module in graph:
        if module not in state:
            visit(module, [])
    assert not cycles, "import circles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_the_layer_table_covers_every_module():
    unplaced = []
    for module in ALL:
        try:
            layer_of(module)
        except AssertionError:
            unplaced.append(module)
    assert ALL and not unplaced, f"modules in no layer (add them to LAYERS): {unplaced}"


@pytest.mark.parametrize("statement", [
    "import hw_bridge, hw_bridge.loop, hw_bridge.backends, hw_bridge.cards, hw_bridge.safety",
    "import prs3_env.robot.dynamics, prs3_env.robot.kinematics, prs3_env.robot.sensors",
    "import prs3_env.observation, prs3_env.policy, prs3_env.references",
    "import baselines, agents",
    "import agents; agents.load(); agents.describe(agents.policy.PRETRAINED)",
    "import prs3_cli.main",
])
def test_the_robots_pc_needs_no_simulator(statement):
    code = (f"import sys; {statement}; "
            "bad = [m for m in ('mujoco', 'gymnasium', 'torch', 'stable_baselines3') "
            "if m in sys.modules]; "
            "assert not bad, bad")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            cwd=ROOT)
    assert result.returncode == 0, result.stderr


BLOCKER = '''
import importlib.abc, sys
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("mujoco", "gymnasium", "torch", "stable_baselines3"):
            raise ImportError(f"{name} is not installed on this robot PC")
sys.meta_path.insert(0, Block())
'''


@pytest.mark.slow
@pytest.mark.parametrize("policy", ["pd_g", "agents/pretrained/track_residual_sac.zip"])
def test_deploy_on_the_ports_runs_without_mujoco_or_gymnasium(tmp_path, policy):
    """``prs3 deploy --backend devport`` with a baseline or the shipped agent file, where
    importing MuJoCo, Gymnasium, torch or stable-baselines3 fails: the cards are files standing
    for the PCI-1720's BAR (its range register reading back +-10 V) and ``/dev/port`` (all
    zeros: the encoders read 0), the loop paced by the wall clock. Files do not move like a
    robot, so it is a dry run (the amplifiers disabled): the policy in its worker process, 0 V
    to the DAC."""
    bar, ports = tmp_path / "resource2", tmp_path / "port"
    registers = bytearray(0x20)
    registers[0x08] = 0xFF  # a file reads back what was written: the range, too
    bar.write_bytes(bytes(registers))
    ports.write_bytes(bytes(0x400))
    code = BLOCKER + f'''
import hw_bridge.ports as ports
ports.DevPortIO.__init__.__defaults__ = ({str(ports)!r},)
from prs3_cli.main import main
code = main(["deploy", "--policy", {policy!r}, "--backend", "devport", "--pci-resource",
             {str(bar)!r}, "--isa-access", "devport", "--reference", "hold", "--duration", "0.2",
             "--dry-run",
             "--amplifiers-disabled", "--log", {str(tmp_path / "run.csv")!r}])
assert code == 0, code
assert not [m for m in ("mujoco", "gymnasium", "torch", "stable_baselines3")
            if m in sys.modules]
'''
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            cwd=ROOT, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "20 cycles" in result.stdout and "completed" in result.stdout
    # the last bytes written to the PCI-1720's DAC registers are 0x800 on all four channels
    dac = bar.read_bytes()[:8]
    assert all(dac[2 * n] == 0x00 and dac[2 * n + 1] == 0x08 for n in range(4))


def test_every_compiled_module_shares_the_kernel_cache_stamp():
    """A module whose functions are compiled (it imports numba or the kit's ``jit``) is listed
    in ``prs3_env.robot.compiled.KERNEL_MODULES``: compiled functions call one another across
    modules, and numba's own cache checks only the caller's source, so a change to a callee
    must invalidate every cached caller (the shared stamp), or they would run stale code."""
    from prs3_env.robot.compiled import KERNEL_MODULES

    compiled = set()
    for module, path in ALL.items():
        if not module.startswith("prs3_env"):
            continue
        for name, _, _ in imports(path):
            if name.split(".")[0] == "numba" or name.startswith("prs3_env.robot.compiled"):
                compiled.add(path.relative_to(ROOT / "prs3_env").as_posix())
    assert compiled, "no compiled module found"
    assert sorted(compiled - set(KERNEL_MODULES)) == []
    missing = [m for m in KERNEL_MODULES if not (ROOT / "prs3_env" / m).exists()]
    assert not missing, missing
