# Two commands on a fresh machine: `make demo` and `make test`. Each creates .venv when missing.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   ?= .venv
PY      = $(VENV)/bin/python
STAMP   = $(VENV)/.installed-stamp
export OPENBLAS_NUM_THREADS ?= 1

.PHONY: demo test bench lint clean

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	@touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/havealook demo

# pytest-xdist: one worker per core, a test module's tests on one worker (its module fixtures built
# once); on the 2-core machines the suite took 0.63x the time of one process. PYTEST_WORKERS=0: one
# process (no workers), e.g. to debug a test.
PYTEST_WORKERS ?= auto
test: $(STAMP)
	$(PY) -m pytest -q -n $(PYTEST_WORKERS) --dist loadscope

bench: $(STAMP)
	$(PY) -m simulations.bench

# ruff over the whole tree, mypy over the packages configured in pyproject.toml ([tool.mypy] files)
lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy

clean:
	rm -rf $(VENV) build *.egg-info out
