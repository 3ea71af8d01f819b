# The two commands of the README: `make demo` and `make test`. Both build their own virtual
# environment (.venv) with everything they need, from Python 3.11, pip, cargo and gcc alone.

PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
SOURCES := $(shell find crates python -name '*.rs' -o -name '*.py' -o -name 'Cargo.toml') pyproject.toml Cargo.toml

.PHONY: demo test test-rust test-python bench clean

$(STAMP): $(SOURCES)
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[test]"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/threeview demo --overwrite

test: test-rust test-python

test-rust:
	cargo test --profile test-opt -p threeview

test-python: $(STAMP)
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	cargo bench -p threeview --bench points --bench fundamental
	$(BIN)/python bench/bench_decompose.py
	$(BIN)/python bench/bench_points.py
	$(BIN)/python bench/bench_matching.py
	$(BIN)/python bench/compare_fundamental_real.py
	$(BIN)/python bench/bench_stages.py
	$(BIN)/python bench/bench_sift.py
	$(BIN)/python bench/bench_pipeline_vs_pycolmap.py

clean:
	rm -rf $(VENV) target
