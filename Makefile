# `make run` and `make test` create .venv from pyproject.toml when it is missing or stale.
PYTHON ?= python3.11
VENV := .venv
STAMP := $(VENV)/.installed
BIN := $(VENV)/bin
SEEDS ?= 3
OUT ?= out
DURATION ?= 60

.PHONY: run test test-deep mutants lint venv clean proto experiments console

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	@touch $(STAMP)

venv: $(STAMP)

run: $(STAMP)
	$(BIN)/activeteleop report --out $(OUT)/sim --duration $(DURATION)

experiments: $(STAMP)
	$(BIN)/activeteleop experiment all --seeds $(SEEDS) --out $(OUT)/experiments

# Debian's Chromium for the console's browser tests (tests/test_console_browser.py), installed
# when missing; playwright drives it and never downloads a browser of its own.
CHROMIUM := /usr/bin/chromium
$(CHROMIUM):
	@echo "installing Debian's chromium for the console's browser tests"
	DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium || \
	  (apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium)

# A person flies it: the simulated vehicle with the operator console (open the URL it prints).
console: $(STAMP)
	$(BIN)/activeteleop up sim-console

test: $(STAMP) $(CHROMIUM)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q

# The property tests only, searched harder: Hypothesis profile deep (20x the examples, a new
# random seed each run, no database); RUNS=20 PROFILE=fresh repeats the fresh-clone check.
PROFILE ?= deep
RUNS ?= 1
test-deep: $(STAMP)
	@for run in $$(seq $(RUNS)); do \
	  echo "property tests, profile $(PROFILE), run $$run of $(RUNS)"; \
	  $(BIN)/python -m pytest -q -m hypothesis --hypothesis-profile=$(PROFILE) \
	    -p no:cacheprovider || exit 1; \
	done

# Mutation testing of the core modules against their fast unit tests (pyproject's
# [tool.mutmut]); incremental: only functions changed since the last run are tried again.
# Prints the table of docs/testing.md; fails on a survivor tests/mutation_survivors.toml does
# not explain. Slow (about 1.5 hours on two cores from scratch); not part of `make test`.
# Twelve workers on two cores: the launcher's tests spend most of their time waiting on processes.
# mutmut runs in $(MUTATION_DIR), a copy of the repository in the import layout
# (activeteleop.tools.dev.mutation_stage), where mutants are named as the tests import them.
MUTANT_CHILDREN ?= 12
MUTATION_DIR := build/mutation
mutants: $(STAMP)
	$(BIN)/python -m activeteleop.tools.dev.mutation_stage --to $(MUTATION_DIR)
	cd $(MUTATION_DIR) && $(abspath $(BIN))/mutmut run --max-children $(MUTANT_CHILDREN)
	$(BIN)/python -m activeteleop.tools.dev.mutation_report --mutants $(MUTATION_DIR)/mutants \
	  --json $(OUT)/mutants.json

proto: $(STAMP)
	$(BIN)/python -m activeteleop.protocol.regenerate

lint: $(STAMP)
	$(BIN)/ruff check .

clean:
	rm -rf $(VENV) $(OUT) build
