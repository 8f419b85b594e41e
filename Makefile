# Both targets bootstrap the same .venv idempotently: the stamp is rebuilt only
# when pyproject.toml changes.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/feswarm run formation

test: $(STAMP)
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python bench/bench_formation.py
	$(BIN)/python bench/bench_mpc.py
	$(BIN)/python bench/bench_coverage_core.py
	$(BIN)/python bench/bench_coverage_traffic.py

clean:
	rm -rf $(VENV) results .pytest_cache
