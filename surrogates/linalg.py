"""Dense linear algebra shared by the exact and sparse GPs: Cholesky with escalating jitter and
the BLAS thread limit around scipy's optimiser.

``docs/mogp-math.md`` section 5.3: relative jitter 1e-8 of the mean diagonal, x10 up to
1e-5, with a warning whenever any was needed.
"""

from __future__ import annotations

import math
import warnings

import torch

LOG_2PI = math.log(2.0 * math.pi)


def _one_blas_thread():
    """Context: numpy's and scipy's OpenBLAS limited to one thread (no-op without threadpoolctl).

    scipy's L-BFGS-B calls OpenBLAS between objective evaluations; its threads then busy-wait
    and take the 2 cores from torch's OpenMP threads. Measured on sparse training at paper size
    (2 cores, torch 2 threads): stage-1 evaluations 57 -> 22 ms, PITC evaluations 290 -> 230 ms.
    torch's own BLAS (MKL, linked into libtorch) is not affected."""
    import scipy.optimize  # noqa: F401  (load scipy's OpenBLAS first: only loaded libraries are limited)

    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover
        import contextlib

        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")


class CholeskyError(RuntimeError):
    """K_y could not be factorised even with the largest jitter."""


def robust_cholesky(K: torch.Tensor, rel_jitter: float = 1e-8, max_rel_jitter: float = 1e-5,
                    name: str = "K_y") -> tuple[torch.Tensor, float]:
    """Cholesky with escalating relative jitter (x10 per try); warns when more than the first
    jitter was needed. ``K`` is left unchanged.

    :returns: (L, jitter added)
    """
    scale = float(K.diagonal().mean())
    jitter = rel_jitter * scale
    diag = K.diagonal()
    original = diag.clone()
    try:
        while True:
            diag.copy_(original + jitter)
            L, info = torch.linalg.cholesky_ex(K)
            if int(info) == 0:
                if jitter > rel_jitter * scale * 1.01:
                    warnings.warn(f"{name}: Cholesky needed jitter {jitter:.3g} ({jitter / scale:.1g} x mean diagonal)",
                                  RuntimeWarning, stacklevel=2)
                return L, jitter
            jitter *= 10.0
            if jitter > max_rel_jitter * scale * 1.01:
                raise CholeskyError(f"{name} is not positive definite even with jitter {jitter / 10:.3g}")
    finally:
        diag.copy_(original)

