# Two commands set everything up on a fresh clone: `make demo` and `make test`.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.requirements-installed
# Taichi's offline kernel cache keeps 100 MB by default and then drops the least recently used
# quarter; the suite, the fuzzer and the benchmark together use more. Every ti.init of these
# targets, subprocesses included, reads this (not part of the kernels' cache keys).
export TI_OFFLINE_CACHE_MAX_SIZE_OF_FILES ?= 1073741824

.PHONY: demo test test-fast fuzz bench info clean

$(STAMP): requirements.txt pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --disable-pip-version-check -r requirements.txt
	# the project itself, editable: scene files run from any folder (pyproject.toml says why)
	$(PY) -m pip install -q --disable-pip-version-check --no-deps -e .
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(PY) main.py scenes/cantilever.py --headless

test: $(STAMP)
	$(PY) -m pytest -q tests

# the fast tier for an edit-run loop: hierarchy, precompute, scene validation, a short run per element order
test-fast: $(STAMP)
	$(PY) -m pytest -q -m fast tests

# random valid and invalid scenes run for a few frames each: make fuzz N=1000
N ?= 200
fuzz: $(STAMP)
	$(PY) tests/fuzz_runs.py --count $(N)

# cost at equal accuracy against converged references, both orders, adaptive and uniform (docs/performance.md)
bench: $(STAMP)
	$(PY) bench/run.py

info: $(STAMP)
	$(PY) main.py scenes/cantilever.py --info

clean:
	rm -rf out .cache
