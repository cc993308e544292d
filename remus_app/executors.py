"""The ways ``remus reproduce`` runs its units: on this machine, or as Ray tasks on a cluster.

Both executors run every unit through the very same :func:`remus_app.units.run_unit`, so a unit's
folder, its ``result.json`` (fingerprint, artefact checksums) and its numbers do not depend on
where it ran: a study started with one executor resumes with the other (same thread count, same
fingerprints), and ``results.json`` is assembled on the driver from the folders either way.

- **local** (:class:`LocalExecutor`, the default): the units one after another in this process
  (``jobs=1``), or in a pool of ``jobs`` spawned processes; exactly the loop and pool
  :func:`remus_app.study.run_study` always had. Default threads per unit: this machine's cores
  divided by ``jobs``.
- **ray** (:class:`RayExecutor`): each unit one Ray task (``ray.remote``), submitted the most
  expensive first, with resources per unit: ``num_cpus`` = the unit's thread count and
  ``memory`` = :func:`unit_memory` (a conservative estimate) or the ``unit_memory`` given
  (``--unit-memory``); ``max_retries`` = :data:`MAX_RETRIES`, so a unit whose worker process died
  (killed, out of memory, node lost) is run again by Ray; its half-built staging folder is
  removed by ``run_unit`` on the retry, and a finished unit is never touched. A unit's own Python
  error is not retried: ``run_unit`` records it in its ``result.json`` (the report marks it;
  ``--resume`` retries it), as with the local executor. A unit whose retries are all spent is
  logged and left without a new result (the report says "missing"; ``--resume`` reruns it); the
  other units go on. Progress: one tqdm bar per stage, advanced as ``ray.wait`` returns tasks.

Decisions:

- **Connection**: with ``address`` (``--address``: ``host:port`` of the cluster's head,
  ``auto``, or ``ray://host:port``) ``ray.init(address=...)`` joins that cluster (a ``host:port``
  is first checked with a plain TCP connect, so an unreachable one is a one-line error within
  :data:`CONNECT_TIMEOUT` seconds, not Ray's minutes of retrying); without it a local cluster is
  started (``ray.init(include_dashboard=False)``, every core of this machine). A driver that is
  already connected (``ray.is_initialized()``, e.g. a notebook or a test) keeps its connection
  (a different ``address`` is then only noted in the log).
  At the end the executor calls ``ray.shutdown()`` only if it called ``ray.init``: that stops a
  cluster it started and merely disconnects from one it joined. Interrupted (Ctrl-C, an error),
  it cancels its tasks still in flight; their units are left as after a crash (the next start
  recovers their folders).
- **The thread count is decided on the worker**, not by the driver's machine: the task calls
  ``run_unit(unit, out, threads=None)``, which sets torch's threads to the unit's own count, the
  one its fingerprint holds, and Ray has reserved exactly that many CPUs for it
  (``num_cpus=unit.threads``; :func:`_ray_unit` checks that the CPUs Ray assigned agree). The
  default count comes from the cluster, not from the driver: the CPUs of the smallest node that
  has any, divided by ``jobs`` (``--jobs N`` with Ray thus means N units per node at once, as it
  means N units on one machine locally); on a local cluster of this machine that is the local
  executor's default, so both give the same fingerprints and the same numbers.
- **Shared folder**: the workers read the records and write the unit folders at the driver's
  absolute paths, so every node must see the output folder at the same path (one machine, or a
  shared file system) and have the same remus100-gym installed.
- **Resources no node has** (``--threads`` above every node's CPUs, ``--unit-memory`` above every
  node's memory) are an :class:`ExecutorError` before anything runs, never a task that waits
  forever; an *estimate* above the largest node's memory is lowered to it.
- Ray is imported only when the Ray executor is opened (``remus --help`` stays fast; a base
  install without Ray gets the one-line install hint of :func:`remus_app.requires.require`).
"""

from __future__ import annotations

import dataclasses
import os
import socket
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterator, Protocol, Sequence

from remus_env.dataset import load_dataset
from surrogates import registry

from .requires import require
from .units import Unit, _bar, run_unit, unit_cost

#: the executors of ``remus reproduce --executor``
EXECUTORS = ("local", "ray")
#: how often Ray reruns a unit whose worker died before giving it up
MAX_RETRIES = 3
#: seconds to wait for a TCP connection to ``--address host:port``
CONNECT_TIMEOUT = 10.0
#: the memory estimate of a unit: a worker with torch and a small model (measured peak RSS 0.45 to
#: 0.65 GB on 240..2000 s records), plus the kind's float64 (N x N) matrices
#: (:attr:`surrogates.registry.Cost.matrices`)
BASE_MEMORY = 600 * 2**20

#: a unit finished (or was given up): ``done(unit, stage)``
Done = Callable[[Unit, str], None]


class ExecutorError(RuntimeError):
    """The executor cannot start: no Ray cluster at the address, or resources no node has."""


class Executor(Protocol):
    """What :func:`run_units` needs of an executor."""

    #: ``"local"`` or ``"ray"``
    name: str
    #: the CPUs the study's time estimate shares the units over
    cores: int

    def default_threads(self) -> int:
        """Torch threads per unit when ``--threads`` is not given."""
        ...

    def describe(self, threads: int) -> str:
        """Where the units run, for the study's first log line."""
        ...

    def run(self, units: Sequence[tuple[Unit, str]], out: Path, threads: int, done: Done) -> None:
        """Run every ``(unit, stage)`` (in the order given, the most expensive first) into ``out``
        with ``threads`` torch threads each, calling ``done`` as each finishes."""
        ...


# --------------------------------------------------------------------------- local
class LocalExecutor:
    """Units on this machine: in this process (``jobs=1``) or a spawned process pool.

    :param jobs: units at once
    """

    name = "local"

    def __init__(self, jobs: int = 1) -> None:
        if jobs < 1:
            raise ValueError(f"jobs must be at least 1, got {jobs}")
        self.jobs = int(jobs)
        self.cores = os.cpu_count() or 1

    def default_threads(self) -> int:
        return max(1, self.cores // self.jobs)

    def describe(self, threads: int) -> str:
        return f"{self.jobs} job(s) x {threads} thread(s) on {self.cores} cores"

    def run(self, units: Sequence[tuple[Unit, str]], out: Path, threads: int, done: Done) -> None:
        if self.jobs <= 1:
            for u, stage in units:
                run_unit(u, str(out), threads)
                done(u, stage)
            return
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed

        with ProcessPoolExecutor(max_workers=self.jobs, mp_context=mp.get_context("spawn")) as pool:
            futures = {pool.submit(run_unit, u, str(out), threads): (u, stage) for u, stage in units}
            for f in as_completed(futures):
                f.result()
                done(*futures[f])


# --------------------------------------------------------------------------- ray
def unit_memory(unit: Unit) -> int:
    """A conservative estimate of ``unit``'s peak memory [bytes] (the Ray ``memory`` resource):
    :data:`BASE_MEMORY`, plus the kind's :attr:`surrogates.registry.Cost.matrices` float64
    matrices of side N = training samples x outputs (the GPs: the coupled kernel of the MOGP;
    the independent GP's matrices are smaller, so this over-asks for it).

    :param unit: the unit
    """
    extra = 0
    matrices = registry.get(unit.model).cost.matrices
    if matrices:
        ds = load_dataset(unit.path)
        n = int(len(ds) * unit.train_fraction) * len(ds.output_columns)
        extra = matrices * 8 * n * n
    return BASE_MEMORY + extra


def _ray_unit(unit: Unit, out: str) -> "str | None":
    """The Ray task: :func:`~remus_app.units.run_unit` with the unit's own thread count (decided
    here, on the worker); returns the unit's error, or None."""
    import ray

    cpus = ray.get_runtime_context().get_assigned_resources().get("CPU")
    if cpus is not None and int(round(cpus)) != unit.threads:  # cannot happen: num_cpus=unit.threads
        raise RuntimeError(f"Ray gave {cpus} CPUs to a unit of {unit.threads} threads")
    result = run_unit(unit, out, None)
    return result.get("error")


class RayExecutor:
    """Units as Ray tasks; use it as a context manager (connects, then disconnects or stops).

    :param address: the cluster (``host:port``, ``auto``, ``ray://...``); None: start a local one
    :param jobs: units per node at once, through :meth:`default_threads`
    :param memory: the ``memory`` resource of every unit [bytes]; None: :func:`unit_memory`
    :param log: where the executor's messages go
    :param max_retries: Ray's reruns of a unit whose worker died
    """

    name = "ray"

    def __init__(self, address: "str | None" = None, jobs: int = 1, memory: "int | None" = None,
                 log: Callable[[str], None] = print, max_retries: int = MAX_RETRIES) -> None:
        if jobs < 1:
            raise ValueError(f"jobs must be at least 1, got {jobs}")
        if memory is not None and memory <= 0:
            raise ValueError(f"the memory per unit must be positive, got {memory} bytes")
        if address is not None and not str(address).strip():
            raise ValueError("the Ray address is empty")
        self.address = address
        self.jobs = int(jobs)
        self.memory = memory
        self.log = log
        self.max_retries = int(max_retries)
        self.cores = 0
        self._ray: Any = None
        self._started = False
        self._nodes: list[dict[str, float]] = []

    def __enter__(self) -> "RayExecutor":
        ray = require("ray", "remus reproduce")
        if not ray.is_initialized():
            if self.address:
                _check_reachable(self.address)
                try:
                    ray.init(address=self.address)
                except (ConnectionError, RuntimeError) as e:
                    raise ExecutorError(f"cannot connect to the Ray cluster at {self.address}: "
                                        f"{str(e).splitlines()[0] if str(e) else type(e).__name__}") from None
            else:
                ray.init(include_dashboard=False)
            self._started = True
        elif self.address and self.address != "auto":
            current = ray.get_runtime_context().gcs_address
            if current != self.address:
                self.log(f"remus reproduce: this process is already connected to the Ray cluster at {current}; "
                         f"running there, not at {self.address}")
        self._ray = ray
        self._nodes = [n["Resources"] for n in ray.nodes() if n.get("Alive") and n["Resources"].get("CPU", 0) >= 1]
        if not self._nodes:
            self.close()
            raise ExecutorError("the Ray cluster has no node with a CPU")
        self.cores = int(sum(n["CPU"] for n in self._nodes))
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """``ray.shutdown()`` if this executor called ``ray.init`` (stops a cluster it started)."""
        if self._started and self._ray is not None:
            self._ray.shutdown()
        self._started = False

    def default_threads(self) -> int:
        return max(1, int(min(n["CPU"] for n in self._nodes)) // self.jobs)

    def describe(self, threads: int) -> str:
        return (f"Ray tasks of {threads} CPU(s) each on {len(self._nodes)} node(s) with {self.cores} CPUs"
                + ("" if self.address is None else f" at {self.address}"))

    def memory_for(self, unit: Unit) -> int:
        """The ``memory`` resource of ``unit`` [bytes]: the given one, else :func:`unit_memory`
        lowered to the largest node's memory."""
        largest = int(max(n.get("memory", 0) for n in self._nodes))
        if self.memory is not None:
            if self.memory > largest:
                raise ExecutorError(f"--unit-memory {self.memory / 2**30:.3g} GiB is more than any Ray node has "
                                    f"(largest {largest / 2**30:.3g} GiB)")
            return int(self.memory)
        return min(unit_memory(unit), largest)

    def run(self, units: Sequence[tuple[Unit, str]], out: Path, threads: int, done: Done) -> None:
        ray = self._ray
        if ray is None:
            raise RuntimeError("RayExecutor.run outside its with-block")
        most = max(n["CPU"] for n in self._nodes)
        wide = sorted({u.threads for u, _ in units if u.threads > most})
        if wide:
            raise ExecutorError(f"--threads {wide[0]}: no Ray node has that many CPUs (largest {int(most)})")
        task = ray.remote(_ray_unit)
        where = str(Path(out).resolve())
        pending: dict[Any, tuple[Unit, str]] = {}
        try:
            for u, stage in units:
                shipped = dataclasses.replace(u, path=str(Path(u.path).resolve()))
                ref = task.options(num_cpus=u.threads, memory=self.memory_for(u), max_retries=self.max_retries,
                                   retry_exceptions=False, name=f"remus unit {u.folder}").remote(shipped, where)
                pending[ref] = (u, stage)
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1)
                for ref in ready:
                    u, stage = pending.pop(ref)
                    try:
                        ray.get(ref)
                    except ray.exceptions.RayError as e:  # its worker died more than max_retries times
                        first = (str(e).strip().splitlines() or [type(e).__name__])[0]
                        self.log(f"remus reproduce: {u.folder} given up after {self.max_retries} Ray retries "
                                 f"({type(e).__name__}: {first}); rerun with --resume")
                    done(u, stage)
        finally:
            for ref in pending:  # interrupted: no orphan task goes on writing into the study
                ray.cancel(ref, force=True)


def _check_reachable(address: str) -> None:
    """A ``host:port`` address must accept a TCP connection within :data:`CONNECT_TIMEOUT`."""
    if address == "auto" or "://" in address:
        return
    host, sep, port = address.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise ExecutorError(f"the Ray address {address!r} is not host:port, auto or ray://host:port")
    try:
        socket.create_connection((host, int(port)), timeout=CONNECT_TIMEOUT).close()
    except OSError as e:
        raise ExecutorError(f"cannot reach the Ray cluster at {address}: {e.strerror or e}") from None


# --------------------------------------------------------------------------- both
@contextmanager
def open_executor(name: str = "local", jobs: int = 1, address: "str | None" = None,
                  memory: "int | None" = None, log: Callable[[str], None] = print) -> Iterator[Executor]:
    """The executor ``name``, open for the block (Ray: connected, then shut down or disconnected).

    :param name: ``"local"`` or ``"ray"``
    :param jobs: local: units at once; Ray: units per node (the default threads: node CPUs / jobs)
    :param address: Ray only: the cluster to join (default: start a local one)
    :param memory: Ray only: the ``memory`` resource per unit [bytes] (default :func:`unit_memory`)
    :param log: where messages go
    """
    if name not in EXECUTORS:
        raise ValueError(f"unknown executor {name!r}; known: {', '.join(EXECUTORS)}")
    if name == "local":
        if address is not None or memory is not None:
            raise ValueError("address and memory are for the ray executor only")
        yield LocalExecutor(jobs)
        return
    with RayExecutor(address, jobs, memory, log) as ex:
        yield ex


def run_units(executor: Executor, stages: dict[str, list[Unit]], out: Path, threads: int, progress: bool) -> None:
    """Run every unit of ``stages`` on ``executor``, the most expensive first (so that parallel
    jobs finish together), with one progress bar per stage.

    :param executor: where they run (:func:`open_executor`)
    :param stages: ``{stage: units}``
    :param out: the study folder
    :param threads: torch threads per unit (the count the units' fingerprints hold)
    :param progress: show the bars
    """
    units = sorted(((u, stage) for stage, us in stages.items() for u in us), key=lambda x: -unit_cost(x[0]))
    if not units:
        return
    bars = {stage: _bar(len(us), stage, "unit", progress, position)
            for position, (stage, us) in enumerate(stages.items()) if us}

    def done(unit: Unit, stage: str) -> None:
        bars[stage].set_postfix_str(f"{unit.dataset}/{unit.model}")
        bars[stage].update(1)

    try:
        executor.run(units, out, threads, done)
    finally:
        for bar in bars.values():
            bar.close()
