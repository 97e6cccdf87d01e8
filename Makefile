# Two entry points, each self-contained on a fresh machine:
#   make demo   build the venv and run the main job on the built-in simulated vehicle
#   make test   build the venv and run lint + the whole test suite
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[test]'
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/morphogear demo

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q

.PHONY: venv demo test
