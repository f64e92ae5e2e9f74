# The two commands of the README. Each one bootstraps (Debian packages, .venv, project) on first use.
PY := .venv/bin/python
LEVEL ?= quick

.PHONY: verify test setup bench

setup:
	@bash tools/bootstrap.sh

## verify: the main job, the quick verification suite and its report under reports/
verify: setup
	@bash tools/verify.sh $(LEVEL)

## test: the test suite (fails on "no tests collected", pytest's exit code 5), one pytest-xdist
## worker per core, each test file on one worker (its module fixtures built once); the numba
## kernels are compiled first, once, so that the workers load them from the cache
test: setup
	@$(PY) -c "from dlsm.warmup import compile_kernels; compile_kernels()"
	@$(PY) -m pytest -q -n auto --dist loadfile $(PYTEST_ARGS); rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "pytest collected no tests: failing on purpose"; exit 1; fi; exit $$rc

## bench: the benchmarks (print figures; minutes)
bench: setup
	@$(PY) -m benchmarks.bench_lattice
	@$(PY) -m benchmarks.bench_fem
	@$(PY) -m benchmarks.bench_implicit
	@.venv/bin/dlsm bench
