# Two commands set everything up on a fresh machine: `make demo` (the main job) and `make test`.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp

.PHONY: demo test lint perf clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	# the CPU build of torch lies on this machine's disk; a plain "torch" pulls CUDA (GBs)
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e ".[dev,plot,rl]"
	touch $(STAMP)

demo: $(STAMP)  ## the main job: step responses and the gain matrix
	$(BIN)/python examples/step_responses.py

test: $(STAMP)  ## the default test suite (slow validation is opt-in: -m slow)
	$(BIN)/python -m pytest -n 2

lint: $(STAMP)
	$(BIN)/ruff check . && $(BIN)/ruff format --check .

perf: $(STAMP)
	$(BIN)/columna-bench perf

clean:
	rm -rf $(VENV) out .pytest_cache .ruff_cache .hypothesis
