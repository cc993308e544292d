"""Why does removing a 30 s block from the training record move the round-trip model by +59 %?
A diagnostic of ``benchmarks/bench_import.py``: a property of the data, or of the fit?

    OMP_NUM_THREADS=1 python studies/import_sensitivity.py --max-iter 40 200 --out bench-out/import_sensitivity   # 14 min
    python studies/import_sensitivity.py --seconds 240 --restarts 1 --positions 0.5   # a quick look

The record, the split and both metrics are bench_import's, imported from it (not copied): the
paper's experiment 4 of ``Remus100-v0`` (1000 s at 1.5 s), its first half trains an exact MOGP
(:class:`surrogates.mogp.MOGP`, defaults except ``restarts`` and ``seed``), and
:func:`bench_import.validation_nrmse` gives the free-run nRMSE over the second half and the
8-step-ahead nRMSE from every validation start. Measured:

1. **fits of the same data**: the native training half with each ``--restarts`` value; with more
   than one restart, once per ``--seeds`` entry (the seed draws the perturbed starts). With one
   restart the seed is not varied: the only random draw of an exact fit is the median
   heuristic's subsample of 400 rows, and a record of at most 400 regressor rows (334 here) is
   drawn whole, so every seed gives the same start and the same fit (the script checks the row
   count and varies the seed too where it is larger);
2. **the 30 s block at other places**: the native training half without a 30 s block centred at
   each ``--positions`` fraction of it, cut as bench_import cuts (the rows whose time lies in
   [t_c - 15 s, t_c + 15 s), the record split into the two segments around it), each with every
   ``--restarts`` value (seed 0). At 0.5 the rows are bench_import's :func:`gap_rows` (checked);
3. **the optimum**: the negative log marginal likelihood (NLL) of every fit, on its own scaled
   data (``model.nll()``) and in physical units (``nll_physical`` = NLL - N sum_d log a_d with
   a_d the min-max scaler's factor of output d: the density of the same targets, comparable
   between scalers of the same data; not between data sets of other sizes, hence also per row);
4. **data or hyperparameters** (no fit, one factorisation each): the gapped data conditioned on
   the native fit's hyperparameters (its scaler too, so the only change is the 20 missing rows)
   and the native data on the gapped fit's hyperparameters and scaler. Their NLLs on the same
   data answer "is the gapped fit at a worse optimum": ``native_hyper_on_gapped_data`` has a
   lower physical NLL on the gapped data than the gapped fit itself exactly when the optimiser
   missed a better optimum that exists;
5. **free-run amplification**: the native fit's hyperparameters multiplied by exp(0.01 z),
   z ~ N(0, 1) per entry (``--jitter`` draws, the data unchanged): how much a 1 % change of the
   hyperparameters moves the two metrics;
6. **the coupling signs**: the coupled stage starts from the uncoupled solution with the signs
   of S taken from the leading eigenvector v1 of the targets' covariance. One output's entry of
   v1 is near zero (surge u: +0.002 on the native half, -0.008 without the block at 0.5), so
   its sign, and with it the sign of every cross-covariance of that output, is decided by a
   hair. ``--flip`` (on by default) refits the native half and the half without the block at
   0.5 (restarts 1) with the sign of the output of smallest |v1| reversed at that start (a
   subclass of :class:`MOGP` overriding its private ``_with_coupling_signs``: a diagnostic, the
   model is unchanged). Every fitted row records v1 and its final S.

Every row has the two metrics, their change against the native fit with one restart (the
table's reference: bench_import's ``native``), the NLL, the L-BFGS-B training time and the
largest |log ratio| of its widths and noise variances against the native fit's (how far its
hyperparameters moved). The JSON is rewritten after every row (a run stopped early keeps what it
measured). Prints JSON and writes ``OUT/import_sensitivity.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from remus_env.collect import paper_halves
from remus_env.dataset import block_rows, without_rows

#: the round trip benchmark's (``benchmarks/bench_import.py``) gap and second measure
GAP_SECONDS = 30.0
HORIZON = 8

#: the fractions of the training half the 30 s block is centred at (0.5: bench_import's)
POSITIONS = (0.2, 0.35, 0.5, 0.65, 0.8)
#: the log-normal spread of the hyperparameter perturbations of item 5
JITTER_SPREAD = 0.01
#: MOGPConfig's default L-BFGS-B iterations of the coupled stage
DEFAULT_MAX_ITER = 40
#: a record with more regressor rows than this draws the median heuristic's subsample at random
MEDIAN_SUBSAMPLE = 400


def log(msg: str) -> None:
    print(f"[import_sensitivity {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def physical_nll(model: Any) -> float:
    """``model.nll()`` in physical units of the targets: NLL - N sum_d log a_d."""
    a = model.scaler.a[: model.scaler.n_outputs]
    return float(model.nll() - model.data.N * np.sum(np.log(a)))


def hyper_vector(model: Any) -> np.ndarray:
    """log widths and log noise variances of ``model``, flat (to say how far two fits are apart)."""
    h = model.hyper
    return np.concatenate([np.log(h.ell.detach().cpu().numpy()).ravel(), np.log(h.noise.detach().cpu().numpy())])


def jittered(model: Any, rng: np.random.Generator) -> Any:
    """``model`` with every width, sensitivity and noise variance times exp(0.01 z), z ~ N(0, 1)."""
    import torch

    from surrogates.mogp import MOGP

    meta, tensors = model.state()
    tensors = dict(tensors)
    for name in ("ell", "S", "noise"):
        t = tensors[name]
        tensors[name] = t * torch.exp(JITTER_SPREAD * torch.as_tensor(rng.normal(size=tuple(t.shape)), dtype=t.dtype))
    return MOGP.from_state(meta, tensors, where="jittered model")


def flipped_mogp(config: Any) -> Any:
    """An exact :class:`MOGP` whose coupled stage starts with the sign of S of the output of
    smallest |v1| reversed (item 6 of the module docstring).

    :param config: its :class:`MOGPConfig`
    """
    from surrogates.kernels import Hyper
    from surrogates.mogp import MOGP

    class FlippedSigns(MOGP):
        def _with_coupling_signs(self, h: Hyper) -> Hyper:
            h = super()._with_coupling_signs(h)
            weakest = int(np.argmin(np.abs(leading_eigenvector(self))))
            S = h.S.clone()
            S[0, weakest] = -S[0, weakest]
            return dataclasses.replace(h, S=S)

    return FlippedSigns(config)


def leading_eigenvector(model: Any) -> np.ndarray:
    """v1 of the covariance of ``model``'s scaled training targets, signed as the model signs it."""
    lam, vec = np.linalg.eigh(np.cov(model.data.Y.cpu().numpy().T))
    return vec[:, -1] * np.sign(vec[:, -1].sum() or 1.0)


def summarise(rows: dict[str, Any]) -> dict[str, Any]:
    """The spreads the question is about, from the rows: for each fitting setting (restarts,
    max_iter) the native fits and the gapped fits (min, max of both metrics), and every gapped fit
    against the native fit of the same setting (seed 0) rather than the reference.

    :param rows: the measured rows (``doc["rows"]``)
    """
    groups: dict[str, dict[str, list[str]]] = {}
    for name, row in rows.items():
        if "restarts" not in row:
            continue  # the swaps and the jitter: no fit
        setting = f"restarts {row['restarts']}, max_iter {row['max_iter']}" + (", sign flipped" if "flipped_sign_of" in row
                                                                              else "")
        groups.setdefault(setting, {"native": [], "gapped": []})["native" if row["data"] == "native" else "gapped"]\
            .append(name)
    out: dict[str, Any] = {}
    for setting, names in groups.items():
        entry: dict[str, Any] = {}
        for kind, members in names.items():
            if members:
                entry[kind] = {key: [min(rows[m][key] for m in members), max(rows[m][key] for m in members)]
                               for key in ("nrmse_mean", "horizon_nrmse_mean")} | {"fits": members}
        base = next((m for m in names["native"] if rows[m]["seed"] == 0), None)
        if base is not None:
            entry["gapped_vs_same_setting_native"] = {
                m: {"free_run": rows[m]["nrmse_mean"] / rows[base]["nrmse_mean"] - 1.0,
                    "horizon": rows[m]["horizon_nrmse_mean"] / rows[base]["horizon_nrmse_mean"] - 1.0}
                for m in names["gapped"]}
        out[setting] = entry
    return out


def main(argv: "list[str] | None" = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="bench-out/import_sensitivity")
    ap.add_argument("--seconds", type=float, default=1000.0, help="the record's length [s] (bench_import's: 1000)")
    ap.add_argument("--restarts", type=int, nargs="+", default=[1, 3],
                    help="MOGPConfig.restarts values (default 1 3; 1, the reference, is always fitted)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2],
                    help="seeds of the native fits where the seed changes the start "
                         "(default 0 1 2; 0 always: the gapped fits use it)")
    ap.add_argument("--positions", type=float, nargs="+", default=list(POSITIONS),
                    help="centres of the 30 s block, fractions of the training half (default 0.2 0.35 0.5 0.65 0.8)")
    ap.add_argument("--jitter", type=int, default=3, help="draws of the 1 %% hyperparameter perturbation (0: none)")
    ap.add_argument("--max-iter", type=int, nargs="+", default=[DEFAULT_MAX_ITER],
                    help="MOGPConfig.max_iter values (coupled stage); each other than the default adds a native "
                         "and a gapped fit (block at 0.5) with restarts 1")
    ap.add_argument("--flip", action=argparse.BooleanOptionalAction, default=True,
                    help="the two fits with the weakest output's coupling sign reversed (item 6; default on)")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    if any(r < 1 for r in args.restarts) or any(s < 0 for s in args.seeds) or args.jitter < 0 \
            or any(i < 1 for i in args.max_iter):
        ap.error("--restarts and --max-iter must be >= 1, --seeds and --jitter >= 0")

    from remus_app.requires import require_or_exit
    from remus_env.files import dumps, write_json

    torch = require_or_exit("torch", "studies/import_sensitivity.py")
    torch.set_num_threads(args.threads)
    from surrogates.metrics import validation_nrmse
    from surrogates.mogp import MOGP, MOGPConfig

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    record, train = paper_halves(4, args.seconds, 1.5)
    scale = record.outputs.std(axis=0)
    cuts = {p: block_rows(train.t, GAP_SECONDS, p) for p in args.positions}
    t_start = time.perf_counter()
    rows: dict[str, Any] = {}
    models: dict[str, Any] = {}
    doc: dict[str, Any] = {
        "benchmark": "import_sensitivity", "record": record.name, "record_seconds": args.seconds, "sample_time": 1.5,
        "train_samples": len(train), "model": "mogp (exact, defaults except restarts and seed)",
        "metric": "surrogates.metrics.validation_nrmse", "horizon_steps": HORIZON, "reference": "native_r1_s0",
        "blocks": {str(p): {"rows": list(ab), "t_s": [float(train.t[ab[0]]), float(train.t[ab[1] - 1])]}
                   for p, ab in cuts.items()},
        "rows": rows}

    def record_row(name: str, model: Any, what: dict[str, Any], train_seconds: "float | None" = None) -> None:
        row: dict[str, Any] = {**what, "rows": int(model.data.N), "nll": float(model.nll()),
                               "nll_physical": physical_nll(model)}
        row["nll_physical_per_row"] = row["nll_physical"] / row["rows"]
        if train_seconds is not None:
            row["train_seconds"] = train_seconds
        row.update(validation_nrmse(model, record, scale, HORIZON))
        ref = row if name == "native_r1_s0" else rows.get("native_r1_s0")
        if ref is not None:
            row["relative_to_native"] = row["nrmse_mean"] / ref["nrmse_mean"] - 1.0
            row["horizon_relative_to_native"] = row["horizon_nrmse_mean"] / ref["horizon_nrmse_mean"] - 1.0
            reference = model if name == "native_r1_s0" else models["native_r1_s0"]
            row["hyper_max_abs_log_ratio"] = float(np.max(np.abs(hyper_vector(model) - hyper_vector(reference))))
        rows[name] = row
        models[name] = model
        rel = (f" ({100 * row['relative_to_native']:+.1f} %, 8-step {100 * row['horizon_relative_to_native']:+.1f} %)"
               if "relative_to_native" in row else "")
        log(f"{name}: nRMSE {row['nrmse_mean']:.4f}, 8-step {row['horizon_nrmse_mean']:.4f}{rel}, "
            f"NLL {row['nll']:.2f} (physical {row['nll_physical']:.2f})"
            + (f", {train_seconds:.0f} s" if train_seconds is not None else ""))
        doc["wall_seconds"] = time.perf_counter() - t_start
        write_json(out / "import_sensitivity.json", doc)

    def fit(name: str, records: list[Any], restarts: int, seed: int, what: dict[str, Any],
            max_iter: int = DEFAULT_MAX_ITER, flip: bool = False) -> None:
        t0 = time.perf_counter()
        config = MOGPConfig(restarts=restarts, seed=seed, max_iter=max_iter)
        model = (flipped_mogp(config) if flip else MOGP(config)).fit(records)
        history = model.history
        what = {**what, "restarts": restarts, "seed": seed, "max_iter": max_iter, "evaluations": len(history),
                "nll_drop_last_10_evaluations": float(history[-11] - min(history[-10:])) if len(history) > 10 else None,
                "v1": leading_eigenvector(model).tolist(), "S": model.hyper.S.detach().cpu().numpy().tolist(),
                **({"flipped_sign_of": model.scaler.outputs[int(np.argmin(np.abs(leading_eigenvector(model))))]}
                   if flip else {})}
        record_row(name, model, what, time.perf_counter() - t0)

    def gapped(p: float) -> list[Any]:
        return without_rows(train, *cuts[p])

    # the reference first (and the rows that reproduce bench_import's two), then the rest
    restarts = sorted({1, *args.restarts})
    seed_matters_single = len(train) - MOGPConfig().narx.max_lag > MEDIAN_SUBSAMPLE
    order = sorted(args.positions, key=lambda p: (p != 0.5, p))
    for r in restarts:
        seeds = {0, *args.seeds} if (r > 1 or seed_matters_single) else {0}
        for s in sorted(seeds):
            fit(f"native_r{r}_s{s}", [train], r, s, {"data": "native", "samples": len(train)})
        for p in order:
            a, b = cuts[p]
            fit(f"gap{p:g}_r{r}", gapped(p), r, 0,
                {"data": f"native without the 30 s block at {p:g}", "samples": len(train) - (b - a), "position": p})
            # data or hyperparameters: swap them between the two fits
            native = f"native_r{r}_s0"
            record_row(f"gap{p:g}_r{r}_data_native_hyper", models[native].conditioned(gapped(p)),
                       {"data": f"gapped at {p:g}", "hyper": native, "position": p})
            record_row(f"native_data_gap{p:g}_r{r}_hyper", models[f"gap{p:g}_r{r}"].conditioned([train]),
                       {"data": "native", "hyper": f"gap{p:g}_r{r}", "position": p})
            if r == 1 and p == order[0]:
                rng = np.random.default_rng(0)
                for j in range(args.jitter):
                    record_row(f"native_r1_s0_jitter{j}", jittered(models["native_r1_s0"], rng),
                               {"data": "native", "hyper": f"native_r1_s0 x exp({JITTER_SPREAD} z), draw {j}"})
    for it in sorted(set(args.max_iter) - {DEFAULT_MAX_ITER}):
        p = 0.5 if 0.5 in cuts else order[0]
        a, b = cuts[p]
        fit(f"native_r1_s0_it{it}", [train], 1, 0, {"data": "native", "samples": len(train)}, it)
        fit(f"gap{p:g}_r1_it{it}", gapped(p), 1, 0,
            {"data": f"native without the 30 s block at {p:g}", "samples": len(train) - (b - a), "position": p}, it)
    if args.flip:
        p = 0.5 if 0.5 in cuts else order[0]
        a, b = cuts[p]
        fit("native_r1_s0_flip", [train], 1, 0, {"data": "native", "samples": len(train)}, flip=True)
        fit(f"gap{p:g}_r1_flip", gapped(p), 1, 0,
            {"data": f"native without the 30 s block at {p:g}", "samples": len(train) - (b - a), "position": p},
            flip=True)
    doc["summary"] = summarise(rows)
    doc["wall_seconds"] = time.perf_counter() - t_start
    write_json(out / "import_sensitivity.json", doc)
    print(dumps(doc))
    return doc


if __name__ == "__main__":
    main()
