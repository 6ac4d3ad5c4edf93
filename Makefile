# wam_jax: every target installs what it needs into .venv on first use (stamp file: second run is fast).
# On the GPU machine (system Python with jax[cuda] preinstalled) run targets with WAM_SYSTEM_PYTHON=1.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
STAMP := $(VENV)/.installed-stamp
ARGS ?=

ifeq ($(WAM_SYSTEM_PYTHON),1)
PY := $(PYTHON)
DEPS :=
else
PY := $(VENV)/bin/python
DEPS := $(STAMP)
endif

.PHONY: setup test lint demo stage1 stage2 stage3 eval-mjx serve plan \
        bench-infer bench-train bench-mjx bench-data bench-scaling

$(STAMP): pyproject.toml
	test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install -q --upgrade pip
	$(VENV)/bin/python -m pip install -q -e '.[test]'
	touch $(STAMP)

setup: $(DEPS)

# Tests run on CPU only; pytest's exit 5 (no tests collected) fails the target like any other error.
# TEST_WORKERS pytest-xdist processes (0 = one process); tests/conftest.py keeps each file (and each of
# tests/data, tests/serving, which share session fixtures) on one worker.
TEST_WORKERS ?= 2
test: $(DEPS)
	JAX_PLATFORMS=cpu $(PY) -m pytest -q --durations=30 -n $(TEST_WORKERS) --dist loadgroup --no-loadscope-reorder tests $(ARGS)

lint: $(DEPS)
	$(PY) -m ruff check wam_jax envs experiments tests

demo: $(DEPS)
	$(PY) -m experiments.demo $(ARGS)

stage1: $(DEPS)
	$(PY) -m experiments.stage1 $(ARGS)

stage2: $(DEPS)
	$(PY) -m experiments.stage2 $(ARGS)

stage3: $(DEPS)
	$(PY) -m experiments.stage3 $(ARGS)

eval-mjx: $(DEPS)
	$(PY) -m experiments.eval_mjx $(ARGS)

serve: $(DEPS)
	$(PY) -m wam_jax.serving $(ARGS)

plan: $(DEPS)
	$(PY) -m experiments.plan $(ARGS)

bench-infer: $(DEPS)
	$(PY) -m experiments.bench_infer $(ARGS)

bench-train: $(DEPS)
	$(PY) -m experiments.bench_train $(ARGS)

bench-mjx: $(DEPS)
	$(PY) -m experiments.bench_mjx $(ARGS)

bench-data: $(DEPS)
	$(PY) -m experiments.bench_data $(ARGS)

bench-scaling: $(DEPS)
	$(PY) -m experiments.bench_scaling $(ARGS)
