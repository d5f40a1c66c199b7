# hricell: `make demo` runs the demo cell, `make test` the test suite.
# Both set up everything first (system packages, .venv, Python packages).

# Python caches the bytecode of the project's modules (and pytest its rewritten test
# modules) in __pycache__, even where the environment asks it not to: the test suite
# and the demo start hundreds of processes that would each compile the same sources
# again (about 0.3 s of CPU a service process; pytest's collection 12 -> 4.5 s).
unexport PYTHONDONTWRITEBYTECODE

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

# ruff; the import layers (pyproject's [tool.importlinter], docs/architecture.md); the
# declared dependencies against what the packages import ([tool.deptry]).
lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/lint-imports
	$(BIN)/deptry .

typecheck: setup
	$(BIN)/mypy

# The tests' numba caches, kept in .venv between runs (never the checkout's own):
# WARM_CACHE holds only what `hricell warm-up` compiles, so tests/tools/test_demo.py starts
# its cell on exactly what the warm-up leaves on a fresh machine, without compiling
# it all a second time; the tests themselves compile into TEST_CACHE, seeded from it.
WARM_CACHE := $(CURDIR)/$(VENV)/numba-warm-up
TEST_CACHE := $(CURDIR)/$(VENV)/numba-tests

# Two passes: the tests that need no machine to themselves on TEST_WORKERS processes
# (a file's tests on one worker, so a module's fixture is made once), then, one at a
# time, those that judge a whole cell's story or timing (marker `alone`).
TEST_WORKERS ?= 2
unit: setup
	NUMBA_CACHE_DIR=$(WARM_CACHE) $(BIN)/hricell warm-up --config configs/demo.toml
	mkdir -p $(TEST_CACHE) && cp -a -u $(WARM_CACHE)/. $(TEST_CACHE)/
	NUMBA_CACHE_DIR=$(TEST_CACHE) HRICELL_TEST_WARM_CACHE=$(WARM_CACHE) \
	  $(BIN)/pytest -m "not soak and not alone" -n $(TEST_WORKERS) --dist loadfile --durations=25
	NUMBA_CACHE_DIR=$(TEST_CACHE) HRICELL_TEST_WARM_CACHE=$(WARM_CACHE) \
	  $(BIN)/pytest -m "alone and not soak" --durations=10

test: lint typecheck unit

bench: setup
	$(BIN)/hricell warm-up --config configs/demo.toml
	$(BIN)/hricell bench all --json out/bench.json

soak: setup
	# Long runs: the 30-minute demo loop with random kills, partitions, the full fuzz.
	$(BIN)/pytest -m soak -s $(SOAK_ARGS)

clean:
	rm -rf out recordings .pytest_cache .mypy_cache .ruff_cache
