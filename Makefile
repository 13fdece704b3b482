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

.PHONY: demo sim-demo test bench soak fleet links scenarios clean

# Byte-compiled once, here, in parallel (compileall -j 0): where PYTHONDONTWRITEBYTECODE is
# set, as on these machines and their CI, Python never caches what it compiles, and every
# process (each agent, study worker and test subprocess) compiled numpy, scipy, rerun and
# matplotlib again: 5 s of CPU before its first line; 1.8 s with the cache. pip's own
# compile step (skipped with --no-compile) honours that variable and would write nothing.
COMPILE = $(BIN)/python -m compileall -q -j 0 $(VENV)/lib swarm agents sim > /dev/null
$(VENV)/bin/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

$(RUN_STAMP): pyproject.toml | $(VENV)/bin/python
	$(BIN)/python -m pip install -q --no-compile -e '.[all]'
	-$(COMPILE)
	touch $(RUN_STAMP)

$(STAMP): pyproject.toml | $(VENV)/bin/python
	$(BIN)/python -m pip install -q --no-compile -e '.[test]'
	-$(COMPILE)
	touch $(STAMP)

# Toxiproxy (Shopify's TCP fault-injection proxy) for the impaired-link tests and bench/links.py,
# built from source with Go (about 30-50 s, once). Without Go it says so and the build goes on:
# the tests that need the proxy then fail with one line saying what to install.
TOXIPROXY := $(BIN)/toxiproxy-server
$(TOXIPROXY): | $(VENV)/bin/python
	@if command -v go >/dev/null; then \
		GOBIN=$(abspath $(BIN)) go install github.com/Shopify/toxiproxy/v2/cmd/server@v2.11.0 && \
		mv $(BIN)/server $(TOXIPROXY); \
	else echo "make: go not found: install Go (apt-get install golang-go) to build $(TOXIPROXY) for the impaired-link tests" >&2; fi

demo: $(RUN_STAMP)
	$(BIN)/swarm run configs/missions/pairs2.yaml

sim-demo: $(RUN_STAMP)
	$(BIN)/swarm sim configs/sim/info.yaml --set max_mission_time_s=450

# More workers than cores: part of the suite waits (missions at a fixed speedup, autopilot
# timers), and tests/conftest.py hands out waiting and computing modules alternately, so
# that the cores compute while workers wait. 6: from fresh clones 8 workers took 222-229 s
# of pytest time against 223 and 230 s at 6 (docs/benchmarks.md), so not more, where the tests
# that time the runtime have more neighbours to share the cores with.
TEST_WORKERS ?= 6

# One BLAS thread per worker: more workers than cores, and OpenBLAS' idle threads spin.
# pytest rewrites the asserts of every test module in every worker, and caches the result
# as bytecode only where PYTHONDONTWRITEBYTECODE (set on these machines) is not: one
# collection without it writes that cache first (2 s), and each worker's collection then
# takes 1.2 s instead of 3.0 (its failures are the real run's to report).
test: $(STAMP) $(TOXIPROXY)
	-PYTHONDONTWRITEBYTECODE= $(BIN)/python -m pytest -q --collect-only > /dev/null
	OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 $(BIN)/python -m pytest -q -n $(TEST_WORKERS)

bench: $(RUN_STAMP)
	$(BIN)/python bench/bench_core.py
	$(BIN)/python bench/bench_runtime.py

soak: $(RUN_STAMP)
	$(BIN)/python bench/soak.py

# 16 pairs in 49 agent processes complete a mission (peak RSS and CPU per agent process),
# then the bytes on the wire at 1, 4 and 16 pairs in real time (docs/benchmarks.md): about
# 30 minutes on 2 cores
fleet: $(RUN_STAMP)
	OPENBLAS_NUM_THREADS=1 $(BIN)/python bench/agent_memory.py
	OPENBLAS_NUM_THREADS=1 $(BIN)/python bench/wire.py

links: $(RUN_STAMP) $(TOXIPROXY)
	$(BIN)/python bench/links.py

scenarios: $(RUN_STAMP)
	$(BIN)/swarm scenarios generate

clean:
	rm -rf $(VENV) runs .pytest_cache
