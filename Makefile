# Two commands set everything up on a fresh clone: `make demo` and `make test`.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.requirements-installed

.PHONY: demo test fuzz bench bench-adaptive info clean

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

# random valid and invalid scenes run for a few frames each, over every field layout: make fuzz N=1000
N ?= 200
fuzz: $(STAMP)
	$(PY) tests/fuzz_runs.py --count $(N)

bench: $(STAMP)
	$(PY) bench/run.py

bench-adaptive: $(STAMP)
	$(PY) bench/adaptive.py

info: $(STAMP)
	$(PY) main.py scenes/cantilever.py --info

clean:
	rm -rf out .cache
