# The two commands of the README. Both create the virtual environment on first use.
PYTHON ?= python3
VENV   ?= .venv
PY      = $(VENV)/bin/python
STAMP   = $(VENV)/.installed
OUT    ?= out/demo

.PHONY: demo test bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/hexapod analyze --pose 0 0 0.40 0 0 0
	$(VENV)/bin/hexapod workspace --out $(OUT)
	$(VENV)/bin/hexapod hil figure8 --out $(OUT)/hil

test: $(STAMP)
	$(PY) -m pytest -q

bench: $(STAMP)
	$(PY) -m benchmarks.bench_model
	$(PY) -m benchmarks.bench_sweep
	$(PY) -m benchmarks.bench_planner

clean:
	rm -rf $(VENV) out .pytest_cache
