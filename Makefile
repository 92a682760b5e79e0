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

lint: $(STAMP)
	$(VENV)/bin/ruff check uwmap tests bench
	$(VENV)/bin/ruff format --check uwmap tests bench

demo: $(STAMP)
	@echo "make demo arrives with the launch issue (uwmap run): it is not built yet." >&2
	@exit 1

clean:
	rm -rf $(VENV) .pytest_cache build *.egg-info
