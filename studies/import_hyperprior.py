"""Does a hyperprior (MAP instead of ML-II) make the round-trip MOGP stable against a 30 s gap?
A diagnostic of ``benchmarks/bench_import.py`` after ``studies/import_sensitivity.py``.

    OMP_NUM_THREADS=1 python studies/import_hyperprior.py --priors none ell=0.5,S=0.5,noise=0.5 gamma_ell=3 \\
        --out bench-out/import_hyperprior                           # about 3.5 min per setting
    OMP_NUM_THREADS=1 python studies/import_hyperprior.py --swap ell=0.5,S=0.5,noise=0.5 --out ...   # no refit

import_sensitivity found the +59 % of the gapped fit to be the exact MOGP's maximum-likelihood
(ML-II) choice of hyperparameters on a flat, multimodal likelihood. The textbook remedy is a prior
on the hyperparameters. :class:`MAPMOGP` trains the project's exact MOGP (:class:`surrogates.mogp.MOGP`,
``MOGPConfig(restarts=1, seed=0)``, both stages) on NLL + the negative log prior, with
independent priors centred on **each data set's own** heuristic start
(:meth:`~surrogates.mogp.MOGP.initial_hyper`: median-heuristic widths, S from the targets'
covariance, noise at 1 % of each output's variance), never on the native fit:

- ``ell=s,S=s,noise=s``: a Gaussian of standard deviation s on the log of each width, of each
  |S| entry (sign free) and of each noise variance (log-normal priors; a block not named has none);
- ``gamma_ell=a``: a Gamma(a, b) density on each width (the convention of GPyTorch's
  ``GammaPrior``, no Jacobian), its mode (a - 1) / b at the heuristic width.

The penalty is a term of the optimised objective only: ``model.nll()`` stays the likelihood. The
record, the split, the block cutting (:func:`import_sensitivity.block_rows`; at 0.5 bench_import's
``gap_rows``, checked) and the two metrics (:func:`bench_import.validation_nrmse`: free run and
8-step-ahead nRMSE on the validation half) are imported, not copied. Per ``--priors`` setting: the
native training half and the half without the 30 s block at each ``--positions`` fraction, each
fitted; every row has both metrics, their change against that setting's native fit, the NLL, the
prior's value and how far the hyperparameters moved (from the prior's centre; between the gapped
and the native fit). The JSON is rewritten after every fit, and a setting already in ``--out``'s
file is kept (a rerun adds to it).

``--swap``: per setting, the native fit's hyperparameters and scaler conditioned on each gapped
half without a refit (:func:`import_sensitivity.conditioned`): how much the missing rows move the
metrics on their own, whatever the optimiser does. Written to ``OUT/import_hyperprior_swap.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from remus_env import files
from remus_env.collect import paper_halves
from remus_env.dataset import block_rows, without_rows
from surrogates.hyperprior import HyperPrior
from surrogates.metrics import validation_nrmse
from surrogates.mogp import MOGP, MOGPConfig

#: the round trip benchmark's (``benchmarks/bench_import.py``) gap and second measure, and the
#: positions of the gap ``studies/import_sensitivity.py`` cuts at
GAP_SECONDS = 30.0
HORIZON = 8
POSITIONS = (0.2, 0.35, 0.5, 0.65, 0.8)


def fit(records: list, prior: str) -> MOGP:
    """The exact MOGP (restarts 1, seed 0) on ``records``, by MAP under ``prior`` (``"none"``: ML-II)."""
    return MOGP(MOGPConfig(restarts=1, seed=0, hyperprior=prior)).fit(records)


def native_record() -> tuple[Any, Any, np.ndarray]:
    """(record, training half, per-output scale): the round trip's 1000 s record."""
    record, train = paper_halves(4, 1000.0, 1.5)
    return record, train, record.outputs.std(axis=0)


def gapped(train: Any, p: float) -> list:
    return without_rows(train, *block_rows(train.t, GAP_SECONDS, p))


def write_json(path: Path, doc: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    files.write_json(path, doc)


def run_priors(specs: list, positions: list, out: Path) -> None:
    record, train, scale = native_record()
    doc = json.loads(out.read_text()) if out.exists() else {}
    for spec in specs:
        prior = HyperPrior.parse(spec)
        res = doc.setdefault(spec, {})
        todo = [("native", None)] + [(f"gap{p:g}", p) for p in positions]
        for name, p in todo:
            recs = [train] if p is None else gapped(train, p)
            t0 = time.perf_counter()
            model = fit(recs, spec)
            tfit = time.perf_counter() - t0
            m = validation_nrmse(model, record, scale, HORIZON)
            teval = time.perf_counter() - t0 - tfit
            h = model.hyper
            row = {"nrmse_mean": m["nrmse_mean"], "horizon_nrmse_mean": m["horizon_nrmse_mean"],
                   "diverged": m["diverged"], "fit_s": tfit, "eval_s": teval, "nll": float(model.nll()),
                   "log_ell": np.log(h.ell.numpy()).ravel().tolist(), "S": h.S.numpy().ravel().tolist(),
                   "log_noise": np.log(h.noise.numpy()).tolist(), "rows": int(model.data.N)}
            if prior is not None and model.prior_centre is not None:
                row["neg_log_prior"] = float(prior.neg_log_prior(h, model.prior_centre))
                c = model.prior_centre
                row["max_abs_log_dev_from_centre"] = {
                    k: float(np.max(np.abs(np.log(np.abs(getattr(h, k).numpy())) - np.log(np.abs(getattr(c, k).numpy())))))
                    for k in ("ell", "S", "noise")}
            if name != "native" and "native" in res:
                nat = res["native"]
                row["rel_free"] = row["nrmse_mean"] / nat["nrmse_mean"] - 1
                row["rel_horizon"] = row["horizon_nrmse_mean"] / nat["horizon_nrmse_mean"] - 1
                row["hyper_max_abs_log_ratio_vs_native"] = float(np.max(np.abs(
                    np.array(row["log_ell"] + row["log_noise"]) - np.array(nat["log_ell"] + nat["log_noise"]))))
            res[name] = row
            write_json(out, doc)
            print(f"[{time.strftime('%H:%M:%S')}] {spec} {name}: nrmse {row['nrmse_mean']:.4f} "
                  f"hor {row['horizon_nrmse_mean']:.4f}"
                  + (f" ({100 * row['rel_free']:+.1f} %, {100 * row['rel_horizon']:+.1f} %)" if "rel_free" in row else "")
                  + f" fit {tfit:.0f}s eval {teval:.0f}s nll {row['nll']:.1f}", file=sys.stderr, flush=True)


def run_swap(specs: list, positions: list, out: Path) -> None:
    record, train, scale = native_record()
    doc: dict[str, Any] = {}
    for spec in specs:
        nat = fit([train], spec)
        base = validation_nrmse(nat, record, scale, HORIZON)
        doc[spec] = {"native": [base["nrmse_mean"], base["horizon_nrmse_mean"]]}
        for p in positions:
            m = nat.conditioned(gapped(train, p))
            r = validation_nrmse(m, record, scale, HORIZON)
            doc[spec][f"gap{p:g}_native_hyper"] = [r["nrmse_mean"], r["horizon_nrmse_mean"],
                                                  r["nrmse_mean"] / base["nrmse_mean"] - 1,
                                                  r["horizon_nrmse_mean"] / base["horizon_nrmse_mean"] - 1]
            write_json(out, doc)


def main(argv: "list[str] | None" = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--priors", nargs="+", default=["none", "ell=0.5,S=0.5,noise=0.5"])
    ap.add_argument("--swap", nargs="+", default=None, metavar="PRIOR",
                    help="instead: the native fit's hyperparameters on each gapped half (no refit)")
    ap.add_argument("--positions", type=float, nargs="+", default=list(POSITIONS))
    ap.add_argument("--out", default="bench-out/import_hyperprior")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    for spec in args.swap or args.priors:
        HyperPrior.parse(spec)  # a bad spec fails before the first fit
    out = Path(args.out)
    if args.swap:
        run_swap(args.swap, args.positions, out / "import_hyperprior_swap.json")
    else:
        run_priors(args.priors, args.positions, out / "import_hyperprior.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
