# fe2-dolfinx: the two set-up commands (see README.md). Both install what is missing first.
#   make demo        the main job (DEMO_CMD)
#   make test        the tests: serial, under mpirun -n 2, then the install check
# Also: make setup | doctor | figures | test-serial | test-mpi | test-install | test-slow | clean

SHELL := /bin/bash
.DEFAULT_GOAL := help

VENV   := .venv
PYTHON := $(VENV)/bin/python
NP     ?= 2
MPIRUN ?= mpirun -n $(NP)
# The main job: fe2 doctor, then scene 2 (Case 2) at the reduced default size under mpirun
# (scripts/demo.sh). `make demo FULL=1` (or DEMO_ARGS=--full): the paper's 9 x 15 / 500 fibrils.
DEMO_CMD ?= bash scripts/demo.sh
DEMO_ARGS ?=
ifeq ($(FULL),1)
DEMO_ARGS += --full
endif
export DEMO_ARGS
PYTEST_ARGS ?=
# The MPI stage runs these folders (those that exist) with -m "$(MPI_MARKERS)".
MPI_TEST_DIRS := $(wildcard tests/macro tests/demos tests/robustness)
MPI_MARKERS   ?= mpi and not slow

# mpirun refuses to start as root without these.
export OMPI_ALLOW_RUN_AS_ROOT := 1
export OMPI_ALLOW_RUN_AS_ROOT_CONFIRM := 1
export FE2_PYTHON := $(abspath $(PYTHON))
export PIP_DISABLE_PIP_VERSION_CHECK := 1

.PHONY: help setup demo doctor figures test test-serial test-mpi test-install test-slow clean

help:
	@sed -n '1,4p' Makefile | sed 's/^# \{0,1\}//'

setup:
	@bash scripts/bootstrap.sh

demo: setup
	$(DEMO_CMD)

doctor: setup
	$(PYTHON) -m fe2_dolfinx.cli doctor

# Every PNG of docs/ from the run records in docs/figures/ (scripts/make_figures.py); drawings
# that need a run folder: RUNS="case1=DIR case2_6x10=DIR case3_11x11=DIR" (else kept as committed).
RUNS ?=
figures: setup
	MPLBACKEND=Agg $(PYTHON) scripts/make_figures.py $(foreach r,$(RUNS),--run $(r))

test: setup
	@$(MAKE) --no-print-directory test-serial
	@$(MAKE) --no-print-directory test-mpi
	@$(MAKE) --no-print-directory test-install
	@echo "make test: all stages passed"

test-serial:
	$(PYTHON) -m pytest $(PYTEST_ARGS)

# pytest exit code 5 = no tests collected: accepted here only, while no mpi tests exist yet.
# MPI_TIMEOUT: an exception on one rank inside a collective leaves the other rank waiting for
# ever (MPI busy-waits); the stage takes < 1 min, so after MPI_TIMEOUT seconds it is stopped.
MPI_TIMEOUT ?= 1200
test-mpi:
	@set +e; \
	echo "$(MPIRUN) $(PYTHON) -m pytest $(MPI_TEST_DIRS) -m \"$(MPI_MARKERS)\" -p no:cacheprovider -q --color=no"; \
	timeout --kill-after=30 $(MPI_TIMEOUT) $(MPIRUN) $(PYTHON) -m pytest $(MPI_TEST_DIRS) -m "$(MPI_MARKERS)" -p no:cacheprovider -q --color=no $(PYTEST_ARGS); \
	rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "make test-mpi: no tests marked mpi were collected (none exist yet): stage passes"; exit 0; fi; \
	if [ $$rc -eq 124 ]; then echo "make test-mpi: stopped after $(MPI_TIMEOUT) s (a rank left waiting in a collective after another failed?)"; fi; \
	exit $$rc

# A wheel of the project and of examples/plugin, installed non-editable into a fresh venv: the
# packaged gmsh scene (--check and a tiny run), fe2 doctor, the plug-in's tests and its scene by
# `fe2 run`, serially and under mpirun -n $(NP) (scripts/check_install.sh; ~20 s).
test-install:
	NP=$(NP) bash scripts/check_install.sh

test-slow: setup
	$(PYTHON) -m pytest -m slow $(PYTEST_ARGS)
	@set +e; \
	$(MPIRUN) $(PYTHON) -m pytest $(MPI_TEST_DIRS) -m "mpi and slow" -p no:cacheprovider -q --color=no $(PYTEST_ARGS); \
	rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "make test-slow: no slow mpi tests collected: stage passes"; exit 0; fi; \
	exit $$rc

clean:
	rm -rf out out_* build *.egg-info .pytest_cache
