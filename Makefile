# prs3: the two commands of the README are `make run` and `make test`.
# Both create the virtual environment first (idempotent: re-runs only when
# pyproject.toml or constraints.txt changed).

PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# Debian packages the tests need: Mesa's EGL/GL for headless rendering.
APT_PACKAGES := libegl1 libgl1 libgl1-mesa-dri
export MUJOCO_GL ?= egl

.PHONY: venv system-packages run paper agents-compare simulate test test-fast lint bench robot clean

# Runs a long step with a line every 5 s while it works (pip and the first compilation print
# nothing for minutes otherwise): $(HEARTBEAT) "label" command args...; its exit status is the
# command's.
HEARTBEAT = sh -c 'label=$$1; shift; "$$@" & pid=$$!; t=0; \
  while kill -0 $$pid 2>/dev/null; do sleep 1; t=$$((t + 1)); \
    if [ $$((t % 5)) -eq 0 ] && kill -0 $$pid 2>/dev/null; then echo "  $$label: $$t s"; fi; \
  done; wait $$pid' heartbeat

venv: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	@$(MAKE) --no-print-directory system-packages
	@echo "creating the virtual environment $(VENV)"
	@$(HEARTBEAT) "venv" $(PYTHON) -m venv $(VENV)
	@echo "upgrading pip in $(VENV)"
	@$(HEARTBEAT) "pip: upgrading itself" $(BIN)/pip install --quiet --upgrade pip
	@echo "installing the kit and its dependencies (torch, MuJoCo, stable-baselines3: 1-3 min)"
	@$(HEARTBEAT) "pip: installing" $(BIN)/pip install --quiet -c constraints.txt \
	  -e ".[rl,dev,cluster,video]"
	@echo "compiling the kit's kernels once (cached beside their modules, 1-2 min)"
	@$(HEARTBEAT) "compiling" env MUJOCO_GL=egl $(BIN)/python -m experiments.warm_kernels
	@touch $(STAMP)

# Installs the Mesa libraries with apt-get only when one is missing.
system-packages:
	@missing=""; for p in $(APT_PACKAGES); do \
	  dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian packages:$$missing"; \
	  SUDO=""; [ "$$(id -u)" -ne 0 ] && SUDO=sudo; \
	  $$SUDO apt-get update -qq && $$SUDO apt-get install -y -qq $$missing; \
	fi

# The main job: the paper's nine controllers on the standard tasks, compared
# (tables and plots in results/compare).
run: venv
	$(BIN)/prs3 compare

# The paper's experiments (Tables 5-6, Figs. 7-10) with the paper's numbers beside
# the simulated ones: results/paper/results.md (the committed copy in docs/results is
# rewritten by `python -m experiments.paper --out docs/results`).
paper: venv
	$(BIN)/python -m experiments.paper --out results/paper

# The shipped RL agent beside the nine baselines on held-out references: results/agents/
# (the committed copy: `python -m experiments.agent_comparison --out docs/results`).
agents-compare: venv
	$(BIN)/python -m experiments.agent_comparison --out results/agents

# A short simulation of the robot that prints what it did.
simulate: venv
	$(BIN)/prs3 simulate

# The suite runs in two processes (pytest-xdist), handed out a test at a time (the tests of
# a module that shares a module-scoped fixture together: tests/conftest.py). The tests inject
# their clocks, so sharing the cores changes no verdict, only the wall time.
TEST_WORKERS ?= 2

test: venv
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadgroup

# The fast tier: pure functions and contracts (tests/conftest.py's FAST_MODULES), under a
# minute; `make test` runs everything.
test-fast: venv
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadgroup -m "fast and not slow"

lint: venv
	$(BIN)/ruff check .
	$(BIN)/mypy

bench: venv
	$(BIN)/prs3 bench

robot: venv
	$(BIN)/prs3 robot

clean:
	rm -rf $(VENV) .pytest_cache build *.egg-info
