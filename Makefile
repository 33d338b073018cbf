# Every target sets up .venv itself when it is missing, so each is the only command a new user needs.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo test lint bench clean venv

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e ".[dev,bench,gcs-test,fast]"
	$(PY) -m pip install -q --no-deps "MAVProxy==1.8.75"
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(PY) -m flightctl.demo

test: $(STAMP)
	$(PY) -m pytest tests

lint: $(STAMP)
	$(VENV)/bin/ruff check flightctl sitl protocols tests bench
	$(VENV)/bin/mypy flightctl sitl protocols
	$(VENV)/bin/lint-imports

bench: $(STAMP)
	$(PY) -m flightctl.cli bench

clean:
	rm -rf $(VENV) out .pytest_cache .mypy_cache .ruff_cache
