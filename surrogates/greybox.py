"""Grey-box surrogate: the vehicle's own physics with a user-given parameter set, plus a GP on
what that physics gets wrong.

The model of the next velocities (scaled units, :mod:`surrogates.narx`) is::

    v_k = f_nom(v_{k-1}, phi_{k-1}, theta_{k-1}, c_{k-1}) + r(x_k),     r ~ GP

- ``f_nom`` integrates the first-principles REMUS 100 (:class:`remus_env.simulator.Remus100Simulator`,
  the project's own batched RK4 of ``docs/remus100-model.md``) over one sample interval with
  the command held, from the body velocities and attitude in the regressor, under the
  **nominal** parameter set the user gives (e.g. Appendix B with every hydrodynamic coefficient
  off by ±30 %: :func:`perturbed_params`). Position and heading do not enter: the dynamics do
  not depend on them.
- ``r`` is a GP (:class:`surrogates.mogp.MOGP`: independent or coupled, exact, FITC or PITC) on
  the residual targets y_k - f_nom(x_k), with the NARX regressor x_k (velocity and command lags
  and the attitude, ``attitude="sin"`` is required). Where the data are thin or absent the GP
  reverts to its zero prior mean: the prediction degrades to the nominal physics, not to a
  constant, and its variance grows to the GP's prior variance there.

The grey-box is REMUS-only: ``fit`` refuses records whose outputs are not the six body velocities
and whose inputs are not the three commands, naming the channels it needs
(:func:`surrogates.narx.require_remus_record`).

Training has two steps (``identify=True``, the default):

1. **Identification of the nominal coefficients.** Every hydrodynamic and fin coefficient of
   :data:`HYDRODYNAMIC_COEFFICIENTS` (:data:`IDENTIFIED_COEFFICIENTS`; not the added masses,
   whose fit from 0.5 s samples stalled in local minima when tried, e.g. N_vv at 6.5x its
   value) gets a multiplicative correction theta_i in [0.2, 5]
   (signs kept, so the set stays physical), fitted by nonlinear least squares of the scaled
   one-step errors ``y_k - f_nom(x_k; theta)`` over (at most ``identify_rows``) training rows
   (:func:`scipy.optimize.least_squares`, trust-region reflective, finite differences). This
   is classical grey-box identification; the identified set is stored beside the given one.
2. **The GP on the residual** of the identified physics.

Where only coefficients are wrong (records of this project's simulator, the nominal set off by
±30 %), the structure is exact and step 1 recovers them; the GP then has little left to learn.
Where the structure is wrong -- a real vehicle; in the benchmark, a nominal propeller law
that ignores the rpm -- no coefficient can fix it and the GP carries what the physics cannot. ``identify=False`` keeps
the given coefficients (the GP then learns the whole residual; the benchmark reports both).

None of the anchor libraries (mbrl-lib, MOGPTK, GPyTorch) offers a physics prior of a vehicle
with a GP residual, hence this module; the GP itself is the project's MOGP and the
least-squares solver scipy's.

The prediction is Gaussian with the GP's covariance (the nominal step is deterministic), so
the grey-box steps through the ``GaussianStepModel`` protocol: naive and Monte Carlo
propagation (each particle's own nominal step); no Taylor propagation (the nominal step has no
analytic Jacobian here).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field, replace
from typing import Any, Mapping, Sequence

import numpy as np
import torch

from remus_env.dataset import Dataset
from remus_env.params import Remus100Params, resolve_params
from remus_env.simulator import MAX_SUBSTEPS, Remus100Simulator
from remus_env.state import PHI, PSI, THETA

from .calibration import HorizonCalibration, tables_from_dict
from .device import DeviceLike
from .mogp import MOGP, MOGPConfig
from .narx import N_OUT, NARXConfig, Scaler, common_sample_time, require_remus_record, training_data
from .persistence import ModelFileError, SavedModel

__all__ = ["ADDED_MASS_COEFFICIENTS", "GreyBox", "GreyBoxConfig", "NominalStep", "perturbed_params",
           "HYDRODYNAMIC_COEFFICIENTS", "IDENTIFIED_COEFFICIENTS", "identify_coefficients"]

#: most RK4 sub-steps of the nominal model per sample (``sample_time / integration_step``): the
#: simulator's own limit; a saved model beyond it would take hours per prediction
MAX_NOMINAL_SUBSTEPS = MAX_SUBSTEPS
#: the Appendix B hydrodynamic and fin coefficients :func:`perturbed_params` puts off
HYDRODYNAMIC_COEFFICIENTS = (
    "Xuu", "Yvv", "Yrr", "Yuv", "Yur", "Zww", "Zqq", "Zuw", "Zuq", "Kpp", "Mww", "Mqq", "Muw",
    "Muq", "Nvv", "Nrr", "Nuv", "Nur", "Yuudr", "Zuuds", "Muuds", "Nuudr",
)


#: the added masses and inertias (they enter through the mass matrix); :func:`perturbed_params` puts them off too
ADDED_MASS_COEFFICIENTS = ("Xudot", "Yvdot", "Yrdot", "Zwdot", "Zqdot", "Kpdot", "Mwdot", "Mqdot", "Nvdot", "Nrdot")
#: what the identification corrects
IDENTIFIED_COEFFICIENTS = HYDRODYNAMIC_COEFFICIENTS


def perturbed_params(relative: float = 0.3, seed: int = 0, base: "str | None" = None,
                     added_mass: bool = False) -> dict[str, Any]:
    """A nominal parameter set with every hydrodynamic coefficient (and, with ``added_mass``,
    every added mass and inertia) off by ``relative``, each up or down at random (seeded): the
    overrides dict (JSON) ``{"set": base, "Xuu": ..., ...}``.

    :param relative: the relative error, e.g. 0.3 for ±30 %
    :param seed: which signs
    :param base: the parameter set perturbed (default Appendix B)
    :param added_mass: perturb :data:`ADDED_MASS_COEFFICIENTS` too
    """
    if not 0.0 <= relative < 1.0:
        raise ValueError(f"relative must be in [0, 1), got {relative!r}")
    p = resolve_params(base)
    rng = np.random.default_rng(seed)
    names = HYDRODYNAMIC_COEFFICIENTS + (ADDED_MASS_COEFFICIENTS if added_mass else ())
    signs = rng.choice([-1.0, 1.0], size=len(names))
    out: dict[str, Any] = {"set": p.name.split("+", 1)[0]}
    for name, s in zip(names, signs):
        out[name] = float(getattr(p, name) * (1.0 + s * relative))
    return out


#: the nominal sets a spec names by preset (``PRESET:REL[:SEED]``, :func:`nominal_from_spec`):
#: ``perturbed``: every hydrodynamic and fin coefficient off by REL (signs drawn with SEED);
#: ``added_mass``: the same and the added masses and inertias too (the identification does not
#: correct them, a small error of the structure left to the GP); ``structural``: the same as
#: ``perturbed`` with a propeller law that ignores the rpm (``prestero_constant``: 3.86 N at any
#: rpm, an error no coefficient can fix)
NOMINAL_PRESETS = ("perturbed", "added_mass", "structural")
#: the largest seed of a preset spec
_MAX_SEED = 2**32 - 1


def nominal_from_spec(spec: str) -> "str | dict[str, Any]":
    """The grey-box ``nominal`` a spec names: ``PRESET:REL[:SEED]`` (:data:`NOMINAL_PRESETS`,
    SEED default 0) as its overrides dict, anything else (a parameter set name) as is.

    :raises ValueError: a malformed preset spec, REL outside [0, 1), SEED outside 0..2**32-1
    """
    head, sep, tail = spec.partition(":")
    if not sep or head not in NOMINAL_PRESETS:
        return spec
    parts = tail.split(":")
    try:
        if len(parts) not in (1, 2):
            raise ValueError
        relative, seed = float(parts[0]), int(parts[1]) if len(parts) == 2 else 0
    except ValueError:
        raise ValueError(f"expected {head}:REL:SEED, e.g. {head}:0.3:0 (presets: "
                         f"{', '.join(p + ':REL:SEED' for p in NOMINAL_PRESETS)})") from None
    if not (math.isfinite(relative) and 0 <= seed <= _MAX_SEED):
        raise ValueError(f"REL must be a finite number and SEED in 0..{_MAX_SEED}")
    overrides = perturbed_params(relative, seed, added_mass=head == "added_mass")
    if head == "structural":
        overrides["thruster_law"] = "prestero_constant"
    return overrides


def identify_coefficients(params: Remus100Params, X: np.ndarray, Y: np.ndarray, narx: NARXConfig, scaler: Scaler,
                          dt: float, integration_step: float, rows: int) -> tuple[Remus100Params, dict[str, float]]:
    """Least-squares corrections theta_i of :data:`IDENTIFIED_COEFFICIENTS` (module docstring, step 1).

    :param params: the given nominal set
    :param X: scaled regressors (N, p)
    :param Y: scaled absolute targets (N, 6)
    :param narx: the regressor layout
    :param scaler: the model's scaler
    :param dt: sample interval [s]
    :param integration_step: RK4 step of the nominal model [s]
    :param rows: most rows used (an even subsample)
    :returns: (identified set, {coefficient: theta_i})
    """
    from scipy.optimize import least_squares

    pick = np.linspace(0, len(X) - 1, min(rows, len(X))).astype(int)
    Xs, Ys = X[pick], Y[pick]
    names = IDENTIFIED_COEFFICIENTS
    base = np.array([getattr(params, n) for n in names])

    def with_theta(theta: np.ndarray) -> Remus100Params:
        return params.replace(**{n: float(b * t) for n, b, t in zip(names, base, theta)})

    def residual(theta: np.ndarray) -> np.ndarray:
        step = NominalStep(with_theta(theta), narx, scaler, dt, integration_step)
        return (step(Xs) - Ys).ravel()

    fit = least_squares(residual, np.ones(len(base)), bounds=(0.2, 5.0), method="trf", x_scale=1.0,
                        diff_step=1e-4, xtol=1e-10, ftol=1e-12, gtol=1e-12, max_nfev=100)
    theta = fit.x
    return with_theta(theta), {n: float(t) for n, t in zip(names, theta)}


class NominalStep:
    """f_nom on scaled NARX regressors: one sample interval of the first-principles model.

    :param params: the nominal parameter set
    :param narx: the regressor layout (``attitude="sin"``, ``command_lags="previous"``)
    :param scaler: the model's scaler
    :param dt: sample interval [s]
    :param integration_step: largest RK4 step [s]
    """

    def __init__(self, params: Remus100Params, narx: NARXConfig, scaler: Scaler, dt: float,
                 integration_step: float = 0.02) -> None:
        self.params, self.narx, self.dt, self.integration_step = params, narx, float(dt), float(integration_step)
        self.va, self.vb = scaler.a[:N_OUT], scaler.b[:N_OUT]
        self.ca, self.cb = scaler.a[N_OUT:], scaler.b[N_OUT:]
        self.cmd = N_OUT * narx.output_lags  # first column of c_{k-1}
        self._sim: "Remus100Simulator | None" = None
        self._last: "tuple[np.ndarray, np.ndarray] | None" = None  # (X, end state) of the last __call__

    def _simulator(self, n: int) -> Remus100Simulator:
        if self._sim is None or self._sim.n != n:
            self._sim = Remus100Simulator(n, self.dt, self.integration_step, params=self.params)
        return self._sim

    def __call__(self, X: np.ndarray) -> np.ndarray:
        """(B, 6) scaled nominal next velocities at scaled regressors X (B, p)."""
        X = np.asarray(X, dtype=np.float64)
        end = self.step(X)
        self._last = (X.copy(), end)
        return end[:, :N_OUT] * self.va + self.vb

    def with_pose(self, X: np.ndarray, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(scaled next velocities (B, 6), next pose (B, 6)) from the state [v of X, ``pose``].

        When X is the one the last :meth:`__call__` stepped and ``pose``'s roll and pitch are
        X's, that step (taken from the origin, heading 0) is reused, moved to ``pose``: the
        dynamics do not depend on x, y, z or psi (no current in the nominal model), so the
        step from ``pose`` is the origin's with its displacement turned by psi_0 (eq. 2.3's
        R_z) and psi_0 added. The propagator asks for the velocities and then the pose at the
        same regressors every step: this halves the grey-box rollout's physics.
        """
        X = np.asarray(X, dtype=np.float64)
        pose = np.asarray(pose, dtype=np.float64)
        last = self._last
        if last is not None and last[0].shape == X.shape and np.array_equal(last[0], X) and self._same_attitude(X, pose):
            end = last[1]
            c, s = np.cos(pose[:, 5]), np.sin(pose[:, 5])
            dx, dy = end[:, N_OUT], end[:, N_OUT + 1]
            moved = np.empty_like(pose)
            moved[:, 0] = pose[:, 0] + c * dx - s * dy
            moved[:, 1] = pose[:, 1] + s * dx + c * dy
            moved[:, 2] = pose[:, 2] + end[:, N_OUT + 2]
            moved[:, 3:5] = end[:, PHI:THETA + 1]
            moved[:, 5] = pose[:, 5] + end[:, PSI]
            return end[:, :N_OUT] * self.va + self.vb, moved
        end = self.step(X, pose)
        return end[:, :N_OUT] * self.va + self.vb, end[:, N_OUT:].copy()

    @staticmethod
    def _same_attitude(X: np.ndarray, pose: np.ndarray) -> bool:
        """Whether the roll and pitch ``step`` reads from X's sine columns are ``pose``'s."""
        return bool(np.allclose(np.arcsin(np.clip(X[:, -2:], -1.0, 1.0)), pose[:, 3:5], rtol=0.0, atol=1e-9))

    def step(self, X: np.ndarray, pose: "np.ndarray | None" = None) -> np.ndarray:
        """(B, 12) physical state one interval on from the velocities and command of X and the
        pose (default: at the origin, heading 0, roll and pitch from X's attitude columns)."""
        X = np.asarray(X, dtype=np.float64)
        B = X.shape[0]
        sim = self._simulator(B)
        state = np.zeros((B, 12))
        state[:, :N_OUT] = (X[:, :N_OUT] - self.vb) / self.va
        if pose is not None:
            state[:, N_OUT:] = pose
        else:
            state[:, PHI] = np.arcsin(np.clip(X[:, -2], -1.0, 1.0))
            state[:, THETA] = np.arcsin(np.clip(X[:, -1], -1.0, 1.0))
        command = (X[:, self.cmd:self.cmd + 3] - self.cb) / self.ca
        # the saturation and float32 action round trip every env applies to a command
        command = sim.action_to_physical(sim.physical_to_action(command).astype(np.float64))
        sim.state[:] = state
        sim.act[:] = command
        sim.step(command)
        return sim.state.copy()


@dataclass
class GreyBoxConfig:
    """Structure and training settings of a :class:`GreyBox` (stored with the model).

    :param narx: NARX regressors (must have ``attitude="sin"``, ``command_lags="previous"``
        and ``target="absolute"``: the GP's target is the residual of the nominal step)
    :param nominal: the nominal parameter set: a set name or an overrides dict (JSON)
    :param coupled: coupled MOGP residual (True) or the MOGP without cross-covariances (False;
        with sparse inference the outputs still share the inducing values of its one latent
        function, which limits what the residual can represent: see ``docs/results.md``)
    :param inference: the residual GP's inference, ``"exact"``, ``"fitc"`` or ``"pitc"``
    :param num_inducing: inducing points of sparse inference
    :param restarts: restarts of the residual GP's uncoupled stage
    :param max_iter: L-BFGS-B iterations of its coupled stage
    :param max_iter_independent: L-BFGS-B iterations of its uncoupled stage
    :param integration_step: largest RK4 step of the nominal model [s] (default the simulator's
        0.02 s: the sway-yaw mode of the vehicle is unstable, about +1/s, so a one-step
        discrepancy of 1e-6 grows e^12-fold over a 12 s horizon)
    :param identify: fit the coefficient corrections before the GP (see the module docstring)
    :param identify_rows: training rows the identification uses (an even subsample of all)
    :param seed: training seed
    """

    narx: NARXConfig = field(default_factory=lambda: NARXConfig(1, 1, attitude="sin"))
    nominal: Any = None
    coupled: bool = False
    inference: str = "fitc"
    num_inducing: int = 256
    restarts: int = 1
    max_iter: int = 40
    max_iter_independent: int = 60
    integration_step: float = 0.02
    identify: bool = True
    identify_rows: int = 4000
    seed: int = 0

    def __post_init__(self) -> None:
        n = self.narx
        if not isinstance(n, NARXConfig):
            raise ValueError(f"narx must be a NARXConfig, got {type(n).__name__}")
        if n.attitude != "sin":
            raise ValueError("the grey-box model needs the attitude in its regressors (attitude='sin'): the nominal "
                             "physics starts from the roll and pitch")
        if n.command_lags != "previous":
            raise ValueError("the grey-box model needs command_lags='previous' (the command held over the interval)")
        if n.target != "absolute":
            raise ValueError("the grey-box model's GP target is the residual of the nominal step: use target='absolute'")
        resolve_params(self.nominal)  # ValueError for an unknown set or field
        self.residual_config()  # ValueError for bad GP settings
        if not (0.0 < float(self.integration_step) <= 0.5):
            raise ValueError(f"integration_step must be in (0, 0.5] s, got {self.integration_step!r}")
        if not isinstance(self.identify, (bool, np.bool_)):
            raise ValueError(f"identify must be true or false, got {self.identify!r}")
        rows = self.identify_rows
        if isinstance(rows, bool) or not isinstance(rows, (int, np.integer)) or rows < 10:
            raise ValueError(f"identify_rows must be an integer >= 10, got {rows!r}")

    def residual_config(self) -> MOGPConfig:
        """The configuration of the residual GP."""
        return MOGPConfig(narx=self.narx, coupled=self.coupled, inference=self.inference,
                          num_inducing=self.num_inducing, restarts=self.restarts, max_iter=self.max_iter,
                          max_iter_independent=self.max_iter_independent, seed=self.seed)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["narx"] = self.narx.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "GreyBoxConfig":
        d = dict(d)
        d["narx"] = NARXConfig(**d["narx"])
        return cls(**d)


class GreyBox(SavedModel):
    """Nominal physics + GP residual (see the module docstring).

    :param config: structure and training settings (default :class:`GreyBoxConfig`)
    :param device: where the residual GP computes (:mod:`surrogates.device`; float64 on every
        device); the nominal physics is the numba simulator, on the host
    """

    kind = "greybox"

    def __init__(self, config: "GreyBoxConfig | None" = None, device: DeviceLike = "cpu") -> None:
        self.config = config or GreyBoxConfig()
        self.narx = self.config.narx
        self.params = resolve_params(self.config.nominal)
        self.residual = MOGP(self.config.residual_config(), device)
        self.scaler: "Scaler | None" = None
        self.sample_time: "float | None" = None
        self.train_seconds = 0.0
        self.trained_on: list[str] = []
        self.calibration: dict[str, HorizonCalibration] = {}
        self.nominal: "NominalStep | None" = None
        #: the coefficient corrections theta_i of the identification (1.0: none)
        self.corrections: dict[str, float] = {}

    @property
    def trained(self) -> bool:
        return self.residual.trained and self.nominal is not None

    def settings(self) -> dict[str, Any]:
        """The registry settings of this model's configuration (residual GP budget, nominal set)."""
        c = self.config
        return {"restarts": c.restarts, "max_iter": c.max_iter, "max_iter_independent": c.max_iter_independent,
                "num_inducing": c.num_inducing, "nominal": c.nominal, "inference": c.inference,
                "coupled": c.coupled, "identify": c.identify}

    def training_steps(self) -> tuple[int, str]:
        """(steps ``fit``'s callback counts up to, their unit): the residual GP's."""
        return self.residual.training_steps()

    def warm_start(self) -> dict[str, Any]:
        """A refit starts from the identified coefficients: ``{"nominal": identified set}``."""
        return {"nominal": self.params.to_dict()}

    @property
    def noise_variance(self) -> np.ndarray:
        return self.residual.noise_variance

    @property
    def device(self) -> torch.device:
        """Where the residual GP computes."""
        return self.residual.device

    def to(self, device: DeviceLike) -> "GreyBox":
        """Move the residual GP to ``device`` (in place; returns the model)."""
        self.residual.to(device)
        return self

    def fit(self, datasets: Sequence[Dataset], /, *, callback: Any = None) -> "GreyBox":
        """Train the residual GP on records (all of them at one sample time).

        :param datasets: training records
        :param callback: ``callback(evaluation, nll)`` of the GP's optimiser
        :raises ValueError: no sample time recorded, records of different sample times, data
            without attitude, too little data
        """
        t0 = time.perf_counter()
        datasets = list(datasets)
        for d in datasets:  # the nominal step is the REMUS physics
            require_remus_record(d, "the grey-box model")
        X, Y, scaler = training_data(datasets, self.narx)
        dt = common_sample_time(datasets)
        if dt is None:
            raise ValueError("the grey-box model needs the records' sample time (none is recorded)")
        self.scaler, self.sample_time = scaler, dt
        self.params = resolve_params(self.config.nominal)
        if self.config.identify:
            self.params, self.corrections = identify_coefficients(self.params, X, Y, self.narx, scaler, dt,
                                                                  self.config.integration_step,
                                                                  self.config.identify_rows)
        self.nominal = NominalStep(self.params, self.narx, scaler, dt, self.config.integration_step)
        R = Y - self.nominal(X)
        rc = self.residual.config
        if rc.inference != "exact" and rc.num_inducing > len(X):  # at most one per row (the MOGP refuses more)
            self.residual.config = replace(rc, num_inducing=len(X))
        self.residual.fit((X, R), scaler, callback=callback)
        self.residual.sample_time = dt
        self.trained_on = [d.name for d in datasets]
        self.train_seconds = time.perf_counter() - t0
        return self

    def _nominal(self) -> NominalStep:
        if self.nominal is None:
            raise RuntimeError("the model is not trained; call fit() or load()")
        return self.nominal

    def predict(self, X: "np.ndarray | torch.Tensor", full_cov: bool = True) -> dict[str, torch.Tensor]:
        """The residual GP's prediction with the nominal step added to its mean."""
        x = X.cpu().numpy() if isinstance(X, torch.Tensor) else np.asarray(X, dtype=np.float64)
        out = dict(self.residual.predict(x, full_cov))
        out["mean"] = out["mean"] + torch.from_numpy(self._nominal()(x)).to(out["mean"].device)
        return out

    def predict_mean(self, X: "np.ndarray | torch.Tensor") -> torch.Tensor:
        x = X.cpu().numpy() if isinstance(X, torch.Tensor) else np.asarray(X, dtype=np.float64)
        mean = self.residual.predict_mean(x)
        return mean + torch.from_numpy(self._nominal()(x)).to(mean.device)

    def nominal_mean(self, X: np.ndarray) -> np.ndarray:
        """(B, 6) the nominal physics alone (scaled), for comparisons."""
        return self._nominal()(np.asarray(X, dtype=np.float64))

    def nominal_pose(self, X: np.ndarray, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The nominal step from the full state: (scaled velocities (B, 6), pose (B, 6))."""
        return self._nominal().with_pose(X, pose)

    def mean_jacobian(self, X: Any) -> torch.Tensor:
        raise NotImplementedError("the grey-box model has no analytic mean Jacobian (no Taylor propagation)")

    def nll(self) -> float:
        return self.residual.nll()

    # ------------------------------------------------------------------ persistence
    def state(self) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
        """The residual GP's (metadata, tensors) with the grey-box configuration and nominal set."""
        meta, tensors = self.residual.state()
        meta = dict(meta)
        meta["residual_kind"] = meta.pop("kind")
        meta["kind"] = self.kind
        meta["residual_config"] = meta.pop("config")
        meta["config"] = self.config.to_dict()
        given = resolve_params(self.config.nominal)
        meta["nominal"] = {"set": given.name, "given": given.to_dict(), "values": self.params.to_dict(),
                           "corrections": self.corrections}
        meta["training"] = {**meta["training"], "train_seconds": self.train_seconds, "datasets": self.trained_on,
                            "sample_time": self.sample_time}
        meta["calibration"] = {k: v.to_dict() for k, v in self.calibration.items()}
        return meta, tensors


    @classmethod
    def from_state(cls, meta: dict[str, Any], tensors: dict[str, torch.Tensor], where: str = "model",
                   device: DeviceLike = "cpu") -> "GreyBox":
        """Rebuild a saved grey-box model (``ModelFileError`` naming the problem) on ``device``."""
        try:
            config = GreyBoxConfig.from_dict(meta["config"])
            values = meta["nominal"]["values"]
            missing = sorted(set(Remus100Params().to_dict()) - {"name"} - set(values)) if isinstance(values, dict) else []
            params = Remus100Params.from_dict(values)
        except (KeyError, TypeError, ValueError, OverflowError) as e:
            raise ModelFileError(f"{where}: incompatible grey-box configuration or nominal parameters ({e})") from None
        if missing:  # never filled in from the defaults: the model's physics would silently change
            raise ModelFileError(f"{where}: nominal.values lacks {len(missing)} parameter(s): {', '.join(missing[:20])}"
                                 f"{' ...' if len(missing) > 20 else ''}; a grey-box model file holds its whole "
                                 f"nominal parameter set")
        model = cls(config, device)
        model.params = params
        corrections = meta["nominal"].get("corrections", {})
        if not (isinstance(corrections, dict) and all(isinstance(v, (int, float)) for v in corrections.values())):
            raise ModelFileError(f"{where}: nominal corrections must be an object of numbers")
        model.corrections = {str(k): float(v) for k, v in corrections.items()}
        inner = dict(meta)
        inner["kind"] = meta.get("residual_kind")
        inner["config"] = meta.get("residual_config")
        model.residual = MOGP.from_state(inner, tensors, where, device)
        if model.residual.kind != inner["kind"]:
            raise ModelFileError(f"{where}: the residual GP's configuration is not that of {inner['kind']!r}")
        try:
            model.calibration = tables_from_dict(meta.get("calibration"), where)
        except ValueError as e:
            raise ModelFileError(str(e)) from None
        model.scaler = model.residual.scaler
        model.sample_time = model.residual.sample_time
        if model.sample_time is None or model.scaler is None:
            raise ModelFileError(f"{where}: a grey-box model needs its sample time and scaler")
        if model.sample_time / config.integration_step > MAX_NOMINAL_SUBSTEPS:
            raise ModelFileError(f"{where}: integration_step {config.integration_step:g} s gives more than "
                                 f"{MAX_NOMINAL_SUBSTEPS} RK4 sub-steps per sample of {model.sample_time:g} s; it must "
                                 f"be at least {model.sample_time / MAX_NOMINAL_SUBSTEPS:g} s")
        model.train_seconds = model.residual.train_seconds
        model.trained_on = model.residual.trained_on
        model.nominal = NominalStep(params, config.narx, model.scaler, model.sample_time, config.integration_step)
        return model
