# Two entry points: `make demo` (set up + main job on bundled data) and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
FASTTOK := $(BIN)/fasttok

.PHONY: demo test venv dev sysdeps clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

venv: $(BIN)/python sysdeps
	$(BIN)/python -m pip install -q -e .

dev: $(BIN)/python sysdeps
	$(BIN)/python -m pip install -q -e '.[dev]'

# `fasttok eval --video` renders through OSMesa on a CPU machine (Debian's libosmesa6; a GPU uses EGL).
# Installed when missing, only as root with apt-get; otherwise a note. Nothing else needs it: `make test`
# passes without it (the video test then checks the one-line error instead of an MP4).
sysdeps:
	@if ldconfig -p 2>/dev/null | grep -q libOSMesa; then :; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	  echo "installing libosmesa6 (offscreen rendering for fasttok eval --video)"; \
	  (apt-get install -y -q libosmesa6 >/dev/null 2>&1 || \
	   (apt-get update -q >/dev/null 2>&1 && apt-get install -y -q libosmesa6 >/dev/null 2>&1)) || \
	  echo "note: could not install libosmesa6; fasttok eval --video on a CPU machine needs it"; \
	else echo "note: libosmesa6 is missing; fasttok eval --video on a CPU machine needs it (sudo apt-get install libosmesa6)"; fi

demo: venv
	bash scripts/demo.sh $(FASTTOK)

# Lint and type check first (configured in pyproject.toml), then the suite.
test: dev
	$(BIN)/python -m ruff check fasttok cli/fasttok_cli tests benchmarks notebooks
	$(BIN)/python -m mypy
	$(BIN)/python -m pytest -q

clean:
	rm -rf $(VENV) out .mypy_cache .ruff_cache
