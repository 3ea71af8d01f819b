# The two commands of the README: `make demo` and `make test`. Both build their own virtual
# environment (.venv) with everything they need, from Python 3.11, pip, cargo and gcc alone.

PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
SOURCES := $(shell find crates python -name '*.rs' -o -name '*.py' -o -name 'Cargo.toml') pyproject.toml Cargo.toml

.PHONY: demo test build-tests test-rust test-python bench clean

$(STAMP): $(SOURCES)
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[test]"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/threeview demo --overwrite

# The virtual environment and the Rust tests build side by side (pip's downloads beside cargo's
# compiling), then the tests run one suite after the other so that their reports stay whole.
test:
	$(MAKE) -j2 $(STAMP) build-tests
	$(MAKE) test-rust test-python

build-tests:
	cargo test --profile test-opt -p threeview --no-run

test-rust:
	cargo test --profile test-opt -p threeview

# One pytest process per core; a file's tests stay in one process, so that its module-scoped
# fixtures (a reconstruction, an sfm run) are computed once.
test-python: $(STAMP)
	$(BIN)/python -m pytest -q -n auto --dist loadfile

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
