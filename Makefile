# remus100-gym: the two front-door commands.
#   make test   create/update .venv, install everything, run the fast test suite
#   make demo   create/update .venv, run the simulator demo (writes demo-out/)
# torch is installed first, pinned to 2.13.0, so that pip takes the CPU build on these
# machines instead of pulling a multi-GB CUDA build through stable-baselines3.

PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip
STAMP := $(VENV)/.installed-stamp
DEMO_OUT ?= demo-out

.PHONY: test test-slow demo bench venv clean

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PIP) install --quiet --upgrade pip

$(STAMP): pyproject.toml | $(PY)
	$(PIP) install --quiet torch==2.13.0
	$(PIP) install --quiet -e ".[test]"
	@touch $(STAMP)

venv: $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -q

test-slow: $(STAMP)
	$(PY) -m pytest -q -m slow

demo: $(STAMP)
	MPLBACKEND=Agg $(PY) examples/open_loop_manoeuvre.py --out $(DEMO_OUT)
	@echo "demo: figure written to $(DEMO_OUT)/open_loop_manoeuvre.png"

bench: $(STAMP)
	$(PY) benchmarks/bench_env.py

clean:
	rm -rf $(VENV) $(DEMO_OUT) .pytest_cache
