# dpp: make setup | demo | test | bench
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# numba keeps its compiled kernels beside the sources (__pycache__/*.nbi, *.nbc), the same
# cache for make targets and for .venv/bin/dpp; setup warms it (dpp warmup)

.PHONY: setup demo test bench clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev,ray]'
	$(BIN)/python -m dpp.warm
	touch $(STAMP)

demo: setup
	$(BIN)/python -m dpp.demo --out demo-out

test: setup
	$(BIN)/python -m pytest -q -n 2 tests

bench: setup
	@for b in benchmarks/bench_*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) .cache demo-out
	find pipeline ingest reports dpp -name '*.nb[ic]' -delete
