# All set-up lives here: a virtual environment inside the repo, installed from the project's files.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: venv test demo demo-small clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[train,test]'
	touch $(STAMP)

venv: $(STAMP)

test: $(STAMP)
	OMP_NUM_THREADS=2 $(BIN)/python -m pytest -q

demo: $(STAMP)
	$(BIN)/tracenet demo --out runs/demo

demo-small: $(STAMP)
	$(BIN)/tracenet demo --small --out runs/demo-small

clean:
	rm -rf runs build *.egg-info
