# tmd-repro: `make` runs the whole pipeline, `make test` checks it.
# Both create the virtual environment from requirements.lock on first use.
#
#   make            every figure (build/figures) and build/numbers.json
#   make numbers    build/numbers.json, and print the ledger table
#   make stages     the stages alone (STAGES="..." picks some), without the ledger
#   make data       record the runs the rig figures need (data/runs)
#   make book       the Jupyter Book report, HTML in build/book/
#   make pdf        the same as build/book.pdf, where a TeX installation is present
#   make test       the pipeline, then the whole test suite
#   make test-fast  the pipeline, then the suite without the long end-to-end tests
#   make bench      benchmarks, printed and written to build/bench.json
#   make clean      remove build/
#
# Each stage writes build/deps/<stage>.d listing the outputs it made and the
# modules and files it read; those files are included below, so make knows
# the real dependencies and a second `make` with nothing changed does nothing.

SHELL := /bin/bash
.DEFAULT_GOAL := all
.DELETE_ON_ERROR:

# Linear algebra on one thread in every process make starts: the stages and the tests
# work on stacks of small matrices, which a second BLAS thread only slows, and much so
# when the other core is busy (3280 exponentials of 10x10 matrices in the forensics
# stage: 17 s with OpenBLAS's two threads beside a busy process, 0.16 s on one).
export OPENBLAS_NUM_THREADS := 1
export OMP_NUM_THREADS := 1
export MKL_NUM_THREADS := 1

PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
VENV_STAMP := $(VENV)/.installed
RUN_STAGE := $(PY) -m pipeline.run

# The stages, one module each under pipeline/, and which read which (pipeline/stages.mk).
include pipeline/stages.mk
STAGE_JSONS := $(STAGES:%=build/numbers/%.json)
STAGE_OUTPUTS :=
PARAM_FILES := $(wildcard data/params/*.toml)
BOOK_SOURCES := $(shell find book -type f -not -name '*.pyc' 2>/dev/null)
TMD_SOURCES := $(shell find tmd -name "*.py" 2>/dev/null)

.PHONY: all stages numbers data book pdf test test-fast bench clean help venv

all: $(STAGE_JSONS) build/numbers.json

$(VENV_STAMP): requirements.lock pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -r requirements.lock
	$(PY) -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e .
	@touch $@

venv: $(VENV_STAMP)

# A stage that has not run yet has no dependency file: run it on its script.
build/numbers/%.json: pipeline/%.py | $(VENV_STAMP)
	$(RUN_STAGE) $*

# A stage runs after the stages whose outputs it reads, also on a clean tree.
$(foreach s,$(STAGES),$(eval build/numbers/$(s).json: $(patsubst %,build/numbers/%.json,$($(s)_READS))))

-include $(wildcard build/deps/*.d)
# A module a stage read that has since moved (tmd/ebox.py became the package tmd/ebox/)
# is no error: it counts as changed, and the stages that read it run again.
tmd/%.py: ;

all: $(STAGE_OUTPUTS)

build/numbers.json: $(STAGE_JSONS) data/published.toml data/claims.toml pipeline/numbers.py pipeline/ledger.py pipeline/claims.py \
		$(PARAM_FILES) $(wildcard data/scenarios/*.toml) | $(VENV_STAMP)
	$(PY) -m pipeline.numbers

# Only the stages, without the ledger: `make STAGES="ch2_models conversions" stages`
# builds those (and what they read).
stages: $(STAGE_JSONS) $(STAGE_OUTPUTS)

data: build/numbers/rig_runs.json

numbers: build/numbers.json
	@$(PY) -m pipeline.numbers --table

build/book/index.html: build/numbers.json $(STAGE_JSONS) $(STAGE_OUTPUTS) $(BOOK_SOURCES) \
		pipeline/book.py pipeline/api_pages.py $(TMD_SOURCES) | $(VENV_STAMP)
	$(PY) -m pipeline.book

book: build/book/index.html

# The book as a PDF through LaTeX; without a TeX installation it says what to install.
pdf: build/numbers.json $(STAGE_JSONS) $(STAGE_OUTPUTS) | $(VENV_STAMP)
	$(PY) -m pipeline.book --pdf

# The suite runs in one process per core (pytest-xdist), a test file per process at a
# time, so a file's shared fixtures (a built tree, a network namespace) are made once.
# Each process keeps its linear algebra to one thread (above), so they do not oversubscribe.
# The 15 slowest tests are listed at the end, to keep an eye on the suite's time.
PYTEST := $(PY) -m pytest -n auto --dist loadfile --durations=15

test: all
	$(PYTEST)

# The developer's loop: the tests marked `long` (pyproject.toml) are left out.
test-fast: all
	$(PYTEST) -m "not long"

bench: | $(VENV_STAMP)
	$(PY) tests/bench_cli.py
	$(PY) tests/bench_energy.py
	$(PY) tests/bench_rig.py
	$(PY) tests/bench_ebox.py
	$(PY) tests/bench_tuning.py
	$(PY) tests/bench_twin.py

clean:
	rm -rf build

help:
	@sed -n '1,/^$$/p' Makefile | sed 's/^# \{0,1\}//'
