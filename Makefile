# Every target sets up .venv first, so a fresh clone needs only Python 3.11 and make.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# .venv holds exactly the versions in requirements.lock, the ones `make test` last passed
# with (runtime and the test, view and cluster extras; requirements-bench.lock adds the bench
# extra on top of them), so a fresh clone tests what was tested. uv installs them: pinned
# here, bootstrapped by pip, and it reads PyPI only.
UV_VERSION := 0.13.15
UV := $(BIN)/uv
UV_STAMP := $(VENV)/.uv-$(UV_VERSION)
LOCK := requirements.lock
BENCH_LOCK := requirements-bench.lock
BENCH_STAMP := $(VENV)/.installed-bench
# the lock is for the Python of the quick start; its markers cover other platforms too
LOCK_FLAGS := --universal --python-version 3.11 --custom-compile-command "make lock"
# `make lock` re-resolves after a change to pyproject.toml, keeping every pin that still
# fits; `make lock UPGRADE=1` moves everything to the newest versions the ranges allow
ifdef UPGRADE
LOCK_FLAGS += --upgrade
endif

.PHONY: demo test test-fast lint bench pictures lock clean

$(UV_STAMP):
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet "uv==$(UV_VERSION)"
	touch $(UV_STAMP)

# pickplace itself is built with the locked setuptools (no build isolation, which would
# fetch the newest one)
$(STAMP): $(LOCK) pyproject.toml $(UV_STAMP)
	$(UV) pip sync --quiet --python $(BIN)/python $(LOCK)
	$(UV) pip install --quiet --python $(BIN)/python --no-deps --no-build-isolation -e .
	touch $(STAMP)

$(BENCH_STAMP): $(BENCH_LOCK) $(STAMP)
	$(UV) pip install --quiet --python $(BIN)/python -r $(BENCH_LOCK)
	touch $(BENCH_STAMP)

# the build backend is locked too (the first input: build-system.requires), and the bench
# lock is resolved within the main one, so both install the same versions of what they share
BUILD_REQUIRES := import tomllib; \
	print(*tomllib.load(open('pyproject.toml', 'rb'))['build-system']['requires'], sep='\n')
lock: $(UV_STAMP)
	$(BIN)/python -c "$(BUILD_REQUIRES)" | $(UV) pip compile $(LOCK_FLAGS) --quiet \
	- pyproject.toml --extra test --extra view --extra cluster -o $(LOCK)
	$(UV) pip compile $(LOCK_FLAGS) --quiet pyproject.toml --extra test --extra view \
	--extra cluster --extra bench -c $(LOCK) -o $(BENCH_LOCK)

demo: $(STAMP)
	$(BIN)/pickplace demo --pattern row --out out

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks examples tools
	$(BIN)/ruff format --check src tests benchmarks examples tools
	$(BIN)/mypy
	$(BIN)/lint-imports

# one worker per core, each taking whole modules (their shared fixtures are then built once)
PARALLEL := -n auto --dist loadscope

test: lint
	$(BIN)/python -m pytest $(PARALLEL)

# the inner loop: no Zenoh sessions or networked processes, nothing slow
test-fast: $(STAMP)
	$(BIN)/python -m pytest $(PARALLEL) -m "not zenoh and not slow"

# each benchmark prints PASS or FAIL; the leading - runs the rest after a FAIL
bench: $(BENCH_STAMP)
	-$(BIN)/python benchmarks/bench_simulation.py
	-$(BIN)/python benchmarks/bench_actions.py
	-$(BIN)/python benchmarks/bench_codec.py
	-$(BIN)/python benchmarks/bench_demo.py
	-$(BIN)/python benchmarks/bench_recording.py
	-$(BIN)/python benchmarks/bench_view.py
	-$(BIN)/python benchmarks/bench_sweep.py
	-$(BIN)/python benchmarks/bench_divergence_check.py

# the README's animation and live-view screenshot, made by the project's own commands
# (needs Debian's chromium for the screenshot)
pictures: $(STAMP)
	$(BIN)/python tools/readme_pictures.py

clean:
	rm -rf $(VENV) out build src/*.egg-info
