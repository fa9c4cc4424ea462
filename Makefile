# Each target installs what it needs into .venv first, so a fresh clone needs only `make`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: install browser bench reproduce test docs docs-serve lint clean

$(BIN)/fdigym: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip
	# CPU build of torch first (on this machine's disk); a bare `torch` pulls a CUDA build.
	$(BIN)/pip install torch==2.13.0
	$(BIN)/pip install -e .
	touch $(BIN)/fdigym

# What the tests need besides (pytest, ruff, Playwright, Ray): not installed by make bench.
$(BIN)/pytest: $(BIN)/fdigym
	$(BIN)/pip install -e ".[test]"
	touch $(BIN)/pytest

install: $(BIN)/pytest

bench: $(BIN)/fdigym
	$(BIN)/fdigym bench

# The documentation site (mkdocs-material, API pages by mkdocstrings), built with --strict:
# a broken link or reference fails the build.
$(BIN)/mkdocs: $(BIN)/fdigym
	$(BIN)/pip install -e ".[docs]"
	touch $(BIN)/mkdocs

docs: $(BIN)/mkdocs
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict

docs-serve: $(BIN)/mkdocs
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs serve

reproduce: $(BIN)/fdigym
	$(BIN)/fdigym reproduce all --out runs/reproduce

# Debian's chromium for the browser test (needs root; without it the browser test skips).
browser:
	@command -v chromium >/dev/null 2>&1 || (apt-get update -qq && apt-get install -y -qq chromium >/dev/null) \
		|| echo "could not install Debian's chromium: the browser test will be skipped"

test: install browser
	$(BIN)/python -m pytest -q

lint: install
	$(BIN)/ruff check .

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
