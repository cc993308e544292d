"""Dense linear algebra shared by the exact and sparse GPs: Cholesky with escalating jitter and
the BLAS thread limit around scipy's optimiser.

``docs/mogp-math.md`` section 5.3: relative jitter 1e-8 of the mean diagonal, x10 up to
1e-5, with a warning whenever any was needed. The tries are bounded; a matrix with NaN or inf
raises :class:`NonFiniteMatrixError` at once, and one whose diagonal is zero (or vanishing, below
:data:`SCALE_FLOOR`) :class:`CholeskyError` at once: there is no scale to make a jitter of.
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


class NonFiniteMatrixError(CholeskyError, ValueError):
    """The matrix to factorise holds NaN or inf (e.g. from NaN or infinite hyperparameters): no
    jitter can help, so :func:`robust_cholesky` refuses it at once. Also a ``ValueError``: the
    cause is a bad input, not a numerical accident."""


#: smallest mean |diagonal| a matrix may have: below it (all zeros, say) the relative jitter would
#: be zero too, the matrix is no covariance of anything (a zero noise and a zero kernel), and
#: :func:`robust_cholesky` refuses it
SCALE_FLOOR = 1e-12


def robust_cholesky(K: torch.Tensor, rel_jitter: float = 1e-8, max_rel_jitter: float = 1e-5,
                    name: str = "K_y") -> tuple[torch.Tensor, float]:
    """Cholesky with escalating relative jitter (``docs/mogp-math.md`` section 5.3): jitter
    ``rel_jitter * scale`` with scale = mean |diag K| (at least :data:`SCALE_FLOOR`), x10 per
    try, at most ``max_rel_jitter * scale``, so a bounded number of tries (4 at the defaults);
    warns when more than the first jitter was needed. ``K`` is left unchanged.

    :param K: symmetric matrix (n, n)
    :param rel_jitter: first jitter, relative to the scale
    :param max_rel_jitter: largest jitter, relative to the scale
    :param name: the matrix's name in warnings and errors
    :returns: (L, jitter added)
    :raises NonFiniteMatrixError: ``K`` holds NaN or inf, or its factor overflows (entries near
        the float range)
    :raises CholeskyError: not positive definite even with the largest jitter, or a diagonal
        (mean |diag K|) below :data:`SCALE_FLOOR`
    """
    if not (0 < rel_jitter <= max_rel_jitter and math.isfinite(max_rel_jitter)):
        raise ValueError(f"robust_cholesky({name}): need 0 < rel_jitter <= max_rel_jitter, finite; "
                         f"got {rel_jitter}, {max_rel_jitter}")
    if not bool(torch.isfinite(K).all()):
        raise NonFiniteMatrixError(f"{name} holds NaN or inf (non-finite hyperparameters or inputs?): "
                                   f"it cannot be factorised")
    diag = K.diagonal()
    scale = float(diag.abs().mean()) if diag.numel() else 1.0
    if not scale >= SCALE_FLOOR:
        raise CholeskyError(f"{name} has a vanishing diagonal (mean |diag| {scale:.3g} < {SCALE_FLOOR:g}; zero noise "
                            f"and zero kernel amplitude?): it is no covariance to factorise")
    tries = 1 + max(0, round(math.log10(max_rel_jitter / rel_jitter)))
    original = diag.clone()
    jitter = rel_jitter * scale
    try:
        for attempt in range(tries):
            diag.copy_(original + jitter)
            L, info = torch.linalg.cholesky_ex(K)
            if int(info) == 0 and not bool(torch.isfinite(L).all()):  # entries near the float range overflow
                raise NonFiniteMatrixError(f"{name}'s Cholesky factor is not finite (largest |diag| "
                                           f"{float(original.abs().max()):.3g}): its entries are too large to "
                                           f"factorise in {K.dtype}")
            if int(info) == 0:
                if attempt > 0:
                    warnings.warn(f"{name}: Cholesky needed jitter {jitter:.3g} ({jitter / scale:.1g} x mean "
                                  f"diagonal {scale:.3g})", RuntimeWarning, stacklevel=2)
                return L, jitter
            if attempt < tries - 1:
                jitter *= 10.0
    finally:
        diag.copy_(original)
    raise CholeskyError(f"{name} is not positive definite even with jitter {jitter:.3g} "
                        f"({tries} tries from {rel_jitter * scale:.3g})")
