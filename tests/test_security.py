"""Every loader of the kit reads data only (``docs/security.md``): a source check that catches a
regression, and the files the repository ships.

The rules, over every module of the kit's packages (standard-library ``ast``):

* no module imports a serialiser that runs code on load (pickle and its relatives);
* no call of ``eval``, ``exec``, ``compile`` or ``__import__``;
* importing a module by a name known only at run time (``importlib.import_module``) happens in
  the two places that do it by design: ``agents/__init__.py`` (its own fixed table of names) and
  ``agents/resolve.py`` (a ``module:callable`` policy, which is code by definition);
* ``allow_pickle`` is never true, and every ``np.load`` says ``allow_pickle=False``;
* ``torch.load`` only with ``weights_only=True``;
* stable-baselines3, whose ``load`` unpickles, is imported only by the training side
  (``agents/training.py``, ``agents/export.py``), which reads only trusted files.
"""

from __future__ import annotations

import ast
import zipfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("prs3_env", "baselines", "agents", "hw_bridge", "experiments", "prs3_cli")
CODE_ON_LOAD = ("pickle", "cPickle", "_pickle", "cloudpickle", "dill", "marshal", "shelve",
                "joblib")
CODE_CALLS = ("eval", "exec", "compile", "__import__")
IMPORT_BY_NAME = {"agents/__init__.py", "agents/resolve.py"}
#: Modules that may use stable-baselines3: training and exporting (trusted input only), the
#: learning-curve benchmark, which trains and evaluates models in memory and loads no file, and
#: the vector environment's stable-baselines3 adapter, which steps environments and loads nothing.
TRAINING_SIDE = {"agents/training.py", "agents/callbacks.py", "agents/export.py",
                 "experiments/learning_curves.py", "agents/vec_env.py"}
PICKLE_SUFFIXES = (".pkl", ".pickle", ".pt", ".pth", ".ckpt", ".joblib")


def sources() -> Iterator[tuple[str, ast.Module]]:
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            yield str(path.relative_to(ROOT)), ast.parse(path.read_text(), str(path))


def dotted(node: ast.expr) -> str:
    """``np.lib.format.read_array`` for an attribute chain, the name for a name, else ''."""
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        inner = dotted(node.value)
        return f"{inner}.{node.attr}" if inner else ""
    return ""


def keyword(call: ast.Call, name: str) -> ast.expr | None:
    return next((k.value for k in call.keywords if k.arg == name), None)


def is_constant(node: ast.expr | None, value: object) -> bool:
    return isinstance(node, ast.Constant) and node.value is value


def violations(name: str, tree: ast.Module) -> Iterator[str]:
    for node in ast.walk(tree):
        where = f"{name}:{getattr(node, 'lineno', '?')}"
        if isinstance(node, ast.Import | ast.ImportFrom):
            modules = ([a.name for a in node.names] if isinstance(node, ast.Import)
                       else [node.module or ""])
            for module in modules:
                top = module.split(".")[0]
                if top in CODE_ON_LOAD:
                    yield f"{where}: imports {module} (runs code on load)"
                if top == "stable_baselines3" and name not in TRAINING_SIDE:
                    yield f"{where}: imports stable-baselines3 outside the training side"
        if not isinstance(node, ast.Call):
            continue
        func = dotted(node.func)
        if func in CODE_CALLS:
            yield f"{where}: calls {func}()"
        if func.endswith("import_module") and name not in IMPORT_BY_NAME:
            yield f"{where}: imports a module by a run-time name"
        pickle_flag = keyword(node, "allow_pickle")
        if pickle_flag is not None and not is_constant(pickle_flag, False):
            yield f"{where}: allow_pickle is not False"
        if func in ("np.load", "numpy.load") and not is_constant(pickle_flag, False):
            yield f"{where}: np.load without allow_pickle=False"
        if func == "torch.load" and not is_constant(keyword(node, "weights_only"), True):
            yield f"{where}: torch.load without weights_only=True"


def test_every_loader_reads_data_only():
    found = [v for name, tree in sources() for v in violations(name, tree)]
    assert not found, "\n".join(found)


@pytest.mark.parametrize(("snippet", "expected"), [
    ("import pickle", "runs code on load"),
    ("from cloudpickle import loads", "runs code on load"),
    ("x = eval('1')", "calls eval()"),
    ("import numpy as np\nnp.load('f.npz')", "np.load without allow_pickle=False"),
    ("import numpy as np\nnp.load('f.npz', allow_pickle=True)", "allow_pickle is not False"),
    ("import torch\ntorch.load('w.pt')", "torch.load without weights_only=True"),
    ("import importlib\nimportlib.import_module(name)", "run-time name"),
    ("import stable_baselines3", "outside the training side"),
])
def test_the_source_check_catches_each_rule(snippet, expected):
    found = list(violations("hw_bridge/example.py", ast.parse(snippet)))
    assert any(expected in v for v in found), found


def test_the_packages_ship_no_pickled_file():
    shipped = [p for package in PACKAGES for p in (ROOT / package).rglob("*")
               if p.is_file() and "__pycache__" not in p.parts]
    assert not [p for p in shipped if p.suffix in PICKLE_SUFFIXES]
    archives = [p for p in shipped if p.suffix in (".zip", ".npz")]
    assert archives, "the shipped agent file should be among the packages' files"
    for path in archives:
        with zipfile.ZipFile(path) as zf:
            for name in zf.namelist():
                head = zf.open(name).read(2)
                assert not (head[:1] == b"\x80" and 2 <= head[1] <= 5), f"{path}:{name}"
                assert not name.endswith(PICKLE_SUFFIXES), f"{path}:{name}"


def test_the_test_fixture_is_plain_arrays():
    with np.load(ROOT / "tests" / "data" / "shipped_agent_actions.npz",
                 allow_pickle=False) as table:
        assert all(table[name].dtype.kind in "fU" for name in table.files)
