# The README's two commands: `make demo` and `make test`. Both install into ./.venv first.
VENV ?= .venv
PYTHON ?= python3
BIN := $(VENV)/bin
export MUJOCO_GL ?= egl

.PHONY: demo test lint bench soak clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev]'
	touch $@

# The benchmarks' peers (the `bench` extra) on top of the dev install.
$(VENV)/.bench: $(VENV)/.installed
	$(BIN)/python -m pip install -q -e '.[dev,bench]'
	touch $@

demo: $(VENV)/.installed
	$(BIN)/lfd demo --fast

test: $(VENV)/.installed
	$(BIN)/ruff check .
	$(BIN)/lint-imports
	$(BIN)/pytest -q

lint: $(VENV)/.installed
	$(BIN)/ruff check .
	$(BIN)/lint-imports

bench: $(VENV)/.bench
	$(BIN)/python bench/bus_latency.py
	$(BIN)/python bench/gmr.py
	-$(BIN)/python bench/smoother_cost.py
	-$(BIN)/python bench/sim_rtf.py
	-$(BIN)/python bench/ik_speed.py
	-$(BIN)/python bench/teach_latency.py
	-$(BIN)/python bench/hop_breakdown.py
	$(BIN)/python bench/tpgmr.py

# The long soak (tests/reliability/test_soak.py): 20 min of teach/learn cycles under `lfd up`;
# memory growth per node and command delivery. `make soak LFD_SOAK_S=300` for a shorter one.
soak: $(VENV)/.installed
	LFD_SOAK_S=$(or $(LFD_SOAK_S),1200) $(BIN)/pytest -q -s tests/reliability/test_soak.py

clean:
	rm -rf $(VENV) lfd-demo-out bench/results
