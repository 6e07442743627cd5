# flockctl — make verbs. `make train` and `make test` create .venv on first use.
VENV   ?= .venv
PY     := $(VENV)/bin/python
PIP    := $(VENV)/bin/pip
STAMP  := $(VENV)/.installed

.PHONY: setup warm train audit study study-worlds study-swarm test test-fast test-slow lint format type bench bench-train \
	bench-study bench-busy clean

setup: $(STAMP)

# torch is pinned and installed first: the CPU build of 2.13.0 is available locally,
# an unpinned torch would pull a multi-GB CUDA build.
# --no-compile: pip would byte-compile every module of every package (nearly two thirds of
# the install's time, torch and ray alone thousands of files); Python compiles what is imported
# on first import instead, and writes it beside the source for the next process, which the
# make targets allow even where PYTHONDONTWRITEBYTECODE is set.
unexport PYTHONDONTWRITEBYTECODE

$(STAMP): pyproject.toml
	python3 -m venv $(VENV)
	$(PIP) install --quiet --upgrade pip
	$(PIP) install --quiet --no-compile torch==2.13.0
	$(PIP) install --quiet --no-compile -e '.[dev]'
	touch $(STAMP)

# The simulator's kernels, compiled in two processes (a few seconds once they are cached;
# the first time about a minute and a quarter, against two minutes in the first command).
warm: $(STAMP)
	@$(PY) -m flockctl.warm

# The main job: train the default experiment (shared PPO under the delivery reward).
train: warm
	$(VENV)/bin/flockctl train

audit: $(STAMP)
	$(VENV)/bin/flockctl reward audit

# The README's studies: train, tune and pair every trial, then report across training seeds.
# Each report lands in its study folder's report/ (the newest study of that experiment).
newest = $$(ls -d runs/*_$(1)_sweep | tail -1)

study: $(STAMP)
	$(VENV)/bin/flockctl sweep conf/study/headline.yaml
	$(VENV)/bin/flockctl report $(call newest,study-headline) --eval-n 3,5,9,25,50

study-worlds: $(STAMP)
	$(VENV)/bin/flockctl sweep conf/study/worlds.yaml
	$(VENV)/bin/flockctl sweep conf/study/windy.yaml
	$(VENV)/bin/flockctl report $(call newest,study-worlds) $(call newest,study-windy)

# The scaling study: shared PPO trained at N = 9 in the swarm world, flown at 100 to 10^4
# drones beside gains re-tuned there (a smaller tune where an episode is 10^4 drones).
SMALL_TUNE = --eval-set baseline.tune_budget=128 --eval-set baseline.tune_population=16 \
	--eval-set baseline.tune_seeds=8
LARGE_TUNE = --eval-set baseline.tune_budget=24 --eval-set baseline.tune_population=8 \
	--eval-set baseline.tune_seeds=2
study-swarm: $(STAMP)
	$(VENV)/bin/flockctl sweep conf/study/swarm.yaml
	$(VENV)/bin/flockctl report $(call newest,study-swarm) --eval-n 100,1000 $(SMALL_TUNE) \
		--out $(call newest,study-swarm)/report-n1000
	$(VENV)/bin/flockctl report $(call newest,study-swarm) --eval-n 10000 $(LARGE_TUNE) \
		--out $(call newest,study-swarm)/report-n10000

# What CI runs: lint, types and the kernels' compilation side by side, then the tests (the
# e2e ones included, the slow ones not).
# pytest exits 5 when it collects nothing; say so instead of failing with a bare code.
# The tests run on both cores (pytest-xdist, TEST_WORKERS of them); `make test TEST_WORKERS=0`
# runs them in this process.
TEST_WORKERS ?= 2

test: $(STAMP)
	@$(MAKE) --no-print-directory -j3 lint type warm
	@$(PY) -m pytest -q -n $(TEST_WORKERS) --dist worksteal; rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "error: pytest collected no tests" >&2; fi; exit $$rc

# The tests without the end-to-end runs of the CLI (marked e2e) or the slow ones, and no lint:
# what to run between edits.
test-fast: $(STAMP)
	@$(PY) -m pytest -q -n $(TEST_WORKERS) --dist worksteal -m "not slow and not e2e"; rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "error: pytest collected no tests" >&2; fi; exit $$rc

test-slow: $(STAMP)
	@$(PY) -m pytest -q -m slow; rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "error: pytest collected no slow tests" >&2; fi; exit $$rc

lint: $(STAMP)
	$(VENV)/bin/ruff check flockctl tests benchmarks
	$(VENV)/bin/ruff format --check flockctl tests benchmarks

format: $(STAMP)
	$(VENV)/bin/ruff format flockctl tests benchmarks
	$(VENV)/bin/ruff check --fix flockctl tests benchmarks

type: $(STAMP)
	$(VENV)/bin/mypy

bench: $(STAMP)
	$(PY) benchmarks/sim_throughput.py

bench-train: $(STAMP)
	$(PY) benchmarks/train_throughput.py

bench-study: $(STAMP)
	$(PY) benchmarks/study_throughput.py

# train, evaluate and step with the other core idle and busy (a spinning process).
bench-busy: $(STAMP)
	$(PY) benchmarks/busy.py

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
