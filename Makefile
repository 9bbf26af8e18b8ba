# Two entry points, both self-contained on a fresh machine with Python 3.11+:
#   make sweep   set up .venv from uv.lock, then run the default beta sweep
#   make test    set up .venv from uv.lock, then run the test suite (and its `isa` tests under lower ISAs), but
#                the end-to-end checks marked `slow`
#   make test-slow  those: MJX Humanoid, brax, a MuJoCo video, the wheel install, and the experiment scripts run
#                whole in subprocesses (CI, .ci/run, runs both)
# and the lock's own maintenance:
#   make lock    re-resolve uv.lock on purpose (newest versions pyproject.toml allows)
#   make gpu-wheels  download the locked Python 3.12 x86-64 wheels into .whl/ for an offline GPU machine
# and the documentation's generated tables:
#   make tables  rebuild the tables of docs/RESULTS.md and README.md from docs/results/ (python -m docs.tables)
PYTHON ?= python3
# uv itself is pinned, in a venv of its own, so that the tool reading the lock
# is as fixed as the lock.
UV_VERSION := 0.13.15
TOOLS := .tools
UV := $(TOOLS)/bin/uv
VENV := .venv
STAMP := $(VENV)/.installed
# Never fetch a Python build: use the interpreter this machine has.
export UV_PYTHON_DOWNLOADS := never
export UV_PROJECT_ENVIRONMENT := $(VENV)

.PHONY: sweep test test-slow venv lock gpu-wheels tables clean

venv: $(STAMP)

$(UV):
	$(PYTHON) -m venv $(TOOLS)
	$(TOOLS)/bin/python -m pip install --quiet uv==$(UV_VERSION)

# --locked installs exactly uv.lock and fails if uv.lock no longer matches
# pyproject.toml (run `make lock`); a new upstream release changes nothing.
# The stamp is rebuilt only when pyproject.toml or uv.lock change.
$(STAMP): pyproject.toml uv.lock | $(UV)
	$(UV) sync --locked --extra test --python $(PYTHON)
	touch $(STAMP)

sweep: $(STAMP)
	$(VENV)/bin/python experiments/sweep_beta.py

# XLA compiles CPU code per instruction set, and float results differ in the last bits between them: the
# tests that compare floats with stored values or float64 references (marker `isa`) run again with XLA
# capped at AVX (no FMA, 128-bit integer vectors), the farthest from this machine's default of the sets
# measured (docs/RELIABILITY.md, section 3: AVX2 and SSE4.2 agree with AVX-512 at least as closely).
PORTABLE_ISAS := AVX
# Only the files that hold `isa` tests are collected again (collecting every module costs each worker ~15 s).
ISA_TESTS := $(shell grep -l -s "mark.isa" tests/test_*.py)

test: $(STAMP)
	$(VENV)/bin/python -m pytest -q -n 2 --dist loadfile -m "not slow" tests
	for isa in $(PORTABLE_ISAS); do \
	  XLA_FLAGS="$$XLA_FLAGS --xla_cpu_max_isa=$$isa" $(VENV)/bin/python -m pytest -q -n 2 --dist loadfile -m "isa and not slow" $(ISA_TESTS) || exit 1; \
	done

test-slow: $(STAMP)
	$(VENV)/bin/python -m pytest -q -n 2 --dist loadfile -m slow tests

lock: | $(UV)
	$(UV) lock --upgrade

gpu-wheels: $(STAMP)
	$(VENV)/bin/python benchmarks/gpu_wheels.py

# `python -m docs.tables --check` only checks (exit 1 if a table differs from its stored data).
tables: $(STAMP)
	$(VENV)/bin/python -m docs.tables

clean:
	rm -rf $(VENV) $(TOOLS) *.egg-info
