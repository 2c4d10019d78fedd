# Two commands on a fresh machine with only Python 3.11+:
#   make demo   install into .venv; TensoRF and FrugalNeRF from 2 views of the built-in forward scene
#   make test   install into .venv and run the test suite
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DEMO_RUNS ?= runs/demo
DEMO_ARGS := --data forward --views 2 --width 64 --height 48 --steps 300 --preset fast \
	--set ndc_samples=64 --set batch_rays=1024 --overwrite

.PHONY: demo test install clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[test]"
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/frugal-jax train tensorf $(DEMO_ARGS) --out $(DEMO_RUNS)/tensorf-forward-2v
	$(BIN)/frugal-jax train frugalnerf $(DEMO_ARGS) --out $(DEMO_RUNS)/frugalnerf-forward-2v
	$(BIN)/frugal-jax bench $(DEMO_RUNS)/tensorf-forward-2v $(DEMO_RUNS)/frugalnerf-forward-2v

# The suite runs as seven pytest processes in two parallel lanes (one per core of a 2-core CI machine:
# XLA compiles on one thread). Separate processes also keep XLA's compiled code from piling up: XLA
# aborted or segfaulted inside the compilation cache deep in long processes (after ~500 tests; after the
# 30 in-process trainings of the resume test), never in a fresh one. Each lane has its own
# persistent compilation cache (XLA aborts reading an entry another process is writing), logs to
# .test-logs/, and the logs are printed when both are done.
LANE_A = "tests/data tests/io tests/test_lanes.py tests/test_cameras.py tests/test_wavelets.py tests/test_stability.py tests/test_bad_input_cli.py tests/test_imports.py" \
         "tests/methods tests/test_cli.py" "tests/test_notebooks.py tests/train/test_signal.py" "tests/mesh"
LANE_B = "tests/fields tests/losses tests/render tests/metrics tests/train/test_loop_reports.py tests/train/test_compiles.py tests/train/test_calibrate.py tests/test_sweep.py" "tests/train/test_resume_equality.py" \
         "tests/train/test_sharding.py tests/train/test_sharding_methods.py tests/train/test_tensorf_training.py"

test: $(STAMP)
	@mkdir -p .test-logs
	@( export FRUGAL_JAX_TEST_CACHE=$(CURDIR)/.jax_cache/lane-a; \
	   for g in $(LANE_A); do echo "== pytest $$g"; $(BIN)/python -m pytest --durations=8 $$g || exit 1; done ) > .test-logs/lane-a.log 2>&1 & a=$$!; \
	 ( export FRUGAL_JAX_TEST_CACHE=$(CURDIR)/.jax_cache/lane-b; \
	   for g in $(LANE_B); do echo "== pytest $$g"; $(BIN)/python -m pytest --durations=8 $$g || exit 1; done ) > .test-logs/lane-b.log 2>&1 & b=$$!; \
	 wait $$a; ra=$$?; wait $$b; rb=$$?; cat .test-logs/lane-a.log .test-logs/lane-b.log; \
	 echo "lane a: exit $$ra, lane b: exit $$rb"; test $$ra -eq 0 && test $$rb -eq 0

clean:
	rm -rf $(VENV) .jax_cache runs .test-logs
