"""Standard manoeuvres benchmark: zigzags, turning circle, spiral and the thesis's rudder steps; prints one JSON object.

Run: ``python benchmarks/bench_manoeuvres.py [--quick] [--out DIR]``. Progress goes to stderr;
stdout holds only the JSON. Needs no torch.

What runs (:mod:`remus_env.manoeuvres`, the one implementation ``remus collect --experiment
NAME`` also runs; Appendix B parameters, 1500 rpm, 30 m depth held by the stern-plane
autopilot, started from the trim after a 30 s settle phase):

- ``zigzag_10_10``, ``zigzag_20_20`` (120 s; the 20 deg rudder saturates at the 13.6 deg fin
  limit), ``turning_circle`` (13.6 deg after 10 s straight, 120 s), ``spiral`` (rudder 13.6 ->
  -13.6 -> 13.6 deg in 21 + 20 holds of 60 s), at 0.1 s samples (``--quick``: 0.5 s, spiral
  holds of 30 s); measured by :func:`~remus_env.manoeuvres.manoeuvre_metrics`;
- ``thesis_rudder_steps``: the only manoeuvre Prestero 2001 reports numbers for (Figs. 8-1 to
  8-3, as read by the errata note; docs/remus100-model.md section 11): W = B (parameter set
  ``neutral``), +4 deg rudder from 10 to 40 s, -4 deg from 40 to 70 s, 1500 rpm; the thesis's mean
  yaw rate is about -9.0 deg/s over 25-38 s and +9.3 deg/s over 50-68 s, the surge 1.38-1.40 m/s in
  the turns. Run here through the same manoeuvre runner (a :meth:`Manoeuvre.rudder_sequence`),
  so the stern plane holds depth (the thesis's was at 0; with W = B it stays near 0) and the start
  is the trim at 30 m rather than the thesis's 1.54 m/s.

The table (``table``): one row per quantity with the value here, the thesis's value where it
gives one (``thesis``, ``thesis_source``) and the tolerance used (``tolerance``; the thesis gives
no tolerances, so these are the ones ``tests/test_env.py`` applies to the values read off its
figures: 0.5 and 0.7 deg/s for the yaw rates, the band 1.33-1.42 m/s for the surge) and
``within``. **Prestero 2001 reports no zigzag, turning-circle or
spiral trial**, at sea or simulated: those rows have ``thesis: null`` and show our numbers with
the rudder-step reference beside them (the spiral's steady yaw rate at +/-4 deg, Appendix B
buoyancy, against the thesis's -9.0 / +9.3 deg/s at W = B).

Outputs (``--out``, default ``bench-out/manoeuvres``): ``manoeuvres.json`` (the JSON printed:
every manoeuvre's measures, the table, the thesis check) and one figure per manoeuvre,
``NAME.png`` (:func:`remus_env.plots.plot_manoeuvre`: trajectory, heading/rudder or yaw rate over
time, the spiral curve), plus ``thesis_rudder_steps.png`` (yaw rate and surge against the
thesis's values).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from remus_env.dataset import Dataset
from remus_env.files import dumps, save_figure, write_json
from remus_env.manoeuvres import Manoeuvre, manoeuvre_metrics, run_manoeuvres
from remus_env.plots import plot_manoeuvre

#: the thesis's rudder-step numbers (Prestero 2001, Figs. 8-1..8-3, as read by the errata note)
THESIS = {
    "r_first_deg_s": (-9.0, 0.5, (25.0, 38.0)),
    "r_second_deg_s": (9.3, 0.7, (50.0, 68.0)),
    "surge_in_turns": (1.38, 1.40),
}
#: the band ``tests/test_env.py`` accepts for the surge in the first turn [m/s]
SURGE_BAND = (1.33, 1.42)
THESIS_SOURCE = "Prestero 2001, Figs. 8-1 to 8-3 (W = B, +/-4 deg rudder), as read by the errata note"
NO_THESIS = "Prestero 2001 reports no such trial"


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def manoeuvres(quick: bool) -> list[Manoeuvre]:
    """The four standard manoeuvres of the report."""
    return [Manoeuvre.zigzag(10.0, 10.0), Manoeuvre.zigzag(20.0, 20.0), Manoeuvre.turning_circle(),
            Manoeuvre.spiral(hold_seconds=30.0 if quick else 60.0)]


def thesis_check(sample_time: float) -> tuple[Dataset, dict[str, Any]]:
    """The thesis's +/-4 deg rudder steps at W = B and what they give here."""
    m = Manoeuvre.rudder_sequence("thesis_rudder_steps", (4.0, -4.0), 30.0, straight_seconds=10.0,
                                  title="Prestero 2001 Figs. 8-1..8-3: +4 deg 10-40 s, -4 deg 40-70 s")
    ds = run_manoeuvres([m], sample_time=sample_time, params="neutral")[0]
    out: dict[str, Any] = {"params": "neutral", "source": THESIS_SOURCE}
    for key in ("r_first_deg_s", "r_second_deg_s"):
        value, tol, (a, b) = THESIS[key]
        w = (ds.t >= a) & (ds.t <= b)
        got = float(np.degrees(ds.states[w, 5].mean()))
        out[key] = {"value": got, "thesis": value, "tolerance": tol, "window_s": [a, b],
                    "within": abs(got - value) <= tol}
    w = (ds.t >= 25.0) & (ds.t <= 38.0)
    lo, hi = THESIS["surge_in_turns"]
    u = ds.states[w, 0]
    out["surge_in_turns"] = {"min": float(u.min()), "max": float(u.max()), "thesis": [lo, hi],
                             "window_s": [25.0, 38.0]}
    out["approach_speed"] = float(ds.states[0, 0])
    return ds, out


def _row(quantity: str, manoeuvre: str, value: Any, unit: str, thesis: Any = None, source: str = NO_THESIS,
         tolerance: Any = None, note: str = "", within: "bool | None" = None) -> dict[str, Any]:
    if thesis is not None and tolerance is not None and value is not None:
        within = bool(abs(value - thesis) <= tolerance)
    return {"quantity": quantity, "manoeuvre": manoeuvre, "value": value, "unit": unit, "thesis": thesis,
            "thesis_source": source, "tolerance": tolerance, "within": within, "note": note}


def table(measures: dict[str, dict[str, Any]], thesis: dict[str, Any]) -> list[dict[str, Any]]:
    """The report's rows (see the module docstring)."""
    rows = []
    for name in ("zigzag_10_10", "zigzag_20_20"):
        z = measures[name]
        rows += [_row("first overshoot angle", name, z["first_overshoot_deg"], "deg"),
                 _row("second overshoot angle", name, z["second_overshoot_deg"], "deg"),
                 _row("initial turning time", name, z["initial_turning_time_s"], "s"),
                 _row("time to first check (switch to first peak)", name, z["time_to_first_check_s"], "s"),
                 _row("period", name, z["period_s"], "s"),
                 _row("rudder applied", name, z["rudder_applied_deg"], "deg",
                      note="20 deg saturates at the 13.6 deg fin limit" if z["rudder_deg"] > 13.6 else "")]
    c = measures["turning_circle"]
    for key, label, unit in (("advance_m", "advance", "m"), ("transfer_m", "transfer", "m"),
                             ("tactical_diameter_m", "tactical diameter", "m"),
                             ("steady_diameter_m", "steady turning diameter", "m"),
                             ("steady_turn_rate_deg_s", "steady turn rate", "deg/s"),
                             ("steady_speed", "steady surge speed", "m/s"),
                             ("drift_angle_deg", "drift angle", "deg"), ("steady_roll_deg", "steady roll", "deg")):
        rows.append(_row(label, "turning_circle", c[key], unit))
    s = measures["spiral"]
    by_angle = {(p["rudder_applied_deg"], p["leg"]): p["r_deg_s"] for p in s["points"]}
    for angle, key in ((4.0, "r_first_deg_s"), (-4.0, "r_second_deg_s")):
        for leg in ("down", "up"):
            if (angle, leg) in by_angle:
                ref = thesis[key]
                rows.append(_row(f"steady yaw rate at {angle:+g} deg rudder ({leg} leg)", "spiral",
                                 by_angle[(angle, leg)], "deg/s", ref["thesis"], THESIS_SOURCE, ref["tolerance"],
                                 note="Appendix B buoyancy (B = 306 N) and depth held, the thesis W = B: "
                                      "side by side"))
    rows.append(_row("hysteresis loop width (measured angles)", "spiral", s["loop_width_deg"], "deg"))
    for leg in ("down", "up"):
        rows.append(_row(f"steady yaw rate at 0 deg rudder ({leg} leg)", "spiral",
                         s["zero_rudder_turn_rate_deg_s"][leg], "deg/s"))
    for key in ("r_first_deg_s", "r_second_deg_s"):
        ref = thesis[key]
        rows.append(_row(f"mean yaw rate {ref['window_s'][0]:g}-{ref['window_s'][1]:g} s", "thesis_rudder_steps",
                         ref["value"], "deg/s", ref["thesis"], THESIS_SOURCE, ref["tolerance"]))
    u = thesis["surge_in_turns"]
    band = f"the thesis's range is 1.38-1.40 m/s; within: inside tests/test_env.py's band {SURGE_BAND[0]:g}-" \
           f"{SURGE_BAND[1]:g} m/s"
    rows.append(_row("surge speed 25-38 s (min)", "thesis_rudder_steps", u["min"], "m/s", u["thesis"][0],
                     THESIS_SOURCE, note=band, within=bool(u["min"] > SURGE_BAND[0])))
    rows.append(_row("surge speed 25-38 s (max)", "thesis_rudder_steps", u["max"], "m/s", u["thesis"][1],
                     THESIS_SOURCE, note=band, within=bool(u["max"] < SURGE_BAND[1])))
    return rows


def thesis_figure(ds: Dataset, check: dict[str, Any], path: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 3.6))
    FigureCanvasAgg(fig)
    ax1, ax2 = fig.subplots(1, 2)
    ax1.plot(ds.t, np.degrees(ds.states[:, 5]), lw=1.3, label="yaw rate here")
    ax1.plot(ds.t, np.degrees(ds.commands[:, 1]), lw=1.0, label="rudder [deg]")
    for key in ("r_first_deg_s", "r_second_deg_s"):
        ref = check[key]
        a, b = ref["window_s"]
        ax1.plot([a, b], [ref["thesis"]] * 2, "k-", lw=2.5, alpha=0.6)
        ax1.fill_between([a, b], ref["thesis"] - ref["tolerance"], ref["thesis"] + ref["tolerance"], color="k",
                         alpha=0.12)
    ax1.plot([], [], "k-", lw=2.5, alpha=0.6, label="thesis (Figs. 8-1..8-3)")
    ax1.set_xlabel("t [s]")
    ax1.set_ylabel("r [deg/s]")
    ax1.set_title("+/-4 deg rudder steps, W = B", fontsize=9)
    ax1.legend(loc="best", fontsize=7)
    ax2.plot(ds.t, ds.states[:, 0], lw=1.3, label="surge here")
    lo, hi = check["surge_in_turns"]["thesis"]
    ax2.fill_between([25.0, 38.0], lo, hi, color="k", alpha=0.25, label="thesis 1.38-1.40 m/s")
    ax2.set_xlabel("t [s]")
    ax2.set_ylabel("u [m/s]")
    ax2.legend(loc="best", fontsize=7)
    fig.tight_layout()
    save_figure(fig, path)


def main(argv: "list[str] | None" = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="0.5 s samples, 30 s spiral holds")
    ap.add_argument("--out", default="bench-out/manoeuvres", help="output folder (default bench-out/manoeuvres)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    sample_time = 0.5 if args.quick else 0.1
    runs = manoeuvres(args.quick)
    datasets = run_manoeuvres(runs, sample_time=sample_time)
    measures: dict[str, dict[str, Any]] = {}
    files = {"json": str(out / "manoeuvres.json")}
    for ds in datasets:
        m = manoeuvre_metrics(ds)
        assert m is not None
        measures[ds.name] = m
        plot_manoeuvre(ds, out / f"{ds.name}.png", m)
        files[ds.name] = str(out / f"{ds.name}.png")
    log(f"manoeuvres run and measured in {time.perf_counter() - t_start:.1f} s")
    thesis_ds, check = thesis_check(sample_time)
    thesis_figure(thesis_ds, check, out / "thesis_rudder_steps.png")
    files["thesis_rudder_steps"] = str(out / "thesis_rudder_steps.png")
    doc: dict[str, Any] = {
        "benchmark": "manoeuvres", "quick": bool(args.quick), "sample_time": sample_time,
        "params": "prestero_appendixB", "rpm": 1500.0, "depth": 30.0,
        "manoeuvres": {r.name: r.to_dict() for r in runs},
        "measures": measures, "thesis_check": check, "table": table(measures, check),
        "thesis_note": "Prestero 2001 reports no zigzag, turning-circle or spiral trial; its only manoeuvre "
                       "numbers are the +/-4 deg rudder steps of Figs. 8-1..8-3 (docs/remus100-model.md, "
                       "section 11)",
        "files": files,
    }
    doc["wall_seconds"] = time.perf_counter() - t_start
    write_json(out / "manoeuvres.json", doc)
    sys.stdout.write(dumps(doc))
    sys.stdout.flush()
    for row in doc["table"]:
        v = row["value"]
        ref = "" if row["thesis"] is None else f"  (thesis {row['thesis']:g}, within: {row['within']})"
        log(f"{row['manoeuvre']:20s} {row['quantity']:48s} {'n/a' if v is None else format(v, '.3f'):>9s} "
            f"{row['unit']}{ref}")
    log(f"done in {doc['wall_seconds']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
