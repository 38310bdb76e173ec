# nncs-conformance: every entry point a user or CI needs.
#   make venv   .venv from the project's own pinned files (idempotent)
#   make run    the main job on the embedded default network
#   make test   the test suite (CI runs this through .ci/run)
#   make fuzz   the property-based fuzz tests at 25x their CI size, fresh randomness
#   make bench  speed and memory figures into BENCHMARKS.md
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
RUN    ?= runs/default

.PHONY: venv run test fuzz bench benchmark-folder benchmark-folder-paper benchmark-folder-run benchmark-tiers retrain-default-net clean

venv: $(STAMP)

# Re-installs only when a pinned file changes. torch==2.13.0 resolves to the CPU wheel these
# machines carry; never loosen that pin (a looser one pulls a multi-GB CUDA build).
$(STAMP): requirements.lock requirements-test.lock pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q -r requirements.lock -r requirements-test.lock
	$(BIN)/python -m pip install -q --no-deps --no-build-isolation -e .
	touch $(STAMP)

run: venv
	$(BIN)/python -m nncs.main_job --out $(RUN)

# Two test processes (pytest-xdist), one per CI core; each test module stays on one process so its
# module fixtures are built once. TEST_WORKERS=0 runs everything in this process.
TEST_WORKERS ?= 2
test: venv
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadscope

fuzz: venv
	HYPOTHESIS_PROFILE=fuzz $(BIN)/python -m pytest -q --hypothesis-show-statistics \
	    tests/checker/io/test_fuzz_vnnlib.py tests/checker/io/test_fuzz_onnx.py

# One BLAS thread: the verifier's many small matmuls run ~2-6x slower with BLAS threads on 2 cores.
# Marabou runs beside the checker (perf/bench_acasxu.py): a bench-only dependency, installed here.
BENCH_STAMP := $(VENV)/.bench-installed
$(BENCH_STAMP): requirements-bench.lock $(STAMP)
	$(BIN)/python -m pip install -q --no-deps -r requirements-bench.lock
	touch $(BENCH_STAMP)

bench: venv $(BENCH_STAMP)
	OPENBLAS_NUM_THREADS=1 $(BIN)/python -m perf.run_all --out BENCHMARKS.md

# The VNN-COMP submission of the default network: redraw seed 0 into 1.0/ and 2.0/ from the
# committed calibration (benchmark.json's tiers table), rerun the built-in checker and print its
# table (README.md). `make benchmark-tiers` recomputes the tiers table from a whole-grid run.
benchmark-folder: venv
	OPENBLAS_NUM_THREADS=1 $(BIN)/python -m vnngen.submission \
	    --out benchmarks/vnncomp_taxinet_default $(ARGS)

# The same for the paper's network, built in build/ (the network is copied from ../shared,
# never into the repo; the repo keeps only the calibration).
PAPER_NET := ../shared/taxinet/AllInOne.onnx
benchmark-folder-paper: venv
	OPENBLAS_NUM_THREADS=1 $(BIN)/python -m vnngen.submission --out build/vnncomp_taxinet_paper \
	    --config benchmarks/vnncomp_taxinet_paper/benchmark.json --network $(PAPER_NET) \
	    --name taxinet_paper $(ARGS)

# A folder drawn from the cells of a reach run of any registered system (its own network; m
# outputs give 2m disjuncts per instance), calibrated, in build/: make benchmark-folder-run
# RUN=runs/NAME NAME=double_pendulum [ARGS="--cells 24 --sat 8 --unsat 16"].
benchmark-folder-run: venv
	OPENBLAS_NUM_THREADS=1 $(BIN)/python -m vnngen.submission --out build/vnncomp_$(NAME) \
	    --run $(RUN) --calibrate --name $(NAME) $(ARGS)

# The difficulty tiers of a folder from the cells of a whole-grid run (`make run` gives
# runs/default): the built-in checker timed on each candidate, one at a time, every run kept in
# DIR/calibration.jsonl (a rerun recomputes nothing); ARGS="--cells 14 --budget-min 40".
TIERS_OUT ?= benchmarks/vnncomp_taxinet_default
benchmark-tiers: venv
	OPENBLAS_NUM_THREADS=1 $(BIN)/python -m vnngen.tiers --run $(RUN) --out $(TIERS_OUT) $(ARGS)

# Retrain the embedded default network (reach/default_net/taxinet_default.onnx), ~10 min.
retrain-default-net: venv
	$(BIN)/python -m reach.default_net.train

clean:
	rm -rf $(VENV) runs build *.egg-info
