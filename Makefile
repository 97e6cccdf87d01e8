# Two entry points, each self-contained on a fresh machine:
#   make demo   build the venv and run the main job on the built-in simulated vehicle
#   make test   build the venv and run lint + the whole test suite
# The venv holds everything the suite needs ([sim,test,mavproxy]) at the versions CI tested
# (constraints.txt; docs/install.md). `make constraints` refreshes those versions.
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
CONSTRAINTS := constraints.txt
EXTRAS := sim,test,mavproxy

$(STAMP): pyproject.toml $(CONSTRAINTS)
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -c $(CONSTRAINTS) -e '.[$(EXTRAS)]'
	$(BIN)/pip check
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/morphogear demo

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q -n 2 --dist loadgroup

# Regenerate every figure the docs point at into docs/results/ (about half an hour).
results: $(STAMP)
	$(BIN)/morphogear results --demo

# The newest releases pyproject.toml allows, resolved in a scratch venv and written to
# constraints.txt. Run `make test` on the result before committing it.
SCRATCH := .venv-constraints
constraints:
	rm -rf $(SCRATCH)
	$(PY) -m venv $(SCRATCH)
	$(SCRATCH)/bin/pip install -q --upgrade pip
	$(SCRATCH)/bin/pip install -q -e '.[$(EXTRAS)]'
	{ echo "# The versions CI tested: make venv / make test install with -c constraints.txt."; \
	  echo "# Written by 'make constraints' with $$($(SCRATCH)/bin/python -V) on $$(uname -m);"; \
	  echo "# refresh it with that, run 'make test', commit both (docs/install.md)."; \
	  $(SCRATCH)/bin/pip freeze --all --exclude-editable | grep -v -i -E '^(pip|morphogear)=='; \
	} > $(CONSTRAINTS).new
	mv $(CONSTRAINTS).new $(CONSTRAINTS)
	rm -rf $(SCRATCH)

.PHONY: venv demo test results constraints
