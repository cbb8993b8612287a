# Everything a fresh machine with Python 3.11+ needs: `make demo`, `make test`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test lint bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

# The main job: the paper's Section 4.3 on the arm imitation game (table, results, plot in out/experiment).
demo: $(STAMP)
	$(BIN)/rdsl compile games/arm_imitation.rdl -o out/arm_imitation
	$(BIN)/rdsl experiment games/arm_imitation.rdl --out out/experiment

# The lint first (`make lint`: a ruff or mypy finding fails it), then the test suite on every core, a test
# file per worker (module fixtures stay shared); pytest exits non-zero when a test fails or none is collected.
test: lint
	$(BIN)/python -m pytest -n auto --dist loadfile

# ruff and mypy with pyproject.toml's configuration: rdsl/ at full strength, tests/ benchmarks/ examples/ lighter.
lint: $(STAMP)
	$(BIN)/ruff check rdsl tests benchmarks examples
	$(BIN)/mypy rdsl

bench: $(STAMP)
	$(BIN)/python -m pip install --quiet -e '.[bench]'  # the peers of bench_backends.py
	$(BIN)/python benchmarks/bench_compile.py
	$(BIN)/python benchmarks/bench_beliefs.py
	$(BIN)/python benchmarks/bench_train.py
	$(BIN)/python benchmarks/bench_backends.py
	$(BIN)/python benchmarks/bench_hierarchy.py
	$(BIN)/python benchmarks/bench_serve.py

clean:
	rm -rf $(VENV) out .pytest_cache .mypy_cache .ruff_cache
