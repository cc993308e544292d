# remus100-gym: the two front-door commands.
#   make test   create/update .venv, install everything, run the fast test suite
#   make demo   create/update .venv, run the demo: manoeuvre + collect + train MOGP + free-run (demo-out/)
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

# demo: simulator manoeuvre, then the paper's experiment 4 collected, a multi-output GP trained
# on its first half and free-run over the whole record (about 3-4 minutes on 2 cores)
demo: $(STAMP)
	MPLBACKEND=Agg $(PY) examples/open_loop_manoeuvre.py --out $(DEMO_OUT)
	$(VENV)/bin/remus collect --experiment 4 --out $(DEMO_OUT)/data --quiet
	$(VENV)/bin/remus train --model mogp --restarts 1 --data $(DEMO_OUT)/data/exp4_chirp_ramp_all.npz --out $(DEMO_OUT)/mogp
	$(VENV)/bin/remus evaluate --model $(DEMO_OUT)/mogp --data $(DEMO_OUT)/data/exp4_chirp_ramp_all.npz --propagation taylor --out $(DEMO_OUT)/evaluation
	@echo "demo: results in $(DEMO_OUT)/ (open_loop_manoeuvre.png, data/, mogp/, evaluation/metrics.json and figures)"

bench: $(STAMP)
	$(PY) benchmarks/bench_env.py

clean:
	rm -rf $(VENV) $(DEMO_OUT) .pytest_cache
