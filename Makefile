# Two entry points: `make demo` and `make test`. Both create .venv on first use.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test slow verify bench bench-state clean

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

# The anchor state of `make bench`; it comes with the project's shared folder beside the checkout.
BENCH_STATE ?= ../shared/anchors/bed100ms_10000.txt

bench-state:
	@test -f '$(BENCH_STATE)' || { echo "make bench: missing $(BENCH_STATE), the anchor state it times;" \
	  "put the project's shared folder (with anchors/bed100ms_10000.txt) beside the checkout as ../shared," \
	  "or name the file: make bench BENCH_STATE=path/to/bed100ms_10000.txt" >&2; exit 1; }

bench: bench-state $(STAMP)
	$(BIN)/dibble bench --state '$(BENCH_STATE)' --steps 2000 --json

clean:
	rm -rf $(VENV) runs build *.egg-info
