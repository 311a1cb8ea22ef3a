# Two entry points for a newcomer:  `make run`  and  `make test`.
# Both create .venv and install everything they need themselves.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
OUT     := out

.PHONY: setup run test unit lint hil bench clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[design,dev]'
	touch $(STAMP)

setup: $(STAMP)

## The main job: two CAN nodes on one bus, Fig. 10 scenario, candump log + plot + summary.
run: $(STAMP)
	mkdir -p $(OUT)
	$(BIN)/rda run --scenario fig10 --method proposed --log $(OUT)/fig10.log \
	    --summary-json $(OUT)/fig10-summary.json --plot $(OUT)/fig10-bus.png

## Everything CI checks: lint, types, unit + integration tests, then the HIL tier on vcan0.
test: $(STAMP) lint unit hil

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy
	$(BIN)/lint-imports

unit: $(STAMP)
	$(BIN)/pytest -q -m "not hil"

hil: $(STAMP)
	$(BIN)/python -m tools.hil --out $(OUT)/hil

bench: $(STAMP)
	$(BIN)/rda bench

clean:
	rm -rf $(VENV) $(OUT)
