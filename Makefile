# egoloc — every target that needs the package builds .venv from nothing first.
PY      := .venv/bin/python
PIP     := .venv/bin/pip
export NUMBA_CACHE_DIR := $(CURDIR)/.numba_cache
export MPLBACKEND := Agg

.PHONY: venv test test-all demo reproduce bench soak speedup walkthrough docs clean

# make reproduce QUICK=1: the smoke version (small datasets and episode counts);
# FORCE=1 replaces results that were made with other settings
QUICK ?=
FORCE ?=
# make reproduce JOBS=1: in one process; SCHEDULER=tcp://HOST:PORT: on a Dask cluster
JOBS ?=
SCHEDULER ?=

venv: .venv/.installed

# pip installs without byte-compiling and compileall compiles the packages afterwards, torch's
# beside the install of the rest and the remainder on both cores (pip's own pass is serial).
# They must be compiled at install: with PYTHONDONTWRITEBYTECODE=1, as on this machine, every
# process would otherwise compile torch's sources on each import (the suite took 7 min, not 4).
# torch's py312_intrinsics.py is Python 3.12 syntax, which pip's pass skips silently too.
PIP_INSTALL := $(PIP) install -q --disable-pip-version-check --no-compile
COMPILE := $(PY) -m compileall -q -x py312_intrinsics
.venv/.installed: setup.cfg pyproject.toml
	test -x $(PY) || python3 -m venv .venv
	$(PIP_INSTALL) torch==2.13.0
	site=$$($(PY) -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])'); \
	  $(COMPILE) $$site/torch > /dev/null & \
	  $(PIP_INSTALL) -e .[dev]; rc=$$?; wait; \
	  [ $$rc -eq 0 ] && $(COMPILE) -j 2 $$site
	touch $@

# pytest exit code 5 means "no tests collected": not a failure for an empty selection.
# -n: one pytest worker per core (pytest-xdist); the Numba cache is shared between them;
# loadscope: a module's tests stay on one worker, so its module fixtures are built once.
# One torch / OpenMP / BLAS thread per worker: each worker's threads would otherwise spin
# against the other workers' on every core. Numba keeps its threads, so the tests that
# compare job runners still run its kernels on different thread counts.
TEST_WORKERS ?= auto
ONE_THREAD := OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1
test: venv
	$(ONE_THREAD) $(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadscope tests; rc=$$?; [ $$rc -eq 5 ] && exit 0; exit $$rc

# every test, the slow ones too
test-all: venv
	$(ONE_THREAD) $(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadscope -m "" tests; rc=$$?; [ $$rc -eq 5 ] && exit 0; exit $$rc

demo: venv
	$(PY) -m egoloc demo -o runs/demo

reproduce: venv
	$(PY) -m egoloc reproduce $(if $(filter 1 yes true,$(QUICK)),--quick) $(if $(filter 1 yes true,$(FORCE)),--force) $(if $(JOBS),--jobs $(JOBS)) $(if $(SCHEDULER),--scheduler $(SCHEDULER))

# BASELINE: the commit whose kernels make bench times side by side (empty: none)
BASELINE ?= c198c95
bench: venv
	$(PY) -m egoloc bench $(if $(BASELINE),--baseline $(BASELINE))

# a million actions, the env under SubprocVecEnv, processes sharing cores (about 35 min; not CI)
soak: venv
	$(PY) -m egoloc soak

# wall time of reproduce from nothing: --jobs 1, every core, a 2-worker Dask LocalCluster
speedup: venv
	$(PY) -m egoloc speedup $(if $(filter 1 yes true,$(QUICK)),--quick)

# the README's quick start on a fresh clone of HEAD, each step timed -> runs/walkthrough/
walkthrough: venv
	$(PY) -m egoloc.bench.walkthrough

# the README-ready tables and pictures under runs/ -> docs/ (what the README quotes)
docs: venv
	$(PY) -m egoloc docs

clean:
	find . -name __pycache__ -type d -prune -not -path './.venv/*' -exec rm -rf {} +
	rm -rf .numba_cache .pytest_cache
