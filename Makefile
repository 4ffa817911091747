# Two commands for a newcomer: `make demo` and `make test`. Both create .venv if missing.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp

.PHONY: demo test lint bench fuzz clean

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	@echo "installing myosolid and its dependencies into $(VENV) ..."
	@$(PY) -m pip install --quiet --upgrade pip
	@$(PY) -m pip install --quiet -e '.[dev]'
	@touch $(STAMP)

demo: $(STAMP)
	@$(VENV)/bin/myosolid demo
	@$(VENV)/bin/myosolid catalogue build

test: $(STAMP)
	@$(PY) -m pytest -q -rs -n 2 --dist loadfile tests reference_impl/myosolid

lint: $(STAMP)
	@$(PY) -m ruff check reference_impl tests benchmarks spec
	@$(PY) -m mypy

bench: $(STAMP)
	@$(PY) benchmarks/run_all.py

fuzz: $(STAMP)
	@$(PY) benchmarks/fuzz_documents.py 10000 0

clean:
	rm -rf $(VENV) build .pytest_cache .hypothesis
