# The two commands the README promises: `make demo` and `make test`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo sim-demo test bench soak scenarios clean

# --no-compile: pip would byte-compile every installed file (opencv, vtk and the rest of the
# test extra), most of which the suite never imports; Python compiles what it imports on first
# use (docs/benchmarks.md: the install step took 80-85 s with, 35-46 s without, here)
$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q --no-compile -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/swarm run configs/missions/pairs2.yaml

sim-demo: $(STAMP)
	$(BIN)/swarm sim configs/sim/info.yaml --set max_mission_time_s=1200

# The suite waits more than it computes (missions at a fixed speedup, autopilot timers), so
# it runs on more workers than the machine has cores (docs/benchmarks.md has the timings).
TEST_WORKERS ?= 6

# One BLAS thread per worker: more workers than cores, and OpenBLAS' idle threads spin.
test: $(STAMP)
	OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 $(BIN)/python -m pytest -q -n $(TEST_WORKERS)

bench: $(STAMP)
	$(BIN)/python bench/bench_core.py
	$(BIN)/python bench/bench_runtime.py

soak: $(STAMP)
	$(BIN)/python bench/soak.py

scenarios: $(STAMP)
	$(BIN)/swarm scenarios generate

clean:
	rm -rf $(VENV) runs .pytest_cache
