# The two commands of the README. Each one bootstraps (Debian packages, .venv, project) on first use.
PY := .venv/bin/python
LEVEL ?= quick

.PHONY: verify test setup bench

setup:
	@bash tools/bootstrap.sh

## verify: the main job, the quick verification suite and its report under reports/
verify: setup
	@bash tools/verify.sh $(LEVEL)

## test: the test suite (fails on "no tests collected", pytest's exit code 5)
test: setup
	@$(PY) -m pytest -q; rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "pytest collected no tests: failing on purpose"; exit 1; fi; exit $$rc

## bench: the benchmarks (print figures; minutes)
bench: setup
	@$(PY) -m benchmarks.bench_lattice
	@$(PY) -m benchmarks.bench_fem
	@$(PY) -m benchmarks.bench_implicit
	@.venv/bin/dlsm bench
