# Both targets bootstrap the same .venv idempotently: the stamp is rebuilt only
# when pyproject.toml changes, and touched only once everything is installed. A .venv
# whose pip does not run (a venv created without pip, an interrupted creation, a removed
# base Python) is made again from scratch; a failed pip install is retried by the next
# `make`, and says how to start over.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
RETRY  := echo "make: installing into $(VENV) failed (see above); fix the cause (network,\
 PIP_INDEX_URL, ...) and run make again, or run \`make clean\` to start from scratch" >&2

.PHONY: demo test bench clean
.DELETE_ON_ERROR:

$(STAMP): pyproject.toml
	@$(BIN)/python -m pip --version >/dev/null 2>&1 || { \
	  echo "make: creating $(VENV)"; rm -rf $(VENV) && $(PYTHON) -m venv $(VENV) \
	  || { rm -rf $(VENV); echo "make: $(PYTHON) -m venv failed (on Debian and Ubuntu:\
 apt-get install python3-venv)" >&2; exit 1; }; }
	@echo "make: installing feswarm (editable) and its test dependencies into $(VENV)"
	@$(BIN)/python -m pip install --quiet --upgrade pip \
	  && $(BIN)/python -m pip install --quiet -e '.[test]' || { $(RETRY); exit 1; }
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/feswarm run formation

test: $(STAMP)
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python bench/bench_formation.py
	$(BIN)/python bench/bench_mpc.py
	$(BIN)/python bench/bench_mpc_solvers.py
	$(BIN)/python bench/bench_coverage_core.py
	$(BIN)/python bench/bench_coverage_traffic.py
	$(BIN)/python bench/bench_plant.py
	$(BIN)/python bench/bench_scale.py
	$(BIN)/python bench/bench_record.py
	$(BIN)/python bench/bench_latency.py
	$(BIN)/python bench/bench_formation_latency.py
	$(BIN)/python bench/bench_radio.py

clean:
	rm -rf $(VENV) results .pytest_cache
