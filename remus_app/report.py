"""``report.md`` and the study figures, generated from ``results.json`` only.

Every number in the report is read from the results document (no hand-typed results); the
paper's own numbers come from :mod:`remus_app.paper_results`, model titles from
:mod:`surrogates.registry`. Figures are drawn from the
units' ``freerun.npz`` files:

- ``figures/freerun_<dataset>.png``: every model's free run against the simulator, the
  MOGP's naive +/-2 sigma band (the paper's GP vs RNN1 vs RNN2 simulation figure);
- ``figures/sensitivity.png``: RMSE and MAE against record length (the paper's
  training-size figures);
- per unit, under ``runs/<dataset>/<model>_seed<s>/``: ``one_step.png`` (training fit and
  validation, one step ahead, +/-2 sigma; GP models), ``freerun_naive.png`` and, where run,
  ``freerun_taylor.png``.

A ``freerun.npz`` that cannot be read (missing arrays, a truncated or foreign file) is an
:class:`ArtefactError` naming the file, never a raw numpy or zipfile traceback; units whose
entry in ``results.json`` is an error are not drawn. :func:`render_report` draws the figures
and returns the text without writing ``report.md``, so that :func:`remus_app.study.run_study`
writes ``results.json`` and ``report.md`` together, after everything was read.
"""

from __future__ import annotations

import json
import os
import sys
import zipfile
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from remus_env.files import atomic_write, save_figure
from surrogates import registry

from .paper_results import PAPER, PAPER_AVERAGE, PAPER_MODELS, paper_value, sample_std
from .requires import UsageError

#: the arrays of a unit's ``freerun.npz`` that the figures use
FREERUN_ARRAYS = ("t", "truth", "mean", "var")


class ArtefactError(UsageError):
    """A file the report is drawn from cannot be read; the message names it and the fix (rerun
    the study with ``--resume``, which reruns a unit whose artefacts changed). One line on the
    command line, like every :class:`~remus_app.requires.UsageError`."""


def load_freerun(path: Path) -> dict[str, np.ndarray]:
    """The figure arrays (:data:`FREERUN_ARRAYS`) of a unit's ``freerun.npz``.

    :param path: the file
    :raises ArtefactError: missing, truncated, not an ``.npz``, or lacking an array
    """
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in FREERUN_ARRAYS if k not in z.files]
            if missing:
                raise ArtefactError(f"remus reproduce: {path} lacks the arrays {missing}; rerun with --resume")
            arrays = {k: np.asarray(z[k], dtype=float) for k in FREERUN_ARRAYS}
    except ArtefactError:
        raise
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as e:
        raise ArtefactError(f"remus reproduce: cannot read {path} ({type(e).__name__}: {e}); "
                            "rerun with --resume") from None
    n = len(arrays["t"])
    if any(a.shape[:1] != (n,) for a in arrays.values()):
        raise ArtefactError(f"remus reproduce: {path} has arrays of different lengths; rerun with --resume")
    return arrays


def title(model: str) -> str:
    """The registry's title of a model kind (the key itself for a kind no longer registered)."""
    kind = registry.KINDS.get(model)
    return kind.title if kind is not None else model

METRIC_SHORT = {"rmse": "RMSE", "mae": "MAE", "sse": "PRESS (sse)"}
METRIC_TITLES = {"rmse": "RMSE", "mae": "MAE", "sse": "PRESS (sum of squared free-run errors, `sse`)"}


def _fmt(x: Any) -> str:
    if x is None:
        return "—"
    if isinstance(x, str):
        return x
    if not np.isfinite(x):
        return "inf"
    return f"{x:.3g}" if abs(x) >= 1e-3 or x == 0 else f"{x:.2e}"


def _cell(entry: dict[str, Any], metric: str, units: str = "normalised") -> str:
    if entry.get("error"):
        return "failed"
    src = entry if units == "normalised" else entry.get("physical", {})
    value = src.get(metric)
    if value is None and entry.get("diverged"):
        return "diverged"
    return _fmt(value)


def metric_table(results: dict[str, Any], metric: str, units: str = "normalised") -> str:
    """One paper-style table: experiments as rows, our models then the paper's as columns."""
    models = list(results["experiments"][0]["models"]) if results["experiments"] else []
    paper_cols = [m for m in PAPER_MODELS] if metric in PAPER else []
    head = ["exp.", "experiment"] + [title(m) for m in models] + [f"paper {title(m)}" for m in paper_cols]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for e in results["experiments"]:
        row = [str(e["id"]), e["name"]] + [_cell(e["models"][m], metric, units) for m in models]
        row += [_fmt(paper_value(metric, m, e["id"])) for m in paper_cols]
        lines.append("| " + " | ".join(row) + " |")
    avg = results["average"]
    src = (lambda m: avg[m]) if units == "normalised" else (lambda m: avg[m].get("physical", {}))
    ids = [e["id"] for e in results["experiments"]]
    full = sorted(ids) == list(range(1, 9))
    row = ["", "**average**"] + [_avg_cell(src(m), metric) for m in models]
    row += [_fmt(PAPER_AVERAGE[metric][m]) if full else _fmt(_paper_mean(metric, m, ids)) for m in paper_cols]
    lines.append("| " + " | ".join(row) + " |")
    row = ["", "sample std"] + [_fmt((src(m).get("std") or {}).get(metric)) for m in models]
    row += [_fmt(sample_std(metric, m)) if full else _fmt(_paper_std(metric, m, ids)) for m in paper_cols]
    lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def _avg_cell(doc: dict[str, Any], metric: str) -> str:
    v = doc.get(metric)
    if v is None and metric in (doc.get("finite_only") or {}):
        fo = doc["finite_only"][metric]
        return f"— ({_fmt(fo['mean'])} over {fo['n']} finite)"
    return f"**{_fmt(v)}**"


def _paper_values(metric: str, model: str, ids: Sequence[int]) -> "list[float] | None":
    vals = [paper_value(metric, model, i) for i in ids]
    return [v for v in vals if v is not None] if None not in vals else None


def _paper_mean(metric: str, model: str, ids: Sequence[int]) -> "float | None":
    vals = _paper_values(metric, model, ids)
    return float(np.mean(vals)) if vals else None


def _paper_std(metric: str, model: str, ids: Sequence[int]) -> "float | None":
    vals = _paper_values(metric, model, ids)
    return float(np.std(vals, ddof=1)) if vals and len(vals) > 1 else None


def summary_table(results: dict[str, Any]) -> str:
    """Averages over the experiments, one row per model, beside the paper's averages
    (normalised units; the paper's units are not stated)."""
    avg = results["average"]
    ids = sorted(e["id"] for e in results["experiments"])
    full = ids == list(range(1, 9))
    lines = ["| model | RMSE | MAE | PRESS (sse) | ±2σ coverage (naive) | paper RMSE | paper MAE | paper PRESS |",
             "|---|---|---|---|---|---|---|---|"]
    for m, a in avg.items():
        ours = [_avg_cell(a, k).strip("*") + _spread(a, k) for k in ("rmse", "mae", "sse")]
        cov = _pct(a.get("coverage_2sigma")) if "coverage_2sigma" in a else "— (no variance)"
        paper = [(_fmt(PAPER_AVERAGE[k][m]) if full else _fmt(_paper_mean(k, m, ids))) if m in PAPER_MODELS else "—"
                 for k in ("rmse", "mae", "sse")]
        lines.append(f"| {title(m)} | " + " | ".join(ours + [cov] + paper) + " |")
    return "\n".join(lines)


def _spread(avg: dict[str, Any], key: str) -> str:
    """' ± s (n seeds)' where the average has a seed-to-seed standard deviation."""
    std = (avg.get("seed_std") or {}).get(key)
    n = len((avg.get("per_seed") or {}).get(key) or [])
    return f" ± {_fmt(std)} ({n} seeds)" if std is not None and n > 1 else ""


def sensitivity_table(results: dict[str, Any], units: str = "normalised") -> str:
    rows = results["sensitivity"]
    if not rows:
        return "(no sensitivity study in this run)"
    models = list(rows[0]["models"])
    head = ["record [s]", "training samples"] + [f"{title(m)} {k.upper()}" for k in ("rmse", "mae") for m in models]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        n_train = _train_samples(r)
        cells = [f"{r['record_seconds']:g}", n_train]
        cells += [_cell(r["models"][m], k, units) for k in ("rmse", "mae") for m in models]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _train_samples(row: dict[str, Any]) -> str:
    counts = {r.get("train_samples") for r in row["models"].values()} - {None}
    return "/".join(str(c) for c in sorted(counts)) or "—"


def claims(results: dict[str, Any]) -> list[str]:
    """Plain statements of whether this run confirms the paper's claims, with the numbers."""
    out = []
    avg = results["average"]
    have = [m for m in ("mogp", "rnn1", "rnn2") if m in avg]
    if len(have) == 3:
        for metric in ("rmse", "mae", "sse"):
            got = {m: avg[m].get(metric) for m in have}
            vals = {m: float(v) for m, v in got.items() if v is not None}
            if len(vals) < len(got):
                out.append(f"- Average {METRIC_SHORT[metric]}: not comparable (a model diverged or failed on some "
                           "experiment: " + ", ".join(f"{title(m)} {_avg_cell(avg[m], metric)}" for m in have) + ").")
                continue
            best = min(vals, key=lambda m: vals[m])
            verdict = "**confirmed**" if best == "mogp" else "**not confirmed**"
            out.append(f"- Paper: the GP has the lowest average {METRIC_SHORT[metric]}. Here: "
                       + ", ".join(f"{title(m)} {_fmt(v)}{_spread(avg[m], metric)}" for m, v in vals.items())
                       + f" → {verdict} (lowest: {title(best)}).")
    sens = results["sensitivity"]
    if len(sens) >= 2 and all(m in sens[0]["models"] for m in ("mogp", "rnn1", "rnn2")):
        def ratio(row: dict[str, Any], m: str) -> "float | None":
            g, r = row["models"]["mogp"].get("rmse"), row["models"][m].get("rmse")
            return None if g is None or r is None or g == 0 else r / g

        first, last = sens[0], sens[-1]
        parts = []
        for m in ("rnn1", "rnn2"):
            a, b = ratio(first, m), ratio(last, m)
            parts.append(f"{title(m)}/MOGP RMSE ratio {_fmt(a)} at {first['record_seconds']:g} s and "
                         f"{_fmt(b)} at {last['record_seconds']:g} s")
        pairs = [(ratio(first, m), ratio(last, m)) for m in ("rnn1", "rnn2")]
        rs = [(a, b) for a, b in pairs if a is not None and b is not None]
        if len(rs) < len(pairs):
            verdict = "**not decidable** (a run diverged or failed)"
        else:
            verdict = "**confirmed**" if all(a > b and a > 1 for a, b in rs) else "**not confirmed**"
        out.append("- Paper: the GP's advantage is largest with little data. Here: " + "; ".join(parts) + f" → {verdict}.")
    return out


def calibration_table(results: dict[str, Any]) -> str:
    lines = ["| exp. | model | coverage ±2σ naive | coverage ±2σ Taylor | NLPD naive | NLPD Taylor | RMSE Taylor |",
             "|---|---|---|---|---|---|---|"]
    n = 0
    for e in results["experiments"]:
        for m, r in e["models"].items():
            if "taylor" in r:
                t = r["taylor"]
                lines.append(f"| {e['id']} | {title(m)} | {_pct(r.get('coverage_2sigma'))} "
                             f"| {_pct(t.get('coverage_2sigma'))} "
                             f"| {_fmt(r.get('nlpd'))} | {_fmt(t.get('nlpd'))} | {_fmt(t.get('rmse'))} |")
                n += 1
    return "\n".join(lines) if n else "(no Taylor-propagation runs in this study)"


def _pct(x: "float | None") -> str:
    return "—" if x is None else f"{100 * x:.1f} %"


def timing_table(results: dict[str, Any]) -> str:
    models = list(results["average"])
    lines = ["| model | total training time over the experiments [s] (mean per seed) | experiments failed or diverged |",
             "|---|---|---|"]
    for m in models:
        a = results["average"][m]
        lines.append(f"| {title(m)} | {a['train_seconds']:.0f} | {a['failed_or_diverged']} |")
    return "\n".join(lines)


DISCUSSION = """\
Why our numbers differ from the paper's (what is known to differ; see
`docs/paper-protocol.md` section 5 for every choice):

- **The data are ours, not the authors'.** Same simulator family (Prestero 2001, Appendix B
  coefficients, quadratic thruster law, B = 306 N), but the chirp bands, amplitudes, step and
  ramp levels are our choices (the paper does not give them). Our open-loop vehicle is
  unstable (it spirals down in every record), so the records and their difficulty differ.
- **Units.** The paper does not say which units its tables use. Our headline tables are in
  normalised units (training-half min-max scaling to [-1, 1]); the physical-unit tables
  follow. Neither is guaranteed to be the paper's.
- **Evaluation range.** Ours is the whole record after the 3-sample initialisation window
  (1331 samples at 2000 s). The paper's PRESS/RMSE² ratios imply it summed over at most
  about 1080 samples, so its range was shorter or its definitions differ.
- **Training budgets and seeds.** One seeded training per model and record (the paper does
  not say how many it ran); RNN sizes and epochs are ours. RNN results vary with the seed far
  more than the GP's; a single seed is a sample, not a mean.
- **The GP's free-run band is naive** (one-step variance at the mean-fed input), as in the
  paper; the calibration table shows how much better a propagated (Taylor) band covers the
  truth.
"""


def write_report(results: dict[str, Any], out: "str | os.PathLike[str]") -> Path:
    """Write ``out/report.md`` and the study figures from ``results``; returns the report path.

    :param results: the ``results.json`` document
    :param out: the study folder
    :raises ArtefactError: a ``freerun.npz`` cannot be read (``report.md`` is then not written)
    """
    out = Path(out)
    text = render_report(results, out)
    path = out / "report.md"
    atomic_write(path, lambda f: f.write(text.encode()))
    return path


def render_report(results: dict[str, Any], out: "str | os.PathLike[str]") -> str:
    """Draw the study figures under ``out/figures`` and return the text of ``report.md``
    (not written: see :func:`write_report`).

    :param results: the ``results.json`` document
    :param out: the study folder
    :raises ArtefactError: a ``freerun.npz`` cannot be read
    """
    out = Path(out)
    figures = write_figures(results, out)
    cfg = results["config"]
    kind = "quick (reduced)" if cfg.get("quick") else "full"
    lines = [
        "# remus reproduce: the seed paper's study on our simulator",
        "",
        f"{kind.capitalize()} study: experiments {', '.join(map(str, cfg['experiments']))} on "
        f"{cfg['record_seconds']:g} s records at {cfg['sample_time']:g} s, first {cfg['train_fraction']:.0%} for training, "
        f"free run over the whole record (naive propagation, as the paper); seeds {cfg['seeds']}; "
        f"package {cfg['package_version']}; {results['wall_seconds'] / 60:.1f} min of wall time in the last "
        f"(possibly resumed) invocation on {results['machine'].get('cpu_count')} cores, "
        f"{results.get('unit_seconds', 0.0) / 60:.1f} min of training and simulation summed over all units. "
        f"Every number below is read from `results.json`; the paper's numbers are its Tables 3–5.",
        "",
    ]
    if cfg.get("quick"):
        lines += ["**This is the quick study**: fewer experiments, shorter records and smaller training budgets than "
                  "the paper, so its numbers are not comparable with the paper's columns beyond their order of "
                  "magnitude. Run `remus reproduce --out DIR` for the full study.", ""]
    seeds = [len(a.get("per_seed", {}).get("rmse") or [1]) for a in results["average"].values()]
    lines += ["## Does this run confirm the paper?", "", *claims(results), "",
              f"Networks: {max(seeds)} seeded training(s) per record, tables show their mean (± the seed-to-seed "
              "standard deviation of the average); the GPs are fitted once per record. Where the margin "
              "between two models is within that spread, one seed could reverse the order." if max(seeds) > 1 else
              "One seeded training per model and record: where two models are close, another seed could reverse "
              "their order.", "",
              f"Averages over experiments {', '.join(map(str, sorted(e['id'] for e in results['experiments'])))} "
              "(free run over the whole record, normalised units):", "", summary_table(results), ""]
    for metric in ("rmse", "mae", "sse"):
        lines += [f"## {METRIC_TITLES[metric]}: normalised units", "", metric_table(results, metric), ""]
    for metric in ("rmse", "mae", "sse"):
        lines += [f"## {METRIC_TITLES[metric]}: physical units (m/s and rad/s averaged, as the paper's formulas do)", "",
                  metric_table(results, metric, "physical"), ""]
    lines += ["## Training-size sensitivity (chirp then ramp on all inputs; first half trains)", "",
              sensitivity_table(results), ""]
    if "sensitivity" in figures:
        lines += [f"![sensitivity]({figures['sensitivity']})", ""]
    lines += ["## Uncertainty: naive band vs propagated (Taylor) band", "",
              "Coverage of the ±2σ band (nominal 95.4 %) and NLPD over the whole free run.", "",
              calibration_table(results), "", "## Training time", "", timing_table(results), "",
              "## Figures", ""]
    for e in results["experiments"]:
        if e["dataset"] in figures:
            lines += [f"- Experiment {e['id']} ({e['name']}): ![free run]({figures[e['dataset']]})"]
    lines += ["", "Per-model figures (training fit and validation with ±2σ, free runs) are in "
              "`runs/<dataset>/<model>_seed<s>/`.", "", "## Discussion", "", DISCUSSION]
    return "\n".join(lines) + "\n"


def write_figures(results: dict[str, Any], out: Path) -> dict[str, str]:
    """Draw the comparison and sensitivity figures; returns ``{key: relative path}``. Every
    ``freerun.npz`` of the comparison figures is read (:func:`load_freerun`) before any is drawn.

    :param results: the ``results.json`` document
    :param out: the study folder
    :raises ArtefactError: a ``freerun.npz`` of a unit that ``results`` says finished cannot be read
    """
    from surrogates.plots import plot_bands

    made: dict[str, str] = {}
    units = results["config"].get("units", {})
    seed = results["config"]["seeds"][0]
    inputs = []
    for e in results["experiments"]:
        runs = []
        for m, entry in e["models"].items():
            folder = units.get(f"{e['dataset']}/{m}/seed{seed}")
            if not folder or entry.get("error"):
                continue  # not run or failed: the tables say so, the figure leaves it out
            z = load_freerun(out / folder / "freerun.npz")
            runs.append((m, z["t"], z["truth"], z["mean"], z["var"]))
        inputs.append((e, runs))
    (out / "figures").mkdir(parents=True, exist_ok=True)
    for e, runs in inputs:
        if not runs:
            continue
        t, truth = runs[0][1], runs[0][2]
        means = np.stack([r[3] for r in runs])
        var = np.stack([r[4] if r[0] == "mogp" else np.zeros_like(r[4]) for r in runs])
        rel = f"figures/freerun_{e['dataset']}.png"
        plot_bands(t, truth, means, var, out / rel, f"Experiment {e['id']} ({e['name']}): free run of every model "
                   "against the simulator (MOGP naive ±2σ)", [(t[len(t) // 2], "end of training half")],
                   labels=[title(r[0]) for r in runs])
        made[e["dataset"]] = rel
    if results["sensitivity"]:
        made["sensitivity"] = _sensitivity_figure(results, out / "figures" / "sensitivity.png")
    return made


def _sensitivity_figure(results: dict[str, Any], path: Path) -> str:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    rows = results["sensitivity"]
    fig = Figure(figsize=(10, 4))
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 2)
    x = [r["record_seconds"] for r in rows]
    for ax, metric in zip(axes, ("rmse", "mae")):
        for m in rows[0]["models"]:
            y = [r["models"][m].get(metric) for r in rows]
            y = [np.nan if v is None else v for v in y]
            ax.plot(x, y, "o-", label=title(m))
        ax.set_xlabel("record length [s] (first half trains)")
        ax.set_ylabel(f"free-run {metric.upper()} (normalised)")
        ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    fig.suptitle("Training-size sensitivity: chirp then ramp on all inputs")
    fig.tight_layout()
    save_figure(fig, path)
    return "figures/sensitivity.png"


def main(argv: "Sequence[str] | None" = None) -> int:
    """``python -m remus_app.report DIR``: rewrite DIR/report.md and the figures from
    DIR/results.json, and print the summary table (as docs/results.md shows it)."""
    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) != 1:
        print("usage: python -m remus_app.report DIR", file=sys.stderr)
        return 2
    out = Path(args[0])
    try:
        results = json.loads((out / "results.json").read_text())
        if not isinstance(results, dict):
            raise ValueError("not a JSON object")
    except (OSError, ValueError) as e:
        print(f"python -m remus_app.report: cannot read {out / 'results.json'}: {e}", file=sys.stderr)
        return 2
    try:
        path = write_report(results, out)
    except ArtefactError as e:
        print(" ".join(str(e).split()), file=sys.stderr)
        return 2
    print(f"{path}\n")
    print(summary_table(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
