# The two set-up-free commands of the README: `make demo` and `make test`.
# Each creates (or reuses) the local virtual environment .venv by itself.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test bench venv clean

venv: $(STAMP)

# The checkout is installed editable on purpose (tests and `make demo` run from it); the one
# notice setuptools prints for every editable install of mapped folders is filtered, nothing else.
$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	PYTHONWARNINGS='ignore:Editable installation' $(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/palpate simulate --out out/simulate

# ruff, the parallel stage, then the wall-clock (`realtime`) tests one at a time: every stage
# runs and reports even when one before it failed, then one summary (tools/run_tests.sh).
test: $(STAMP)
	@bash tools/run_tests.sh $(PY) $(VENV)/bin/ruff

bench: $(STAMP)
	$(PY) -m bench --out bench/results.json

clean:
	rm -rf $(VENV) out
