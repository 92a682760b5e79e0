# The few targets people type. Each creates or reuses .venv by itself.
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
PYTEST_ARGS ?=

.PHONY: install test bench lint demo clean

$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test,bench]'
	touch $(STAMP)

install: $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -q $(PYTEST_ARGS)

bench: $(STAMP)
	mkdir -p bench/results
	$(PY) bench/codec.py --json bench/results/codec.json
	$(PY) bench/shaper.py --json bench/results/shaper.json
	$(PY) bench/source.py --json bench/results/source.json
	$(PY) bench/registration.py --json bench/results/registration.json
	$(PY) bench/agent.py --json bench/results/agent.json

lint: $(STAMP)
	$(VENV)/bin/ruff check uwmap tests bench
	$(VENV)/bin/ruff format --check uwmap tests bench

# The default mission, every process, Algorithm 1; prints where the report is.
demo: $(STAMP)
	$(VENV)/bin/uwmap run --strategy multi

clean:
	rm -rf $(VENV) .pytest_cache build *.egg-info
