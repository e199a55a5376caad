# Two entry points: `make demo` and `make test`. Both create .venv on first use.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test slow verify bench clean

$(STAMP): pyproject.toml
	test -d $(VENV) || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/dibble demo --out runs/demo

test: $(STAMP)
	$(BIN)/python -m pytest -q

slow: $(STAMP)
	$(BIN)/python -m pytest -q -m slow

verify: $(STAMP)
	$(BIN)/dibble verify --json

bench: $(STAMP)
	$(BIN)/dibble bench --state ../shared/anchors/bed100ms_10000.txt --steps 2000 --json

clean:
	rm -rf $(VENV) runs build *.egg-info
