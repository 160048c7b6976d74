# Two entry points for a fresh machine: `make demo` (the main job on synthetic videos) and
# `make test`. Both create .venv and install the project into it first.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin

.PHONY: install demo test test-all bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip

# trackeval 1.3.0 declares opencv-python, which would replace opencv-contrib's cv2 (and
# cv2.optflow): install it without dependencies; the ones it imports are in the `test` extra.
$(VENV)/.installed: pyproject.toml | $(BIN)/python
	$(BIN)/pip install -e '.[test]'
	$(BIN)/pip install --no-deps trackeval==1.3.0
	$(BIN)/python -c "import cv2; cv2.optflow"
	touch $@

install: $(VENV)/.installed

demo: install
	$(BIN)/vis-annotate demo

test: install
	$(BIN)/python -m pytest -q

test-all: install
	$(BIN)/python -m pytest -q -m ''

bench: install
	$(BIN)/python bench/annotate.py
	$(BIN)/python bench/warp.py

clean:
	rm -rf $(VENV) demo build *.egg-info
