# Two entry points: `make demo` (set up + main job on bundled data) and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
FASTTOK := $(BIN)/fasttok

.PHONY: demo test venv dev clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

venv: $(BIN)/python
	$(BIN)/python -m pip install -q -e .

dev: $(BIN)/python
	$(BIN)/python -m pip install -q -e '.[dev]'

demo: venv
	bash scripts/demo.sh $(FASTTOK)

test: dev
	$(BIN)/python -m pytest -q

clean:
	rm -rf $(VENV) out
