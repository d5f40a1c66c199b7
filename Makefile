# hricell: `make demo` runs the demo cell, `make test` the test suite.
# Both set up everything first (system packages, .venv, Python packages).

VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.hricell-installed
DEMO_DURATION ?= 60

.PHONY: setup demo test lint typecheck unit bench soak clean

$(STAMP): pyproject.toml constraints.txt scripts/setup.sh scripts/apt-packages.txt
	bash scripts/setup.sh
	touch $(STAMP)

setup: $(STAMP)

demo: setup
	$(BIN)/hricell demo --config configs/demo.toml --duration $(DEMO_DURATION) --out out/demo

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

typecheck: setup
	$(BIN)/mypy

# Two passes: the tests that need no machine to themselves on TEST_WORKERS processes
# (a file's tests on one worker, so a module's fixture is made once), then, one at a
# time, those that judge a whole cell's story or timing (marker `alone`).
TEST_WORKERS ?= 2
unit: setup
	$(BIN)/pytest -m "not soak and not alone" -n $(TEST_WORKERS) --dist loadfile --durations=25
	$(BIN)/pytest -m "alone and not soak" --durations=10

test: lint typecheck unit

bench: setup
	$(BIN)/hricell bench all --json out/bench.json

soak: setup
	# Long runs: the 30-minute demo loop with random kills, partitions, the full fuzz.
	$(BIN)/pytest -m soak -s $(SOAK_ARGS)

clean:
	rm -rf out recordings .pytest_cache .mypy_cache .ruff_cache
