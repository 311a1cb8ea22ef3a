# Two entry points for a newcomer:  `make run`  and  `make test`.
# Both create .venv and install everything they need themselves.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
OUT     := out
# The nodes' hot modules compiled with mypyc (rda_base/compiled.py): rebuilt whenever a source
# of the node packages changes; a build that does not match its sources is never used.
COMPILED := build/mypyc/manifest.json
NODE_SRC := $(wildcard rda_base/*.py dbc/*.py busnode/*.py timing/*.py vehicle_model/*.py \
                       gateway/*.py vehicle_sim/*.py) tools/compile.py

.PHONY: setup compiled run test unit lint hil bench clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[design,dev]'
	touch $(STAMP)

setup: $(STAMP) $(COMPILED)

# mypyc needs a C compiler and Python's headers: installed with apt-get when missing. A build
# that fails is not fatal here (the '-'): the sources run instead. `make unit` sets
# RDA_COMPILED=1, so there tests/test_compiled.py fails without a current build.
$(COMPILED): $(STAMP) $(NODE_SRC)
	-@command -v gcc >/dev/null 2>&1 || { apt-get update -qq && apt-get install -y -qq gcc; }
	-@$(BIN)/python -c 'import pathlib, sys, sysconfig; \
	    sys.exit(not pathlib.Path(sysconfig.get_path("include"), "Python.h").exists())' \
	    || { apt-get update -qq && apt-get install -y -qq python3-dev; }
	-$(BIN)/python -m tools.compile

compiled: $(COMPILED)

## The main job: two CAN nodes on one bus, Fig. 10 scenario, candump log + plot + summary.
run: $(STAMP) $(COMPILED)
	mkdir -p $(OUT)
	$(BIN)/rda run --scenario fig10 --method proposed --log $(OUT)/fig10.log \
	    --summary-json $(OUT)/fig10-summary.json --plot $(OUT)/fig10-bus.png

## Everything CI checks: lint, types, unit + integration tests, then the HIL tier on vcan0.
test: $(STAMP) lint unit hil

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy
	$(BIN)/lint-imports

# RDA_COMPILED=1: the suite runs the compiled modules, and says so if it cannot
unit: $(STAMP) $(COMPILED)
	RDA_COMPILED=1 $(BIN)/pytest -q -m "not hil"

hil: $(STAMP) $(COMPILED)
	RDA_COMPILED=1 $(BIN)/python -m tools.hil --out $(OUT)/hil

bench: $(STAMP) $(COMPILED)
	$(BIN)/rda bench

clean:
	rm -rf $(VENV) $(OUT) build
