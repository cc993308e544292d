"""Shared helpers of the tests (the one module beside ``conftest.py`` that tests import).

Reference implementations ("oracles") the MOGP tests compare the production code with; nothing
in the package uses them, they are the textbook routes that the fast code replaces:

- :func:`exact_nll_autograd`: the exact NLL with autograd through ``torch.linalg.cholesky``, the
  reference of the W-trick gradient of :func:`surrogates.exact_gp.exact_nll`
  (``docs/mogp-math.md`` sections 5.6, 12.5);
- :func:`sparse_nll_autograd`: the PITC / FITC NLL in the whitened Woodbury form with plain
  autograd through its Cholesky factors, the reference of the hand-derived gradient of
  :func:`surrogates.sparse_gp.sparse_nll` (section 8.2);
- :func:`block_code`: an exact ``"all"``-layout model predicting through the general block code
  of :class:`~surrogates.exact_gp.ExactInference` instead of the cached engine of
  :mod:`surrogates.exact_predictor` (which it is tested against), and :func:`block_code_mean`,
  that mean with autograd;
- :func:`tiny_config`: fast network configurations for the tests that train networks;
- :data:`TINY` / :data:`RAY_STUDY`: tiny study configurations;
- :func:`load_script`: a benchmark, study or example script loaded from its file as a module
  (what ``python benchmarks/NAME.py`` runs; the scripts import only installed packages);
- the fuzzing suites' per-case bounds (:func:`bounded`: a wall-clock alarm and an address-space
  limit), their oracle's runner (:func:`outcome`) and byte-level mutations of a file.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib.util
import math
import resource
import signal
import sys
import warnings
from pathlib import Path
from types import ModuleType
from typing import Any, Callable, Iterator, TypeVar

import torch
from hypothesis import strategies as st

from remus_app.study import StudyConfig
from surrogates import kernels, sparse_gp
from surrogates.exact_gp import ExactInference
from surrogates.kernels import Hyper
from surrogates.linalg import robust_cholesky
from surrogates.mogp import MOGP
from surrogates.rnn import GRUConfig, RNN1Config, RNN2Config
from surrogates.rnn_lm import LMConfig

LOG_2PI = math.log(2.0 * math.pi)


# ----------------------------------------------------------------------------- likelihoods
def exact_nll_autograd(m: MOGP, h: Hyper, coupled: bool, live_jitter: bool = False) -> torch.Tensor:
    """NLL by the textbook route, autograd through torch.linalg.cholesky. The model adds a relative
    jitter 1e-8 mean(diag K_y) (per output when uncoupled): held constant (as the W trick does) or,
    with ``live_jitter``, differentiated too (what finite differences of the NLL value see)."""
    X, y = m.data.X, m.data.y
    comps = kernels.components(h, coupled)
    K = kernels.assemble(kernels.cross_blocks(X, X, comps))
    Ky = K + torch.diag(h.noise.repeat_interleave(X.shape[1]))
    N = X.shape[1]
    diag = Ky.diagonal()
    if coupled:
        jit = (1e-8 * diag.mean()).expand(diag.shape[0])
    else:
        jit = torch.cat([(1e-8 * diag[d * N:(d + 1) * N].mean()).expand(N) for d in range(m.data.D)])
    Ky = Ky + torch.diag(jit if live_jitter else jit.detach())
    L = torch.linalg.cholesky(Ky)
    alpha = torch.cholesky_solve(y[:, None], L)[:, 0]
    return 0.5 * y @ alpha + torch.log(L.diagonal()).sum() + 0.5 * y.numel() * LOG_2PI


def differentiable_cholesky(K: torch.Tensor, name: str) -> torch.Tensor:
    """chol(K + jitter I) with the jitter found by :func:`~surrogates.linalg.robust_cholesky`;
    differentiable (plain torch Cholesky) when ``K`` requires grad."""
    L, jitter = robust_cholesky(K.detach().clone(), name=name)
    if not K.requires_grad:
        return L
    return torch.linalg.cholesky(K + jitter * torch.eye(K.shape[-1], dtype=K.dtype))


def sparse_nll_autograd(m: MOGP, h: Hyper) -> torch.Tensor:
    """PITC/FITC negative log marginal likelihood (Woodbury form, section 8.2) of a sparse model
    at ``h``, plain autograd (the jitters held constant).

    Sigma' = Lambda = bd(K_ff - Q_ff) + Sigma (PITC: the output blocks, FITC: the diagonal),
    V = L_uu^-1 K_uf and B = I + V Sigma'^-1 V^T (= L_uu^-1 A L_uu^-T):
    log|K~| = log|Sigma'| + log|B| and y^T K~^-1 y = y^T Sigma'^-1 y - |L_B^-1 V Sigma'^-1 y|^2.
    """
    inference = m.inference
    assert isinstance(inference, sparse_gp.SparseInference) and inference.Z is not None
    data, Z, pitc = inference.data, inference.Z, inference.pitc
    D, N, y = data.D, data.N, data.y
    Kff_d, Kfu, Kuu = sparse_gp.sparse_blocks(data.X, h, Z, with_kff=pitc)
    Lj, jit = robust_cholesky(Kuu.detach().clone(), name="K_uu")
    Kuu = Kuu + jit * torch.eye(Kuu.shape[0], dtype=Kuu.dtype)  # the matrix factorised
    Luu = torch.linalg.cholesky(Kuu) if Kuu.requires_grad else Lj
    V = torch.linalg.solve_triangular(Luu, Kfu.T, upper=False)  # (QM, DN): Q_ff = V^T V
    noise = h.noise.repeat_interleave(N)
    if not pitc:
        kss = kernels.prior_cov(kernels.components(h, coupled=True)).diagonal().repeat_interleave(N)
        lam = (kss - (V * V).sum(0)).clamp_min(0.0) + noise
        logdet = torch.log(lam).sum()

        def solve(B: torch.Tensor) -> torch.Tensor:
            return B / (lam if B.ndim == 1 else lam[:, None])
    else:
        assert Kff_d is not None
        Vd = V.reshape(V.shape[0], D, N)
        Ls, logdet = [], 0.0
        for d in range(D):
            Sd = Kff_d[d] - Vd[:, d].T @ Vd[:, d] + h.noise[d] * torch.eye(N, dtype=Kff_d.dtype)
            Ld = differentiable_cholesky(Sd, f"Sigma'[{d}]")
            Ls.append(Ld)
            logdet = logdet + 2.0 * torch.log(Ld.diagonal()).sum()

        def solve(B: torch.Tensor) -> torch.Tensor:
            B2 = B.reshape(D, N, -1)
            return torch.cat([torch.cholesky_solve(B2[d], Ls[d]) for d in range(D)]).reshape(B.shape)
    Sy = solve(y)
    B = V @ solve(V.T) + torch.eye(V.shape[0], dtype=V.dtype)
    LB = differentiable_cholesky(B, "B")
    c = torch.linalg.solve_triangular(LB, (V @ Sy)[:, None], upper=False)
    logdet = logdet + 2.0 * torch.log(LB.diagonal()).sum()
    return 0.5 * y.numel() * LOG_2PI + 0.5 * (logdet + y @ Sy - c.square().sum())


# ----------------------------------------------------------------------------- block code
@contextlib.contextmanager
def block_code(model: MOGP) -> Iterator[MOGP]:
    """Context: ``model`` predicts through the general block code of
    :class:`~surrogates.exact_gp.ExactInference` instead of its cached engine
    (``inference.use_engine = False``), its factors shared, not recomputed."""
    inference = model.inference
    assert isinstance(inference, ExactInference), "the block code is exact inference's"
    inference.use_engine = False
    try:
        yield model
    finally:
        inference.use_engine = True


def block_code_mean(m: MOGP, x: torch.Tensor) -> torch.Tensor:
    """The predictive mean through the general block code, with autograd (the exact engine of
    :mod:`surrogates.exact_predictor`, and ``MOGP.predict_mean``, run without it)."""
    with block_code(m):
        assert m.inference is not None and m.data is not None
        return m.inference.predict_mean(m.data.inputs(x))


# ----------------------------------------------------------------------------- networks
def tiny_config(kind: str, **kw):
    """Small, fast network configurations (one restart unless given)."""
    if kind == "rnn1":
        return RNN1Config(**{"hidden": (8, 8), "lm": LMConfig(epochs=60), "restarts": 1, **kw})
    if kind == "rnn2":
        return RNN2Config(**{"hidden": 8, "lm": LMConfig(epochs=60), "restarts": 1, **kw})
    return GRUConfig(**{"hidden": 16, "window": 24, "batch_size": 16, "batches_per_epoch": 2, "epochs": 60,
                        "val_every": 10, "restarts": 1, **kw})


# ----------------------------------------------------------------------------- studies
#: the tiny budgets of the study tests
TINY_BUDGET = {
    "mogp": {"restarts": 1, "max_iter": 3, "max_iter_independent": 8},
    "independent_gp": {"restarts": 1, "max_iter_independent": 8},
    "rnn1": {"restarts": 1, "epochs": 3},
    "rnn2": {"restarts": 1, "epochs": 2},
    "gru": {"restarts": 1, "epochs": 3},
}
TINY = StudyConfig(experiments=(4, 8), record_seconds=240.0, sensitivity_seconds=(240.0, 360.0),
                   budget=TINY_BUDGET, quick=True)
#: the Ray executor tests' study: three units
RAY_STUDY = dataclasses.replace(TINY, experiments=(4,), models=("mogp", "rnn1"), sensitivity_seconds=(240.0,),
                                sensitivity_models=("mogp", "rnn2"), calibration=(4,))


# ----------------------------------------------------------------------------- scripts
#: the repository's root (benchmarks/, studies/ and examples/ are scripts in it)
ROOT = Path(__file__).resolve().parents[1]


def load_script(relative: str) -> ModuleType:
    """The script at ``ROOT / relative`` (e.g. ``"benchmarks/bench_horizon.py"``) loaded as a
    module named after its file (its ``main`` not run), from its path: the scripts import only
    installed packages, so nothing is added to the import path."""
    path = ROOT / relative
    name = path.stem
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None, path
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses and pickling look a module up by name
    spec.loader.exec_module(module)
    return module


# ----------------------------------------------------------------------------- fuzzing
# What every fuzzing suite shares: the per-case bounds (a hard wall-clock alarm and an
# address-space limit, so a hang or a runaway allocation fails the case instead of the machine),
# the oracle's runner and the byte-level mutations of a file.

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
