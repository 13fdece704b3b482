# The two commands the README promises: `make demo` and `make test`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
# What the commands run needs the project with its extras (`.[all]`: planner, recorder,
# reports, serial links); the suite needs the test extras on top (`.[test]`: pytest, and
# the independent MAVLink clients it tests against, MAVProxy with opencv and vtk among
# them). `make demo` installs only the first; `make test` both.
RUN_STAMP  := $(VENV)/.installed-all
STAMP      := $(VENV)/.installed

.PHONY: demo sim-demo test bench soak scenarios clean

# --no-compile: pip would byte-compile every installed file (opencv, vtk and the rest of the
# test extra), most of which the suite never imports; Python compiles what it imports on first
# use (docs/benchmarks.md: the install step took 80-85 s with, 35-46 s without, here)
$(VENV)/bin/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

$(RUN_STAMP): pyproject.toml | $(VENV)/bin/python
	$(BIN)/python -m pip install -q --no-compile -e '.[all]'
	touch $(RUN_STAMP)

$(STAMP): pyproject.toml | $(VENV)/bin/python
	$(BIN)/python -m pip install -q --no-compile -e '.[test]'
	touch $(STAMP)

demo: $(RUN_STAMP)
	$(BIN)/swarm run configs/missions/pairs2.yaml

sim-demo: $(RUN_STAMP)
	$(BIN)/swarm sim configs/sim/info.yaml --set max_mission_time_s=400

# More workers than cores: part of the suite waits (missions at a fixed speedup, autopilot
# timers). 4, not 6: the suite is now mostly CPU-bound, and at 6 the multi-process fault
# tests' agents took 12 s to start (docs/benchmarks.md has the timings).
TEST_WORKERS ?= 4

# One BLAS thread per worker: more workers than cores, and OpenBLAS' idle threads spin.
test: $(STAMP)
	OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 $(BIN)/python -m pytest -q -n $(TEST_WORKERS)

bench: $(RUN_STAMP)
	$(BIN)/python bench/bench_core.py
	$(BIN)/python bench/bench_runtime.py

soak: $(RUN_STAMP)
	$(BIN)/python bench/soak.py

scenarios: $(RUN_STAMP)
	$(BIN)/swarm scenarios generate

clean:
	rm -rf $(VENV) runs .pytest_cache
