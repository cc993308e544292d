"""The GPyTorch side of the LMC anchor: models, likelihood and prediction, kept apart as
GPyTorch keeps them (needs the ``anchors`` extra; :mod:`surrogates.anchors.gpytorch_lmc` imports
this module only when a model is built).

- :class:`ExactLMC`: an exact multitask GP (``gpytorch.models.ExactGP``) whose kernel is the
  linear model of coregionalisation ``gpytorch.kernels.LCMKernel``: Q RBF-ARD kernels, each
  times a task covariance B_q = w_q w_q^T + diag(v_q) (an ``IndexKernel`` of rank 1), so
  cov(f_d(x), f_e(x')) = sum_q B_q[d, e] k_q(x, x').
- :class:`VariationalLMC`: the same prior family for large data (``ApproximateGP`` with
  ``LMCVariationalStrategy``): Q independent latent GPs, each with its own inducing points
  (whitened ``VariationalStrategy``, a full Cholesky variational covariance), mixed into the D
  outputs by a learned Q x D matrix W: f_d = sum_q W[q, d] g_q.
- :func:`likelihood`: ``MultitaskGaussianLikelihood``, one noise variance per output, bounded
  below by the noise floor.
- :class:`ExactBlocks` and :func:`variational_blocks`: the predictive mean and the latent D x D
  covariance of each of B test points.

Why the prediction is written here and not ``likelihood(model(X))``: GPyTorch's prediction
strategies give the joint covariance of all B test points (BD x BD), and computing it costs B
times more than the B diagonal D x D blocks a step of a rollout needs (256 candidates: 1536 x
1536 against 256 x 6 x 6). The blocks are computed from GPyTorch's own pieces -- the kernel
matrices of the trained modules, the Cholesky factor of its training covariance, the latent
posterior of its variational strategy -- and the tests check them against the diagonal blocks
of GPyTorch's joint prediction.
"""

from __future__ import annotations

from typing import Any

import gpytorch
import torch

Tensor = torch.Tensor


class ExactLMC(gpytorch.models.ExactGP):
    """Exact multitask GP with an LCM kernel (see the module docstring).

    :param X: training inputs (N, p)
    :param Y: training targets (N, D)
    :param lik: the multitask likelihood (:func:`likelihood`)
    :param num_latents: Q, the kernels of the sum
    """

    def __init__(self, X: Tensor, Y: Tensor, lik: Any, num_latents: int) -> None:
        super().__init__(X, Y, lik)
        D, p = int(Y.shape[-1]), int(X.shape[-1])
        self.mean_module = gpytorch.means.MultitaskMean(gpytorch.means.ConstantMean(), num_tasks=D)
        self.covar_module = gpytorch.kernels.LCMKernel(
            [gpytorch.kernels.RBFKernel(ard_num_dims=p) for _ in range(num_latents)], num_tasks=D, rank=1)

    def forward(self, x: Tensor) -> Any:
        return gpytorch.distributions.MultitaskMultivariateNormal(self.mean_module(x), self.covar_module(x))


class VariationalLMC(gpytorch.models.ApproximateGP):
    """Variational multitask GP with ``LMCVariationalStrategy`` (see the module docstring).

    :param inducing: initial inducing inputs of each latent (Q, M, p), learned in training
    :param num_tasks: D, the outputs
    """

    def __init__(self, inducing: Tensor, num_tasks: int) -> None:
        Q, M, p = (int(s) for s in inducing.shape)
        batch = torch.Size([Q])
        distribution = gpytorch.variational.CholeskyVariationalDistribution(M, batch_shape=batch)
        strategy = gpytorch.variational.LMCVariationalStrategy(
            gpytorch.variational.VariationalStrategy(self, inducing, distribution, learn_inducing_locations=True),
            num_tasks=num_tasks, num_latents=Q, latent_dim=-1)
        super().__init__(strategy)
        self.mean_module = gpytorch.means.ConstantMean(batch_shape=batch)
        self.covar_module = gpytorch.kernels.ScaleKernel(gpytorch.kernels.RBFKernel(batch_shape=batch, ard_num_dims=p),
                                                         batch_shape=batch)

    def forward(self, x: Tensor) -> Any:
        return gpytorch.distributions.MultivariateNormal(self.mean_module(x), self.covar_module(x))


def likelihood(num_tasks: int, noise_floor: float) -> Any:
    """One noise variance per output (no shared noise term), each >= ``noise_floor``."""
    return gpytorch.likelihoods.MultitaskGaussianLikelihood(
        num_tasks=num_tasks, rank=0, has_global_noise=False,
        noise_constraint=gpytorch.constraints.GreaterThan(noise_floor))


def noise_variances(lik: Any) -> Tensor:
    """(D,) the likelihood's per-output noise variances."""
    return lik.task_noises.detach().reshape(-1)


def exact_settings(rows: int, outputs: int) -> Any:
    """The GPyTorch settings under which the exact model is exact: Cholesky for every solve and
    log-determinant of its N D x N D covariance (above ``max_cholesky_size``, 800 by default,
    GPyTorch would switch to conjugate gradients and stochastic Lanczos estimates)."""
    return gpytorch.settings.max_cholesky_size(rows * outputs + 1)


class ExactBlocks:
    """The exact model's predictive distribution per test point, from the Cholesky factor of its
    training covariance (cached once; the model in eval mode).

    For test points X* (B, p), with K = k(X, X) + diag(noise) (N D x N D, GPyTorch's interleaved
    order: row n D + d is output d of sample n), alpha = K^-1 (y - m(X)) and V = L^-1 k(X, X*):
    mean m(X*) + k(X*, X) alpha (B, D) and latent covariance k(x*, x*) - V_b^T V_b (B, D, D), where
    V_b are the D columns of test point b and k(x*, x*) = sum_q k_q(x*, x*) B_q.

    :param model: a trained :class:`ExactLMC`
    :param lik: its likelihood
    """

    def __init__(self, model: ExactLMC, lik: Any) -> None:
        model.eval()
        lik.eval()
        X, Y = model.train_inputs[0], model.train_targets
        self.model = model
        self.X = X
        N, D = Y.shape
        self.D = int(D)
        with torch.no_grad():
            K = model.covar_module(X).to_dense()
            K.diagonal().add_(noise_variances(lik).repeat(N))
            self.L = torch.linalg.cholesky(K)
            resid = (Y - model.mean_module(X)).reshape(-1, 1)
            self.alpha = torch.cholesky_solve(resid, self.L)

    @torch.no_grad()
    def mean(self, Xs: Tensor) -> Tensor:
        """(B, D) predictive means."""
        Ks = self.model.covar_module(Xs, self.X).to_dense()  # (B D, N D)
        return self.model.mean_module(Xs) + (Ks @ self.alpha).reshape(-1, self.D)

    @torch.no_grad()
    def predict(self, Xs: Tensor) -> tuple[Tensor, Tensor]:
        """((B, D) means, (B, D, D) latent covariances)."""
        B, D = int(Xs.shape[0]), self.D
        Ks = self.model.covar_module(Xs, self.X).to_dense()
        mean = self.model.mean_module(Xs) + (Ks @ self.alpha).reshape(B, D)
        V = torch.linalg.solve_triangular(self.L, Ks.T, upper=False).reshape(-1, B, D)
        prior = torch.zeros(B, D, D, dtype=Xs.dtype, device=Xs.device)
        for part in self.model.covar_module.covar_module_list:  # one MultitaskKernel per latent
            Bq = part.task_covar_module.covar_matrix.to_dense()
            prior += part.data_covar_module(Xs, diag=True)[:, None, None] * Bq
        return mean, prior - torch.einsum("nbd,nbe->bde", V, V)


def variational_blocks(model: VariationalLMC, Xs: Tensor, full_cov: bool = True) -> tuple[Tensor, "Tensor | None"]:
    """The variational model's predictive mean (B, D) and latent covariance (B, D, D) per test
    point: the latent posteriors g_q(x*) of its variational strategy (means (Q, B), variances
    (Q, B)), mixed by W: mean W^T m(x*), covariance sum_q var_q(x*) w_q w_q^T (the latents are
    independent; what ``LMCVariationalStrategy`` computes, per point).

    :param model: a trained :class:`VariationalLMC` in eval mode
    :param Xs: test inputs (B, p)
    :param full_cov: also the covariances (else None)
    """
    strategy = model.variational_strategy
    latent = strategy.base_variational_strategy(Xs, prior=False)
    W = strategy.lmc_coefficients  # (Q, D)
    mean = latent.mean.T @ W
    if not full_cov:
        return mean, None
    var = latent.variance  # (Q, B)
    return mean, torch.einsum("qb,qd,qe->bde", var, W, W)
