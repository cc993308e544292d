"""How exact must a model and its start state be to predict 12 s ahead on the held-out manoeuvres?
A diagnostic of ``benchmarks/bench_horizon.py``: the targets there (median heading error
<= 2 deg, 90th percentile <= 8 deg after 24 steps of 0.5 s) and the 90-98 % band, measured on the
true physics itself.

    python studies/horizon_sensitivity.py --out bench-out/horizon_sensitivity   # about 1 min

The predictions are bench_horizon's (:func:`bench_horizon.physics_ahead`, imported, not copied):
from every start of each standard manoeuvre (:func:`remus_env.manoeuvres.standard_manoeuvres`,
the benchmark's test records), 24 steps of the first-principles model with the record's commands
held over each sample (open loop: the record's autopilot does not fly the prediction), scored
against the record at the horizon. Three things are measured:

1. **The linearised growth rates** at straight, level cruise (u = ``cruise_speed`` at 1500 rpm,
   every other state 0, fins 0): the eigenvalues of d(nu_dot)/d(nu) of the velocity states and
   roll/pitch (central differences of :func:`remus_env.dynamics.state_derivative`), the sway-yaw
   block (v, r) on its own, and e^(lambda_max T) over the horizon T: what an error grows by.
2. **Start-state error**: the true physics (the simulator that made the records) started from the
   record's state plus N(0, (s sigma)^2) per state, sigma the sensor layer's noise of that state
   (:data:`remus_env.sensors.DEFAULTS`: DVL 0.01 m/s for u v w, AHRS 0.001 rad/s for p q r and
   0.002 rad for phi theta psi, depth 0.02 m for z; x and y 0: no regressor reads them), for each
   ``--noise-scales`` entry s. A model can be no better than this with a start state known to s sigma.
3. **Model error**: the true start state, but every hydrodynamic and fin coefficient off by +/-e
   (:func:`surrogates.greybox.perturbed_params`, signs from seed 1, as the benchmark's nominal set
   at e = 0.3), for each ``--coefficient-errors`` entry e: a model whose one-step error is that
   small, stepped over 24 samples.

Per case and manoeuvre, and pooled over the five as bench_horizon pools them: the median and 90th
percentile of the depth error and the heading error at the horizon. Prints JSON and writes
``OUT/horizon_sensitivity.json`` (atomically).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from remus_env.files import dumps, write_json
from remus_env.tasks import wrap_angle
from surrogates.horizon import physics_ahead

#: the signs of the planning benchmark's nominal set (:data:`surrogates.registry.PLANNING_NOMINAL`)
NOMINAL_SEED = 1

#: the benchmark's targets on the held-out manoeuvres at 12 s (median, 90th percentile)
BARS = {"depth_error_median": 0.2, "depth_error_p90": 1.0, "heading_error_median_deg": 2.0,
        "heading_error_p90_deg": 8.0}


def sensor_sigma() -> np.ndarray:
    """(12,) the sensor layer's white-noise standard deviation of each state (module docstring)."""
    from remus_env.sensors import DEFAULTS

    dvl, ahrs, depth = DEFAULTS["dvl"]["noise"], DEFAULTS["ahrs"], DEFAULTS["depth"]["noise"]
    rate, att = ahrs["rate_noise"], ahrs["attitude_noise"]
    return np.array([dvl, dvl, dvl, rate, rate, rate, 0.0, 0.0, depth, att, att, att], dtype=float)


def growth_rates(rpm: float = 1500.0) -> dict[str, Any]:
    """Eigenvalues of the linearised velocity and attitude dynamics at straight, level cruise."""
    from remus_env.dynamics import state_derivative
    from remus_env.params import resolve_params
    from remus_env.simulator import cruise_speed

    p = resolve_params(None)
    x0 = np.zeros(12)
    x0[0] = cruise_speed(p, rpm)
    c = np.array([rpm, 0.0, 0.0])
    J = np.zeros((12, 12))
    for j in range(12):
        e = np.zeros(12)
        e[j] = 1e-6
        J[:, j] = (state_derivative(x0 + e, c, p) - state_derivative(x0 - e, c, p)) / 2e-6
    keep = [0, 1, 2, 3, 4, 5, 9, 10]  # u v w p q r phi theta: what the dynamics depend on
    lam = np.linalg.eigvals(J[np.ix_(keep, keep)])
    sway_yaw = np.linalg.eigvals(J[np.ix_([1, 5], [1, 5])])
    return {"rpm": rpm, "u": float(x0[0]),
            "eigenvalues_real": sorted(float(v) for v in lam.real),
            "eigenvalues": [[float(v.real), float(v.imag)] for v in sorted(lam, key=lambda z: z.real)],
            "sway_yaw_eigenvalues": sorted(float(v) for v in sway_yaw.real),
            "max_real": float(lam.real.max())}


def errors_at_horizon(params: Any, records: list, horizon: int, start_noise: "np.ndarray | None",
                      seed: int) -> dict[str, Any]:
    """Depth and heading errors at the horizon of the physics under ``params`` from every start
    (states plus ``start_noise`` x N(0, 1) when given), per record and pooled."""
    def summary(dz: np.ndarray, dpsi: np.ndarray) -> dict[str, float]:
        return {"runs": int(len(dz)), "depth_error_median": float(np.median(dz)),
                "depth_error_p90": float(np.quantile(dz, 0.9)),
                "heading_error_median_deg": float(np.median(dpsi)),
                "heading_error_p90_deg": float(np.quantile(dpsi, 0.9))}

    per, all_dz, all_dpsi = {}, [], []
    for i, ds in enumerate(records):
        start = ds
        if start_noise is not None:
            rng = np.random.default_rng([seed, i])
            start = dataclasses.replace(ds, states=ds.states + rng.normal(size=ds.states.shape) * start_noise)
        ph = physics_ahead(params, start, horizon)  # starts from start's states, the record's commands
        idx = ph["starts"][:, None] + np.arange(horizon)[None, :]
        truth = ds.states[idx]
        dz = np.abs(ph["states"][:, -1, 8] - truth[:, -1, 8])
        dpsi = np.degrees(np.abs(wrap_angle(ph["states"][:, -1, 11] - truth[:, -1, 11])))
        per[ds.name] = summary(dz, dpsi)
        all_dz.append(dz)
        all_dpsi.append(dpsi)
    pooled = summary(np.concatenate(all_dz), np.concatenate(all_dpsi))
    pooled["meets_bars"] = {k: bool(pooled[k] <= v) for k, v in BARS.items()}
    return {"pooled": pooled, "manoeuvres": per}


def write(out: "Path | None", result: dict[str, Any]) -> None:
    if out is None:
        return
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "horizon_sensitivity.json", result)


def main(argv: "list[str] | None" = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="bench-out/horizon_sensitivity", help="folder for horizon_sensitivity.json")
    ap.add_argument("--horizon", type=int, default=24, help="steps ahead (default 24: 12 s, the horizon benchmark's)")
    ap.add_argument("--noise-scales", type=float, nargs="+", default=[1e-4, 1e-3, 1e-2, 1e-1, 1.0],
                    help="start-state noise in units of the sensor layer's noise (default 1e-4 ... 1)")
    ap.add_argument("--coefficient-errors", type=float, nargs="+", default=[1e-4, 1e-3, 1e-2, 0.1, 0.3],
                    help="relative error of every hydrodynamic and fin coefficient (default 1e-4 ... 0.3)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    from remus_env.manoeuvres import standard_manoeuvres
    from remus_env.params import resolve_params
    from surrogates.greybox import perturbed_params

    t0 = time.perf_counter()
    records = standard_manoeuvres(sample_time=0.5, seed=args.seed + 1)  # bench_horizon's test records
    H = args.horizon
    rates = growth_rates()
    sigma = sensor_sigma()
    result: dict[str, Any] = {
        "benchmark": "horizon_sensitivity", "horizon_steps": H, "sample_time": 0.5, "horizon_seconds": H * 0.5,
        "bars": BARS, "growth": {**rates, "amplification_over_horizon": float(np.exp(rates["max_real"] * H * 0.5))},
        "sensor_sigma": dict(zip(("u", "v", "w", "p", "q", "r", "x", "y", "z", "phi", "theta", "psi"),
                                 sigma.tolist())),
        "true_physics": errors_at_horizon(resolve_params(None), records, H, None, args.seed),
        "start_noise": {}, "coefficient_error": {},
    }
    out = Path(args.out) if args.out else None
    for s in args.noise_scales:
        result["start_noise"][f"{s:g}"] = errors_at_horizon(resolve_params(None), records, H, s * sigma, args.seed)
        write(out, result)
    for e in args.coefficient_errors:
        params = resolve_params(perturbed_params(e, seed=NOMINAL_SEED))
        result["coefficient_error"][f"{e:g}"] = errors_at_horizon(params, records, H, None, args.seed)
        write(out, result)
    result["seconds"] = time.perf_counter() - t0
    write(out, result)
    print(dumps(result), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
