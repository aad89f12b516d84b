# Two commands set everything up on a fresh machine: `make demo` (the main job) and `make test`.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp
LADDER := C0,C1_x1,C1_agent_backend,C2,C3,C2_v2,C3_v2,RL,RL+gate,RL_unconstrained
LLAMA_CMAKE_ARGS := -DGGML_NATIVE=OFF -DGGML_AVX512=OFF -DGGML_AMX_INT8=OFF -DGGML_AMX_TILE=OFF

.PHONY: demo plant-demo test test-integration test-slow test-all lint docs perf clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	# the CPU build of torch lies on this machine's disk; a plain "torch" pulls CUDA (GBs)
	$(BIN)/pip install --quiet torch==2.13.0
	# llama.cpp's server for the embedded model, built portably (the native build dies with
	# a general protection fault on this CPU); ~6-15 min on 2 cores, once per venv
	CMAKE_ARGS="$(LLAMA_CMAKE_ARGS)" $(BIN)/pip install --quiet "llama-cpp-python[server]==0.3.36"
	$(BIN)/pip install --quiet -e ".[dev,plot,rl,llm,qp,sweep,offline]"
	touch $(STAMP)

# The main job: the nominal ladder C0, C1, C1 over the agents' backend, C2 and C3 (the
# paper's v1 prompt and the disambiguated v2) on the embedded SmolLM2 model, then the report;
# then what the gate is for, without any LLM: the follower archetype at the attractor OP.
demo: $(STAMP)
	$(BIN)/columna-bench run nominal --configs $(LADDER) --out results/nominal
	$(BIN)/columna-bench report results/nominal
	$(BIN)/columna-bench run custom:1.2/0.55:disturbance_rejection --configs A_follower,A_follower+gate --out results/attractor
	$(BIN)/columna-bench report results/attractor

plant-demo: $(STAMP)  ## the gain matrix and three open-loop step responses
	$(BIN)/python examples/step_responses.py

# the test tiers (tests/README.md): default (the library, small sweeps on the local pool);
# integration (the real external processes: llama.cpp servers, a Ray cluster, CLI
# subprocesses, killed or timed-out pools, RL training); slow (published numbers at length)
PYTEST := $(BIN)/python -m pytest -n 2 --dist loadgroup

test: $(STAMP)  ## the default tier (<= 3 min on 2 cores)
	$(PYTEST) -m "not integration and not slow"

test-integration: $(STAMP)  ## real processes: llama.cpp servers, Ray, CLI subprocesses, pools
	$(PYTEST) -m "integration"

test-slow: $(STAMP)  ## long checks against published numbers
	$(PYTEST) -m "slow and not integration"

test-all: $(STAMP)  ## every tier in one run (<= 10 min on 2 cores)
	$(PYTEST) -m ""

lint: $(STAMP)
	$(BIN)/ruff check . && $(BIN)/ruff format --check .

# the documentation site: warnings as errors (a broken cross-reference, a public name without
# a docstring), the tutorial executed (docs/tutorial.md) -> docs/_build/html/index.html
docs: $(STAMP)
	rm -rf docs/_build/html docs/_docstrings
	$(BIN)/python -m sphinx -b html -W --keep-going -q docs docs/_build/html

perf: $(STAMP)
	$(BIN)/columna-bench perf

clean:
	rm -rf $(VENV) out .pytest_cache .ruff_cache .hypothesis docs/_build docs/_docstrings docs/jupyter_execute dist
