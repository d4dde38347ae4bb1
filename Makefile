# patrolbook: build the book, test the library and every chapter.
#
#   make book      build the HTML book from the committed notebook outputs (default)
#   make test      unit tests + strict nbval of every chapter + book build with -W
#                  + the browser check (where a chromium is on PATH)
#   make browser-check  build the book, then load every page in headless Chromium, offline
#   make execute   re-run every chapter in place, in order (rewrites the outputs)
#   make lab       JupyterLab in book/, with the same environment
#   make bench     run every bench/bench_*.py
#   make mutate    mutation testing of the reward, DDPG, the training loop and Grad-CAM (slow)
#   make dev-scores VARIANTS="default ou"  variants of the physical patrol's defaults, scored
#                  on the development patrols (tools/dev_scores.py; slow)
#   make clean     remove the built book, the venv and caches
#
# The first target that needs Python creates .venv from requirements.txt.

SHELL := bash
.SHELLFLAGS := -eu -o pipefail -c
.DEFAULT_GOAL := book
.DELETE_ON_ERROR:
MAKEFLAGS += --no-builtin-rules

PYTHON ?= python3
VENV := .venv
BIN := $(CURDIR)/$(VENV)/bin
PY := $(BIN)/python
STAMP := $(VENV)/.patrolbook-installed
# Extra pip options, e.g. PIP_FLAGS="--extra-index-url https://download.pytorch.org/whl/cpu"
# where the CPU torch wheel (torch==2.13.0+cpu) is not otherwise reachable.
PIP_FLAGS ?=

# The one thread count for torch, OpenMP, MKL and OpenBLAS. Seeds alone do not fix the
# numbers: see "Why the Makefile pins the CPU code path" in README.md.
THREADS ?= 2

# CPU code-path pinning: must be in the environment before torch/numpy are imported,
# so it is exported to every command below, Jupyter kernels included.
export ATEN_CPU_CAPABILITY := avx2
export ONEDNN_MAX_CPU_ISA := AVX2
export NPY_DISABLE_CPU_FEATURES := X86_V4 AVX512_ICL AVX512_SPR
# numpy's OpenBLAS picks its kernels by CPU model, which the pins above do not reach: on an AMD
# with AVX-512 it would run AVX-512 kernels, and chapter 4's np.corrcoef then differs in its 16th
# digit. These are the kernels and cache size it uses on the AMD without AVX-512.
export OPENBLAS_CORETYPE := Haswell
export OPENBLAS_L2_SIZE := 512
export OMP_NUM_THREADS := $(THREADS)
export MKL_NUM_THREADS := $(THREADS)
export OPENBLAS_NUM_THREADS := $(THREADS)
export PATROLBOOK_THREADS := $(THREADS)
export PYTHONHASHSEED := 0
# Speed only, the numbers are the same (tests/test_allocator.py): glibc hands large freed blocks
# back to the kernel, so a batch's activations fault in as fresh pages at every update. With
# these thresholds freed blocks stay in the heap; an update takes about half the time
# (python -m bench allocator).
export MALLOC_MMAP_THRESHOLD_ := 1073741824
export MALLOC_TRIM_THRESHOLD_ := 4294967296
export PYDEVD_DISABLE_FILE_VALIDATION := 1
# Kernels started by nbval/nbconvert/lab find the venv's python and jupyter first.
export PATH := $(BIN):$(PATH)
export VIRTUAL_ENV := $(CURDIR)/$(VENV)
# MPLBACKEND=Agg is set only for plain scripts (unit tests, benchmarks). It must NOT
# reach Jupyter kernels: ipykernel selects its inline backend only when MPLBACKEND is
# unset, so Agg there would drop every figure from the notebook outputs.
AGG := MPLBACKEND=Agg
# ... and one exported by the caller's shell is not passed on either.
unexport MPLBACKEND

NOTEBOOKS := $(sort $(wildcard book/*.ipynb))

JB_BUILD := $(BIN)/jupyter-book build book --all -W -n --keep-going
NBVAL := $(PY) -m pytest --nbval --nbval-current-env \
	--nbval-sanitize-with book/sanitize.cfg --nbval-cell-timeout=1200 \
	-p no:cacheprovider

.PHONY: book test unit nbval execute lab bench mutate clean venv dev-scores

venv: $(STAMP)

$(STAMP): requirements.txt pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "patrolbook needs Python >= 3.11, venv has " + sys.version)'
	$(PY) -m pip install $(PIP_FLAGS) -r requirements.txt
	$(PY) -m pip install $(PIP_FLAGS) --no-deps --no-build-isolation -e .
	$(PY) -m pip check
	touch $@

# The HTML book, from the committed outputs (execute_notebooks: "off" in _config.yml).
# --all rebuilds every page, so -W sees every warning, not only those of changed pages.
book: $(STAMP)
	$(JB_BUILD)
	@echo "Book built: book/_build/html/index.html"

test: unit nbval
	$(JB_BUILD)
	$(BROWSER_CHECK)

# Every page of the built book in headless Chromium with the network cut off by the check:
# each equation must be typeset by the MathJax copy served with the book, and no page may
# request an http(s) resource (tests/browser_check.py). Without a chromium on PATH it is
# skipped with one line; .ci/run installs Debian's chromium so that CI always runs it.
BROWSER_CHECK = @if command -v chromium >/dev/null; then \
	  echo "$(PY) tests/browser_check.py book/_build/html"; \
	  $(PY) tests/browser_check.py book/_build/html; \
	else \
	  echo "browser check SKIPPED: no chromium on PATH (Debian: apt-get install chromium)"; \
	fi

.PHONY: browser-check
browser-check: book
	$(BROWSER_CHECK)

# Two test processes (pytest-xdist), one per core: each test is independent of the others.
unit: $(STAMP)
	$(AGG) $(PY) -m pytest tests -q -p no:cacheprovider -n 2

# Strict nbval: every text output (stdout, stderr, text/plain, html, svg) must match the
# committed one, after book/sanitize.cfg blanks truly volatile text. Only the notebooks
# listed are collected (not tests/, not book/_build).
nbval: $(STAMP)
	@test -n "$(NOTEBOOKS)" || { echo "error: no notebooks in book/" >&2; exit 1; }
	$(NBVAL) $(NOTEBOOKS)

# Re-run every chapter in place, one after another, in order. The second nbconvert pass
# merges each cell's stream messages and resolves \r (nbconvert runs that preprocessor
# *before* execution, so it cannot be done in the same pass): a tqdm bar is then stored,
# and shown in the book, as its final state instead of one line per update.
execute: $(STAMP)
	@test -n "$(NOTEBOOKS)" || { echo "error: no notebooks in book/" >&2; exit 1; }
	@for nb in $(NOTEBOOKS); do \
	  echo "== executing $$nb"; \
	  $(BIN)/jupyter nbconvert --to notebook --execute --inplace \
	    --ExecutePreprocessor.timeout=-1 "$$nb" || exit 1; \
	  $(BIN)/jupyter nbconvert --to notebook --inplace --coalesce-streams "$$nb" || exit 1; \
	done

# JupyterLab refuses to start as root unless told to (containers and cloud notebooks run
# as root), and with no display there is no browser to open: it then prints the URL with
# its token instead. LAB_ARGS passes further options through, e.g.
#   make lab LAB_ARGS="--port=8890 --ip=0.0.0.0"
# JUPYTER_PREFER_ENV_PATH=1 makes the venv's kernelspec win over one in ~/.local, so the
# kernel is the venv's Python and inherits the pinned environment exported above.
LAB_ARGS ?=
LAB_ROOT := $(if $(filter 0,$(shell id -u)),--allow-root)
LAB_BROWSER := $(if $(DISPLAY)$(WAYLAND_DISPLAY)$(filter Darwin,$(shell uname -s)),,--no-browser)

lab: $(STAMP)
	cd book && JUPYTER_PREFER_ENV_PATH=1 $(BIN)/jupyter lab $(LAB_ROOT) $(LAB_BROWSER) $(LAB_ARGS)

bench: $(STAMP)
	$(AGG) $(PY) -m bench

# How the physical patrol's defaults were chosen: each variant (one change from the defaults)
# trained on seeds 0, 1 and 2 and scored on the development patrols, never the evaluation ones.
# VARIANTS=all DEV_OUT=book/data/dev_scores.json rewrites the record chapter 9 prints and checks.
VARIANTS ?= default
DEV_OUT ?= dev_scores.json
dev-scores: $(STAMP)
	$(AGG) $(PY) tools/dev_scores.py $(VARIANTS) --out $(DEV_OUT)

# Mutation testing (not part of `make test`): mutmut (the dev extra, pinned in pyproject.toml)
# mutates the functions below one change at a time and runs the unit tests that cover each
# ([tool.mutmut] in pyproject.toml); a mutant no test fails on "survives". The report lists
# every survivor; tests/MUTATION.md explains the ones that are left, and why.
MUTATE_FUNCS := \
	'patrolbook.reward.x_reward__*' 'patrolbook.reward.x_oracle_speed__*' \
	'patrolbook.reward.x_new_fraction__*' 'patrolbook.reward.x_entropy__*' \
	'patrolbook.ddpg.xǁOUNoiseǁ__call____*' 'patrolbook.ddpg.xǁOUNoiseǁstationary_var__*' \
	'patrolbook.ddpg.xǁGaussianNoiseǁ__call____*' 'patrolbook.ddpg.x_explore__*' \
	'patrolbook.ddpg.x_critic_loss__*' 'patrolbook.ddpg.x_actor_loss__*' \
	'patrolbook.ddpg.x_soft_update__*' 'patrolbook.ddpg.xǁReplayBufferǁadd__*' \
	'patrolbook.ddpg.xǁReplayBufferǁsample__*' \
	'patrolbook.train.x__train__*' 'patrolbook.train.x_make_noise__*' \
	'patrolbook.train.x_validate__*' 'patrolbook.baselines.x_actor_policy__*' \
	'patrolbook.train.x_learning_progress__*' 'patrolbook.train.x_noise_sigma__*' \
	'patrolbook.train.x_lr_factor__*' 'patrolbook.train.x_make_optimizers__*' \
	'patrolbook.train.x__set_lr__*' 'patrolbook.train.x_update__*' 'patrolbook.train.x__show__*' \
	'patrolbook.gradcam.core.x__gradcam_chunk__*' 'patrolbook.gradcam.core.x_gradcam__*' \
	'patrolbook.gradcam.core.x_speed_up__*' 'patrolbook.gradcam.core.x_slow_down__*'

mutate: $(STAMP)
	$(PY) -m pip install $(PIP_FLAGS) --no-build-isolation -e '.[dev]'
	$(PY) -m pip check
	rm -rf mutants
	$(AGG) OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 PATROLBOOK_THREADS=1 $(BIN)/mutmut run $(MUTATE_FUNCS) > mutants.log 2>&1 || { tail -c 2000 mutants.log; exit 1; }
	$(BIN)/mutmut results | grep -E ': (survived|no tests|suspicious|timeout|segfault)' \
	  | tee mutants-survivors.txt || true
	@echo "not killed: $$(grep -c . mutants-survivors.txt || true) (mutants-survivors.txt);" \
	  "survived: $$(grep -c ': survived' mutants-survivors.txt || true)"

clean:
	rm -rf book/_build $(VENV) .pytest_cache .hypothesis .cache mutants mutants.log mutants-survivors.txt
	find . -path ./.git -prune -o \( -name __pycache__ -o -name .pytest_cache -o -name '*.egg-info' \) -type d -print0 \
	  | xargs -0 rm -rf
