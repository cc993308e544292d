"""What every fuzzing suite shares: the per-case bounds (a hard wall-clock alarm and an
address-space limit, so a hang or a runaway allocation fails the case instead of the machine),
the oracle's runner and the byte-level mutations of a file."""

from __future__ import annotations

import resource
import signal
import warnings
from typing import Any, Callable, TypeVar

from hypothesis import strategies as st

T = TypeVar("T")

#: hard wall-clock limit of one case [s] (a hang fails the case instead of blocking the suite)
CASE_SECONDS = 10.0
#: hypothesis's per-example deadline [ms] (generous: two shared cores)
DEADLINE_MS = 5000
#: how far a case may grow the process's address space [bytes] before allocations fail
MEMORY_HEADROOM = 3 * 2**30


class CaseTimeout(BaseException):
    """Raised by the alarm inside a case. A BaseException, so that no ``except Exception`` (nor the
    loaders' ``except OSError``: TimeoutError is an OSError) in the code under test swallows it."""


def _on_alarm(signum: int, frame: Any) -> None:
    raise CaseTimeout()


def bounded(fn: Callable[[], T], seconds: float = CASE_SECONDS) -> T:
    """Run ``fn()`` under a hard alarm and an address-space limit; a hang is an AssertionError."""
    previous = signal.signal(signal.SIGALRM, _on_alarm)
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    limit = _address_space() + MEMORY_HEADROOM
    if hard != resource.RLIM_INFINITY:
        limit = min(limit, hard)
    resource.setrlimit(resource.RLIMIT_AS, (limit, hard))
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        return fn()
    except CaseTimeout:
        raise AssertionError(f"hang: the case did not finish within {seconds} s") from None
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))
        signal.signal(signal.SIGALRM, previous)


def _address_space() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[0]) * resource.getpagesize()


def outcome(fn: Callable[[], T], allowed: tuple[type[BaseException], ...]) -> "T | None":
    """``fn()``'s result, or None when it raised one of the ``allowed`` (documented) errors; any
    other exception propagates (and fails the property with its type and traceback)."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return bounded(fn)
    except allowed:
        return None



# ----------------------------------------------------------------------------- generic mutations
def byte_mutations() -> st.SearchStrategy[list[tuple[Any, ...]]]:
    """Edits of a file's bytes: truncation, bit flips, overwritten ranges, appended garbage."""
    op = st.one_of(
        st.tuples(st.just("truncate"), st.floats(0.0, 1.0)),
        st.tuples(st.just("flip"), st.floats(0.0, 1.0, exclude_max=True), st.integers(0, 7)),
        st.tuples(st.just("overwrite"), st.floats(0.0, 1.0, exclude_max=True), st.binary(min_size=1, max_size=64)),
        st.tuples(st.just("append"), st.binary(min_size=1, max_size=64)),
        st.tuples(st.just("zero"), st.floats(0.0, 1.0, exclude_max=True), st.integers(1, 512)),
    )
    return st.lists(op, min_size=1, max_size=6)


def mutate_bytes(data: bytes, ops: list[tuple[Any, ...]]) -> bytes:
    b = bytearray(data)
    for o in ops:
        if o[0] == "truncate":
            del b[int(o[1] * len(b)):]
        elif not b and o[0] != "append":
            continue
        elif o[0] == "flip":
            b[int(o[1] * len(b))] ^= 1 << o[2]
        elif o[0] == "overwrite":
            i = int(o[1] * len(b))
            b[i:i + len(o[2])] = o[2]
        elif o[0] == "zero":
            i = int(o[1] * len(b))
            b[i:i + o[2]] = bytes(len(b[i:i + o[2]]))
        else:
            b += o[1]
    return bytes(b)
