# hexcube: `make run` sets up .venv and meshes the built-in model; `make test` sets up and runs the suite.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test setup bench clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/hexcube run

test: $(STAMP)
	$(BIN)/python -m pytest -q

# every model of ../shared/data/surfaces, repair on and off; the tables and plots land in benchmarks/results/
SURFACES ?= ../shared/data/surfaces
bench: $(STAMP)
	$(BIN)/hexcube bench $(SURFACES) --workers 2 --out runs/bench -c benchmarks/configs/bench.toml
	mkdir -p benchmarks/results
	cp runs/bench/RESULTS.md runs/bench/results.csv runs/bench/results.json runs/bench/*.png benchmarks/results/

clean:
	rm -rf runs .pytest_cache
