"""Threads that degrade gracefully when the cores are busy: the policy of the ``remus`` command.

torch, numpy's BLAS and numba start one worker thread per core, and OpenMP's workers spin while
they wait for work. On an idle machine that is fastest. When other processes already keep the
cores busy, the spinning threads of a parallel region and the other processes take turns on the
same cores: every parallel step waits for its slowest thread, and a run can take ten times as
long instead of twice. So, once per ``remus`` process, before torch is imported
(:func:`configure`, called by :func:`remus_app.cli.main` when it runs as the program):

- ``OMP_WAIT_POLICY=PASSIVE``: waiting OpenMP workers sleep instead of spinning, in this
  process and in every child it starts (the study's jobs, Ray workers). This costs nothing
  measurable on an idle machine and removes the spinning on a busy one.
- When the 1-minute load average says the cores are taken (at least ``cores - 0.5`` runnable
  processes before this one starts), one thread: ``OMP_NUM_THREADS=1`` and ``MKL_NUM_THREADS=1``
  (torch's intra-op threads, numpy's BLAS) and ``NUMBA_NUM_THREADS=1`` (the vector env's
  kernels), also inherited by children. A single-threaded job then runs at the share of a core
  it gets, with no thread waiting for another.

What overrides it, most specific first:

- an explicit thread count: ``remus reproduce --threads N`` and ``remus sweep --cpus-per-trial``
  call ``torch.set_num_threads`` themselves (the study's default, cores / jobs, is part of each
  unit's fingerprint and does not follow the load, so that ``--resume`` reuses results); in your
  own code, ``torch.set_num_threads(n)``;
- any of the variables above already set in the environment (each is left as it is);
- ``REMUS_THREADS``: ``auto`` (the default: the policy above), ``all`` (never reduce the
  threads; the wait policy is still passive) or a whole number N >= 1 (N threads whatever the
  load).

The load average lags by about a minute: just after another heavy job ends, a command may still
start with one thread. Thread counts change the order of floating-point reductions, so a model trained with one thread
can differ from one trained with two in the last digits.
"""

from __future__ import annotations

import os
from typing import Mapping, MutableMapping

#: the variable that chooses the policy
ENV = "REMUS_THREADS"
#: the thread-count variables set together
THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")


def cores() -> int:
    """The CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        return os.cpu_count() or 1


def busy(load: "float | None" = None, cpus: "int | None" = None) -> bool:
    """Whether the cores are taken: a 1-minute load average of at least ``cpus - 0.5``.

    :param load: the load average (default: ``os.getloadavg()[0]``; unknown: not busy)
    :param cpus: the cores (default :func:`cores`)
    """
    if load is None:
        try:
            load = os.getloadavg()[0]
        except (AttributeError, OSError):
            return False
    cpus = cores() if cpus is None else cpus
    return cpus > 1 and load >= cpus - 0.5


def policy(environ: "Mapping[str, str]", load: "float | None" = None, cpus: "int | None" = None) -> dict[str, str]:
    """The variables :func:`configure` sets: only those not already in ``environ``.

    :param environ: the environment (``os.environ``)
    :param load: the 1-minute load average (default: the machine's)
    :param cpus: the cores (default :func:`cores`)
    :raises ValueError: for a ``REMUS_THREADS`` that is not ``auto``, ``all`` or a whole number >= 1
    """
    choice = environ.get(ENV, "auto").strip().lower() or "auto"
    if choice in ("auto", "all"):
        threads = 1 if choice == "auto" and busy(load, cpus) else None
    else:
        try:
            threads = int(choice)
        except ValueError:
            threads = 0
        if threads < 1:
            raise ValueError(f"{ENV} must be auto, all or a whole number >= 1, got {environ[ENV]!r}")
    out = {"OMP_WAIT_POLICY": "PASSIVE"}
    if threads is not None:
        out.update(dict.fromkeys(THREAD_VARIABLES, str(threads)))
    return {k: v for k, v in out.items() if k not in environ}


def configure(environ: "MutableMapping[str, str] | None" = None, load: "float | None" = None,
              cpus: "int | None" = None) -> dict[str, str]:
    """Apply :func:`policy` to ``environ`` (default ``os.environ``); returns what it set. Call it
    before torch and numba are imported: they read these variables once, at start-up.

    :param environ: the environment to change
    :param load: the 1-minute load average (default: the machine's)
    :param cpus: the cores (default :func:`cores`)
    :raises ValueError: for a bad ``REMUS_THREADS``
    """
    environ = os.environ if environ is None else environ
    chosen = policy(environ, load, cpus)
    environ.update(chosen)
    if "OMP_NUM_THREADS" in chosen:
        limit_loaded(int(chosen["OMP_NUM_THREADS"]))
    return chosen


def limit_loaded(threads: int) -> None:
    """Hold the libraries this process has already loaded to ``threads``: numba's parallel
    kernels (``numba.set_num_threads``), numpy's BLAS (threadpoolctl, when installed) and torch.
    The ``remus`` command imports numba and numpy before it can read its options, so the
    environment variables alone reach only torch and the child processes.

    :param threads: the thread count, >= 1
    """
    import sys

    numba = sys.modules.get("numba")
    if numba is not None:
        numba.set_num_threads(max(1, min(threads, numba.config.NUMBA_NUM_THREADS)))
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # the learn extra is not installed: numpy's BLAS keeps its threads
        pass
    else:
        threadpool_limits(limits=threads)
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(threads)
