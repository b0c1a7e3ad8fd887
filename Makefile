# The two README commands. Each builds .venv from nothing when it is missing.
# torch is pinned to 2.13.0 (the CPU build on this machine's disk) and installed before anything
# that depends on it; any other torch request pulls a multi-GB CUDA build.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
TORCH := torch==2.13.0
OUT ?= results/demo

.PHONY: demo test lint clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip

$(VENV)/.installed: pyproject.toml | $(BIN)/python
	$(BIN)/pip install --quiet $(TORCH)
	$(BIN)/pip install --quiet -e ".[rl,dev]"
	touch $@

# One BLAS thread per process: the small dense problems of the solver and the tests run
# slower, not faster, with OpenBLAS threads on a 2-core machine.
demo: $(VENV)/.installed
	OPENBLAS_NUM_THREADS=1 $(BIN)/predyn demo --out $(OUT)

test: $(VENV)/.installed
	OPENBLAS_NUM_THREADS=1 $(BIN)/python -m pytest -q

lint: $(VENV)/.installed
	$(BIN)/ruff check predyn envs optim rl tests benchmarks
	$(BIN)/mypy predyn envs optim rl

clean:
	rm -rf $(VENV) results
