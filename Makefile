# remus100-gym: the two front-door commands.
#   make test   create/update .venv, install everything, lint (ruff), type-check (mypy), build the docs
#               strictly (warnings are errors), run the fast test suite
#   make docs   create/update .venv, build the documentation site into site/ (offline)
#   make demo   create/update .venv, run the demo: a simulator manoeuvre, then `remus reproduce --quick`
#               (the seed paper's study, reduced) into a fresh demo-out/
# torch is installed first, pinned to 2.13.0, so that pip takes the CPU build on these
# machines instead of pulling a multi-GB CUDA build through stable-baselines3.

PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip
STAMP := $(VENV)/.installed-stamp
DEMO_OUT ?= demo-out

# the packages that ruff and mypy check
PACKAGES := remus_env surrogates remus_io remus_control remus_app
# lint and type-check tools, pinned so that a new release cannot turn CI red by itself
LINT_TOOLS := ruff==0.17.7 mypy==2.4.1

.PHONY: test test-slow lint docs docs-strict demo bench venv clean

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PIP) install --quiet --upgrade pip

$(STAMP): pyproject.toml Makefile | $(PY)
	$(PIP) install --quiet torch==2.13.0
	$(PIP) install --quiet -e ".[test,docs]" $(LINT_TOOLS)
	@touch $(STAMP)

venv: $(STAMP)

lint: $(STAMP)
	$(VENV)/bin/ruff check $(PACKAGES) benchmarks studies examples tests
	$(VENV)/bin/mypy $(PACKAGES)

# the site from docs/ and the docstrings (mkdocs.yml); no network needed once installed
docs: $(STAMP)
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build

docs-strict: $(STAMP)
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict --site-dir $(VENV)/site-strict

test: lint docs-strict
	$(PY) -m pytest -q

test-slow: $(STAMP)
	$(PY) -m pytest -q -m slow

# demo: a simulator manoeuvre, then the seed paper's study in its quick form (experiments 4 and 8
# on 1000 s records, 5 models, the 400/700/1000 s sensitivity points: collect, train, free-run,
# report), about 3 minutes on 2 cores. demo-out/ is recreated each time.
demo: $(STAMP)
	rm -rf $(DEMO_OUT)
	MPLBACKEND=Agg $(PY) examples/open_loop_manoeuvre.py --out $(DEMO_OUT)
	MPLBACKEND=Agg $(VENV)/bin/remus reproduce --quick --out $(DEMO_OUT)/reproduce
	@echo "demo: report in $(DEMO_OUT)/reproduce/report.md (numbers: results.json, figures: figures/, runs/); manoeuvre: $(DEMO_OUT)/open_loop_manoeuvre.png"

# every benchmark, one after another, into bench-out/bench.json
bench: $(STAMP)
	MPLBACKEND=Agg $(VENV)/bin/remus bench --out bench-out

clean:
	rm -rf $(VENV) $(DEMO_OUT) bench-out site .pytest_cache
