# Two commands on a fresh machine:  `make demo`  and  `make test`.
# Both create .venv on first use and install the project into it (editable).
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test typecheck clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev,train,plot,device,sweep,hil]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/pluto demo

test: $(STAMP)
	$(BIN)/ruff check .
	$(MAKE) --no-print-directory typecheck
	$(BIN)/pytest

typecheck: $(STAMP)
	$(BIN)/python tools/typecheck_tree.py
	$(BIN)/mypy build/typecheck/pluto

clean:
	rm -rf $(VENV) build *.egg-info
