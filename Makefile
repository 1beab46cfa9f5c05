# Two set-up commands: `make demo` and `make test`. Each creates .venv (and installs the project) when missing.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
PORT ?= 8000
REGISTRY ?= models/registry

.PHONY: demo test test-fast serve bench clean-venv

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --upgrade pip wheel >/dev/null
	$(BIN)/python -m pip install -e ".[dev]"
	@touch $(STAMP)

demo: $(STAMP)
	$(BIN)/python -m bci_brake.demo

test: $(STAMP)
	$(BIN)/ruff check .
	MPLBACKEND=Agg $(BIN)/python -m pytest --durations=25

test-fast: $(STAMP)
	MPLBACKEND=Agg $(BIN)/python -m pytest -m "not slow"

serve: $(STAMP)
	$(BIN)/bci-brake serve --registry $(REGISTRY) --port $(PORT)

bench: $(STAMP)
	$(BIN)/python -m benchmarks

clean-venv:
	rm -rf $(VENV)
