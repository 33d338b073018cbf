# Every target sets up .venv itself when it is missing, so each is the only command a new user needs.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
DOCS_STAMP := $(VENV)/.installed-docs

.PHONY: demo test lint bench docs clean venv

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

$(DOCS_STAMP): $(STAMP) pyproject.toml
	$(PY) -m pip install -q -e ".[docs]"
	touch $(DOCS_STAMP)

# the documentation site into site/ (open site/index.html); strict: a broken link, a missing page or a bad
# anchor fails. The CLI, config and URI references are generated from the code (docs/hooks/reference.py)
docs: $(DOCS_STAMP)
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict --site-dir site

clean:
	rm -rf $(VENV) out site .pytest_cache .mypy_cache .ruff_cache
