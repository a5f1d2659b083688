# One entry point for the two jobs the README names. Each target creates .venv on first use.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
SHARED := ../shared/data

.PHONY: setup demo test data lint bench browser-trial lab clean

$(STAMP): pyproject.toml scripts/system-deps.sh
	bash scripts/system-deps.sh
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e ".[all]"
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(BIN)/curvelab plan data/ring_genus1.tet --gcode --allow-collisions --out out/demo --overwrite

test: $(STAMP)
	CURVELAB_DATA=$(abspath $(SHARED)) $(BIN)/python -m pytest -q

data: $(STAMP)
	$(BIN)/curvelab model bundled

lint: $(STAMP)
	$(BIN)/ruff check curvelab tests bench

bench: $(STAMP)
	$(BIN)/python bench/bench_foundation.py
	$(BIN)/python bench/bench_metrics.py
	$(BIN)/python bench/bench_toolpath.py
	$(BIN)/python bench/bench_optimize.py

# opt-in: JupyterLab + headless Chromium (needs: apt-get install -y chromium; npm)
browser-trial: $(STAMP)
	bash tools/browser_trial.sh $(BROWSER_TRIAL_ARGS)

lab: $(STAMP)
	$(BIN)/jupyter lab notebooks

clean:
	rm -rf out .pytest_cache
