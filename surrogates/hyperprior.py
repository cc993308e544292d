"""Hyperpriors of the MOGP: MAP training instead of ML-II (``MOGPConfig.hyperprior``).

Maximum likelihood (ML-II) on a flat, multimodal likelihood can pick very different widths for
nearly the same data (a 30 s gap in a 500 s record moved the free-run error by +59 %). A prior
on the hyperparameters, centred on **each data set's own** heuristic start
(:meth:`surrogates.mogp.MOGP.initial_hyper`: median-heuristic widths, S from the targets'
covariance, noise at 1 % of each output's variance), is the textbook remedy. The spec:

- ``"none"``: no prior (ML-II, the default and the paper's protocol);
- ``"ell=s,S=s,noise=s"`` (any of the three): a Gaussian of standard deviation s on the log of
  each width, of each |S| entry (sign free) and of each noise variance (log-normal priors; a
  block not named has none);
- ``"gamma_ell=a"``: a Gamma(a, b) density on each width (the convention of GPyTorch's
  ``GammaPrior``, no Jacobian), its mode (a - 1) / b at the heuristic width (a > 1).

The penalty is a term of the optimised objective only: ``model.nll()`` stays the likelihood.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch

#: the blocks a spec may name
PRIOR_KEYS = ("ell", "S", "noise", "gamma_ell")


@dataclass(frozen=True)
class HyperPrior:
    """A parsed hyperprior spec (module docstring).

    :param scales: ``{"ell" | "S" | "noise": std of the log}`` and/or ``{"gamma_ell": shape a}``
    """

    scales: "dict[str, float]"

    @classmethod
    def parse(cls, spec: str) -> "HyperPrior | None":
        """The prior of ``spec``, or None for ``"none"``.

        :raises ValueError: an unknown block, a missing value, a scale that is not a positive
            finite number, a Gamma shape not above 1
        """
        if not isinstance(spec, str):
            raise ValueError(f"hyperprior must be a spec string, got {type(spec).__name__}")
        if spec == "none":
            return None
        scales: dict[str, float] = {}
        for item in spec.split(","):
            key, _, value = item.partition("=")
            if key not in PRIOR_KEYS or not value:
                raise ValueError(f"a hyperprior is 'none' or comma-separated {', '.join(k + '=' for k in PRIOR_KEYS)} "
                                 f"entries, got {spec!r}")
            try:
                number = float(value)
            except ValueError:
                raise ValueError(f"hyperprior {key}={value!r}: not a number") from None
            if not (math.isfinite(number) and number > 0):
                raise ValueError(f"hyperprior {key}={value}: the scale must be a positive number")
            if key == "gamma_ell" and number <= 1:
                raise ValueError(f"hyperprior gamma_ell={value}: the Gamma shape must be > 1 (its mode at the start)")
            scales[key] = number
        return cls(scales)

    def neg_log_prior(self, h: Any, centre: Any) -> torch.Tensor:
        """-log p(h) up to a constant (0 at the centre for the log-normal terms).

        :param h: the hyperparameters (:class:`surrogates.kernels.Hyper`)
        :param centre: the data set's heuristic start, where the prior is centred
        """
        total = torch.zeros((), dtype=torch.float64, device=h.ell.device)
        for name in ("ell", "S", "noise"):
            s = self.scales.get(name)
            if s is None:
                continue
            v, v0 = getattr(h, name), getattr(centre, name).detach()
            z = (torch.log(v.abs()) - torch.log(v0.abs())) / s
            total = total + 0.5 * (z ** 2).sum()
        a = self.scales.get("gamma_ell")
        if a is not None:  # Gamma(shape a, rate b) density of ell itself, its mode (a-1)/b at the heuristic width
            ell, ell0 = h.ell, centre.ell.detach()
            b = (a - 1.0) / ell0
            total = total + (b * ell - (a - 1.0) * torch.log(ell)).sum() - (b * ell0 - (a - 1.0) * torch.log(ell0)).sum()
        return total
