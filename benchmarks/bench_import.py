"""Round trip through the log formats: does a model trained on an imported log equal the model
trained on the native record?

    python benchmarks/bench_import.py --out bench-out/import            # 1000 s record, ~5 min on 2 cores
    python benchmarks/bench_import.py --quick --out bench-out/import    # 600 s record

The native record is the paper's experiment 4 (chirp + ramp on all three inputs, 1.5 s) of
``Remus100-v0``; its first half is the training record. That half is exported

- to **CSV** with what real logs do to data: angles and rates in degrees, the propeller in rpm,
  every time stamp jittered uniformly by +/-20 ms, 1 % of the rows dropped at random, and one
  30 s block of rows removed (a gap: the import splits the record into two segments there);
- to **MATLAB** ``.mat`` (v5 and v7.3) and to a **ROS 2 bag** (MCAP; ``nav_msgs/Odometry`` on
  ``/odom``, the commands as ``std_msgs/Float64MultiArray``), as written,

and imported back with the mapping each export writes (:mod:`remus_io`). An exact MOGP (the
paper's model, :class:`surrogates.mogp.MOGP` with its defaults; ``--restarts N`` gives every
model, the native one included, N starts of the uncoupled stage) is trained on the native
training half and on each import (on its segments: no NARX window crosses the gap), and each is
free-run over the native record's second half (validation) from the same start. A third row
says what the CSV's gap alone costs: the native training half without the same 30 s block
(two records, nothing else changed), the best any import of that log can do.

Compared: the validation RMSE of every output in physical units, each divided by that output's
standard deviation on the native record (so that the six outputs share one scale), averaged
over the outputs. The target: every format within 10 % of the native model's. Beside
it the same measure of 8-step (12 s) predictions from every validation start: a free run of
500 s of this vehicle amplifies small differences between two models many-fold (removing 6 %
of the training rows moved it by +59 %, see ``native_without_the_gap``), the 12 s predictions
much less.

Prints JSON and writes ``OUT/import.json``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from remus_env.collect import paper_halves
from remus_env.dataset import block_rows, without_rows

JITTER = 0.020  # s
HORIZON = 8  # steps (12 s) of the second, steadier comparison
DROP = 0.01
GAP_SECONDS = 30.0
FORMATS = ("csv_messy", "mat_v5", "mat_v73", "bag_mcap")
#: the CSV's defects one at a time (``--formats``): what each costs
CSV_VARIANTS = {"csv_messy": ("jitter", "drop", "gap"), "csv_jitter": ("jitter",), "csv_drop": ("drop",),
                "csv_gap": ("gap",), "csv_clean": ()}


def log(msg: str) -> None:
    print(f"[bench_import {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def gap_rows(t: np.ndarray) -> tuple[int, int]:
    """The rows [a, b) of the 30 s block cut out of the CSV (in the middle of the record)."""
    return block_rows(t, GAP_SECONDS, 0.5)


def messy_csv(path: Path, seed: int, defects: tuple[str, ...] = ("jitter", "drop", "gap")) -> dict[str, Any]:
    """Jitter the time stamps, drop rows and cut a block out of the CSV at ``path`` (rewritten
    in place; ``defects`` says which of the three); returns what was done."""
    import pandas as pd

    rng = np.random.default_rng(seed)
    table = pd.read_csv(path)
    t = table["t"].to_numpy()
    n = len(t)
    a, b = gap_rows(t)
    keep = np.ones(n, dtype=bool)
    if "gap" in defects:
        keep[a:b] = False
    dropped = rng.choice(np.flatnonzero(keep)[1:-1], size=int(round(DROP * n)), replace=False)
    if "drop" in defects:
        keep[dropped] = False
    jitter = rng.uniform(-JITTER, JITTER, n)
    if "jitter" in defects:
        table["t"] = t + jitter
    table = table[keep]
    table.to_csv(path, index=False, float_format="%.17g")
    return {"rows": n, "kept": int(keep.sum()), "defects": list(defects),
            "dropped_rows": int(dropped.size) if "drop" in defects else 0,
            "gap_s": GAP_SECONDS if "gap" in defects else 0.0, "jitter_s": JITTER if "jitter" in defects else 0.0}


def export_and_import(train: Any, fmt: str, folder: Path, seed: int) -> tuple[Any, dict[str, Any]]:
    """``train`` exported as ``fmt`` into ``folder`` and imported back."""
    from remus_io import export_csv, export_mat, import_log
    from remus_io.bag import write_bag

    what: dict[str, Any] = {}
    if fmt in CSV_VARIANTS:
        path = folder / "record.csv"
        export_csv(train, path, angle_unit="deg")
        what = messy_csv(path, seed, CSV_VARIANTS[fmt])
        mapping: Any = path.with_suffix(".toml")
    elif fmt in ("mat_v5", "mat_v73"):
        path = folder / f"record_{fmt}.mat"
        export_mat(train, path, version="5" if fmt == "mat_v5" else "7.3")
        mapping = path.with_suffix(".toml")
    else:
        path = folder / "record_bag"
        mapping = write_bag(train, path, "mcap")
    ds = import_log(path, mapping)
    return ds, {"file": path.name, **what, "samples": len(ds), "segments": len(ds.segments()),
                "report": ds.meta.get("import", {}).get("report")}


def native_record(seconds: float) -> tuple[Any, Any, np.ndarray]:
    """(record, training half, the metric's per-output scale): the paper's experiment 4 of
    ``Remus100-v0`` at 1.5 s, ``seconds`` long, split in half (the round trip's data)."""
    record, train = paper_halves(4, seconds, 1.5)
    return record, train, record.outputs.std(axis=0)


def validation_nrmse(model: Any, record: Any, scale: np.ndarray) -> dict[str, Any]:
    """:func:`surrogates.metrics.validation_nrmse` over :data:`HORIZON` steps."""
    from surrogates.metrics import validation_nrmse as measure

    return measure(model, record, scale, HORIZON)


def main(argv: "list[str] | None" = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="bench-out/import")
    ap.add_argument("--quick", action="store_true", help="a 600 s record (default 1000 s)")
    ap.add_argument("--seconds", type=float, default=None, help="the record's length [s] (overrides --quick)")
    ap.add_argument("--formats", nargs="+", default=list(FORMATS), choices=sorted({*FORMATS, *CSV_VARIANTS}),
                    help="the exports (default: the messy CSV, MAT v5 and v7.3, the bag); csv_jitter, csv_drop, "
                         "csv_gap, csv_clean: one defect of the messy CSV at a time")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--restarts", type=int, default=1,
                    help="MOGPConfig.restarts of every model, the native one included (default 1: the model's default)")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    if args.restarts < 1:
        ap.error(f"--restarts must be >= 1, got {args.restarts}")

    from remus_app.requires import require_or_exit
    from remus_env.files import dumps, write_json

    torch = require_or_exit("torch", "benchmarks/bench_import.py")
    for module in ("pandas", "h5py", "rosbags"):
        require_or_exit(module, "benchmarks/bench_import.py")
    torch.set_num_threads(args.threads)
    from surrogates.training import train as train_model

    def fit(records: list) -> Any:
        """The exact MOGP (the kind's defaults, ``--restarts``) on ``records``."""
        return train_model("mogp", records, settings={"restarts": args.restarts})

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    seconds = args.seconds if args.seconds is not None else 600.0 if args.quick else 1000.0
    record, train, scale = native_record(seconds)
    rows: dict[str, Any] = {}
    t0 = time.perf_counter()
    native = fit([train])
    rows["native"] = {"samples": len(train), "segments": 1, "train_seconds": time.perf_counter() - t0,
                      **validation_nrmse(native, record, scale)}
    log(f"native: nRMSE {rows['native']['nrmse_mean']:.4f}, {HORIZON}-step {rows['native']['horizon_nrmse_mean']:.4f} "
        f"({rows['native']['train_seconds']:.0f} s)")
    if any("gap" in CSV_VARIANTS.get(f, ()) for f in args.formats):
        # what the CSV's gap alone costs: the native samples without the same 30 s block (two
        # records), nothing else changed; the floor of any import of that log
        a, b = gap_rows(train.t)
        t0 = time.perf_counter()
        model = fit(without_rows(train, a, b))
        rows["native_without_the_gap"] = {"samples": len(train) - (b - a), "segments": 2,
                                          "train_seconds": time.perf_counter() - t0,
                                          **validation_nrmse(model, record, scale)}
        row = rows["native_without_the_gap"]
        row["relative_to_native"] = row["nrmse_mean"] / rows["native"]["nrmse_mean"] - 1.0
        row["horizon_relative_to_native"] = row["horizon_nrmse_mean"] / rows["native"]["horizon_nrmse_mean"] - 1.0
        log(f"native without the gap: nRMSE {row['nrmse_mean']:.4f}, {HORIZON}-step {row['horizon_nrmse_mean']:.4f}")
    for fmt in args.formats:
        folder = out / fmt
        folder.mkdir(parents=True, exist_ok=True)
        ds, what = export_and_import(train, fmt, folder, args.seed)
        t0 = time.perf_counter()
        model = fit(ds.segments())
        row = {**what, "train_seconds": time.perf_counter() - t0, **validation_nrmse(model, record, scale)}
        row["relative_to_native"] = row["nrmse_mean"] / rows["native"]["nrmse_mean"] - 1.0
        row["horizon_relative_to_native"] = row["horizon_nrmse_mean"] / rows["native"]["horizon_nrmse_mean"] - 1.0
        rows[fmt] = row
        log(f"{fmt}: {row['samples']} samples in {row['segments']} segment(s), nRMSE {row['nrmse_mean']:.4f} "
            f"({100 * row['relative_to_native']:+.1f} % against native), {HORIZON}-step nRMSE "
            f"{row['horizon_nrmse_mean']:.4f} ({100 * row['horizon_relative_to_native']:+.1f} %)")
    barred = [f for f in args.formats if f in FORMATS]
    worst = max(abs(rows[f]["relative_to_native"]) for f in barred) if barred else None
    doc = {"benchmark": "import", "record": record.name, "record_seconds": seconds, "sample_time": 1.5,
           "train_samples": len(train), "model": "mogp (exact, defaults)" if args.restarts == 1
           else f"mogp (exact, defaults except restarts {args.restarts})", "restarts": args.restarts, "metric":
           "validation free-run RMSE per output / the output's std on the native record, mean over outputs",
           "rows": rows, "bar": {"rule": "every format within 10 % of the native model", "worst_relative": worst,
                                 "met": worst is not None and bool(worst <= 0.10)}}
    write_json(out / "import.json", doc)
    print(dumps(doc))
    return doc


if __name__ == "__main__":
    main()
