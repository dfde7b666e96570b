# Two commands do all set-up: `make run` (the main job) and `make test` (the test suite).
# Both create and fill the virtual environment in .venv when it is missing.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.nnmpc-installed
ARGS ?=
PYTEST_ARGS ?=
RUN ?=

.PHONY: run test test-all lint bench view wheel user-paths clean-venv

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --upgrade pip
	$(BIN)/python -m pip install -e '.[dev]'
	touch $(STAMP)

run: $(STAMP)  ## the default experiment; recording and metrics in outputs/DATE/TIME/
	$(BIN)/nnmpc-run $(ARGS)

test: $(STAMP)  ## the default test suite (slow tests deselected)
	$(BIN)/python -m pytest -q $(PYTEST_ARGS)

test-all: $(STAMP)  ## every test, the slow ones too
	$(BIN)/python -m pytest -q -m "" $(PYTEST_ARGS)

view: $(STAMP)  ## open a run in a browser: make view RUN=outputs/DATE/TIME (Rerun's web viewer, 127.0.0.1)
	@test -n "$(RUN)" || { echo "usage: make view RUN=outputs/DATE/TIME (a run directory or an .rrd file)"; exit 2; }
	$(BIN)/python -m nnmpc.viz.web $(RUN)

lint: $(STAMP)
	$(BIN)/ruff check nnmpc train tests benchmarks
	$(BIN)/mypy

bench: $(STAMP)  ## every benchmark; tables printed, JSON in benchmarks/results/
	for b in benchmarks/*.py; do $(BIN)/python $$b || exit 1; done

wheel: $(STAMP)  ## dist/nnmpc-*.whl, conf/ inside it as nnmpc/conf (a non-editable `pip install .` gets the same)
	$(BIN)/python -m pip wheel --no-deps --no-build-isolation -w dist .

user-paths: $(STAMP)  ## issue 10's hostile inputs and user paths, one subprocess each: exit codes and messages
	$(BIN)/python benchmarks/user_paths.py

clean-venv:
	rm -rf $(VENV)
