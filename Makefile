# Every target sets up .venv first, so a fresh clone needs only Python 3.11 and make.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-fast lint bench pictures clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[test]"
	touch $(STAMP)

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
bench: $(STAMP)
	$(BIN)/python -m pip install --quiet -e ".[test,bench]"
	-$(BIN)/python benchmarks/bench_simulation.py
	-$(BIN)/python benchmarks/bench_actions.py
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
