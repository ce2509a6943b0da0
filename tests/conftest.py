"""Shared test set-up: headless rendering must be chosen before mujoco is imported, and the
fast tier (``make test-fast``) is marked here."""

import os
import shutil
import tempfile
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest  # noqa: E402

from hw_bridge.ownership import LOCK_FOLDER_VARIABLE  # noqa: E402
from prs3_env.robot.compiled import NOTICE_VARIABLE  # noqa: E402
from prs3_env.robot.params import RobotParams  # noqa: E402

# the kernels' compile notice goes to stderr in whichever test compiles first: off for the
# suite (and the processes its tests start), whose tests read commands' stderr line by line
os.environ[NOTICE_VARIABLE] = "0"


@pytest.fixture(scope="session")
def robot() -> RobotParams:
    """The bundled robot file."""
    return RobotParams.default()


#: The fast tier (``make test-fast``: ``-m "fast and not slow"``): the modules of pure
#: functions and contracts whose tests take a few seconds each file (junit timings of a
#: fresh-clone CI run, 2026-12-18). A module joins when its tests are quick and need no long
#: simulation; ``make test`` runs every test either way.
FAST_MODULES = frozenset({
    "test_agent_files", "test_as_built", "test_baselines", "test_cli_errors", "test_divergence",
    "test_drive", "test_env_options", "test_formulas_once", "test_hw_cards", "test_hw_processes",
    "test_hw_realtime", "test_hw_safety", "test_identification_reliability", "test_kinematics",
    "test_laws",
    "test_observation", "test_packaging", "test_paper_page", "test_paper_prose", "test_params",
    "test_period_kernel", "test_plant", "test_progress", "test_protocol", "test_readme",
    "test_references", "test_results_schema", "test_rows", "test_run_log", "test_security",
    "test_sensors", "test_signals", "test_statistics", "test_tuning", "test_wait_for",
})


_LOCKS_PREFIX = "prs3-locks-"


def pytest_configure(config: pytest.Config) -> None:
    """Each test process keeps its card locks in a folder of its own: tests that run a bridge
    on the real cards' names (the PCL-833 at 0x300, on fake port files) would otherwise hold
    the machine's /run/lock entries and refuse one another across processes, and those of a
    real run. The bridge's subprocesses inherit it, so the lock tests still see each other
    (an xdist worker inherits its controller's environment: each makes its own anyway)."""
    os.environ[LOCK_FOLDER_VARIABLE] = tempfile.mkdtemp(prefix=_LOCKS_PREFIX)


def pytest_unconfigure(config: pytest.Config) -> None:
    """Remove this process's lock folder (:func:`pytest_configure`)."""
    folder = os.environ.pop(LOCK_FOLDER_VARIABLE, "")
    if Path(folder).name.startswith(_LOCKS_PREFIX):
        shutil.rmtree(folder, ignore_errors=True)


def _shares_a_module_fixture(item: pytest.Item) -> bool:
    """Whether ``item`` uses a module-scoped fixture (an identification, a trained agent)."""
    info = getattr(item, "_fixtureinfo", None)
    return info is not None and any(d.scope == "module" for defs in
                                    info.name2fixturedefs.values() for d in defs)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark the tests of :data:`FAST_MODULES` ``fast``; keep the tests of a module that
    shares a module-scoped fixture in one ``xdist_group`` (``--dist loadgroup`` then builds
    the fixture once, in one process, and hands out every other test on its own)."""
    for item in items:
        module = getattr(item, "module", None)
        if module is None:
            continue
        if module.__name__.rsplit(".", 1)[-1] in FAST_MODULES:
            item.add_marker(pytest.mark.fast)
        if _shares_a_module_fixture(item):
            item.add_marker(pytest.mark.xdist_group(module.__name__))


def pytest_ignore_collect(collection_path: Path, config: pytest.Config) -> bool | None:
    """A run of the fast tier (a ``-m`` expression that names ``fast``) collects only its
    modules: importing the others (torch, stable-baselines3) costs seconds."""
    if ("fast" in (config.getoption("markexpr") or "") and collection_path.suffix == ".py"
            and collection_path.name.startswith("test_")):
        return collection_path.stem not in FAST_MODULES
    return None
