# deepcad-lit: the README's two set-up commands, and a few more.
PY := .venv/bin/python

.PHONY: help install test test-full train bench clean

help:  ## list the targets
	@grep -E '^[a-z-]+:.*##' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  %-10s %s\n", $$1, $$2}'

install:  ## make .venv and install the project with its dev extras (torch==2.13.0, CPU)
	python3 -m venv .venv
	$(PY) -m pip install --upgrade pip
	$(PY) -m pip install -e '.[dev]'

test:  ## the default test run (CI runs this)
	$(PY) -m pytest -q --durations=15

test-full:  ## every test, the slow ones included
	$(PY) -m pytest -q -m ''

train:  ## the main job on the built-in default data
	$(PY) -m deepcad_lit

bench:  ## the benchmarks, each prints its figures
	for b in benchmarks/*.py; do $(PY) $$b || exit 1; done

clean:
	rm -rf outputs multirun .pytest_cache
