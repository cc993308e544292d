"""From raw channel series to a uniformly sampled, segmented dataset: the real-world messiness.

:func:`build_dataset` takes the series a reader returned (``dict[str, Series]``, each at its own
stamps) and a :class:`~remus_io.mapping.Mapping`, and returns a schema-2
:class:`~remus_env.dataset.Dataset` with ``source = "log"``. Each step below is applied to every
channel and what it did is written to ``meta["import"]["report"]`` (per channel under
``"channels"``, overall under ``"grid"``, ``"segments"`` and ``"notes"``):

1. **Stamps.** Rows without a finite stamp are dropped (``nan_stamps``). A stamp more than
   ``max_gap`` *earlier* than the one before it (in file order) is a clock reset or two
   recordings in one file: that is an error naming the row and the times (decided: an error,
   not a split; splitting would interleave two recordings once sorted). Smaller steps back
   (rows written out of order) are sorted (``out_of_order``).
2. **Duplicates.** Values with the same stamp are averaged (the NaN among them ignored;
   ``duplicates`` counts the removed rows). Averaging, not "last kept": two sensors writing at
   the same instant are equally good.
3. **Units.** Values are converted to SI (:func:`remus_io.units.to_si`, which also refuses a
   ``rad`` channel that looks like degrees).
4. **Outliers** (``[cleaning] outliers``; states channels only: an input is what was
   commanded). A spike is a sample whose difference to the previous *and* to the next
   finite sample both exceed ``outlier_threshold`` (default 8) robust standard deviations of
   the channel's differences with opposite signs (the scale is local: 1.4826 x the median
   absolute deviation of the differences from their running median over 31 samples; where that
   is zero, of the whole channel's), i.e.
   one sample that jumps away and back, which a step (one large difference) is not; and the
   steps into its neighbours are below half the threshold (an isolated spike, not a fast
   oscillation sampled near its Nyquist rate, where every step is large).
   ``"flag"`` (default) reports them (count and first times) and keeps them, ``"drop"`` turns
   them into holes (then treated like any short hole), ``"none"`` skips the test.
5. **Holes.** NaN values and missing rows leave holes between finite samples. In a channel
   faster or slower than the grid, a hole up to ``max_gap`` (default 5 sample times) is
   interpolated (linearly, by the resampling); in a channel at the grid's rate it follows
   ``fill`` (step 6: split by default). A hole longer than ``max_gap`` is a gap: no grid sample
   inside it is kept, so the record splits into segments there.
   A channel whose median step exceeds ``max_gap`` is an error (every step would be a gap).
6. **Resampling.** One uniform grid at ``sample_time`` over the overlap of all channels (from
   the latest first sample to the earliest last sample). Its phase: where some channels are
   logged at the grid's own rate (median step within 25 % of ``sample_time``), the grid points
   are placed at their common sampling phase (the circular mean of their stamps modulo
   ``sample_time``) and may start or end up to a quarter sample beyond the overlap; else the
   grid starts at the overlap's start. A channel at the grid's rate is **snapped**, not
   interpolated: each sample goes to the nearest grid point (averaged if two land there) when
   it lies within a quarter sample of it. A grid point without a sample (a dropped row, a NaN)
   is, with ``[cleaning] fill = "split"`` (default), left out: the record splits there, so no
   sample of a model's training data is invented; with ``fill = "interpolate"`` it is
   interpolated linearly from the snapped neighbours (holes up to ``max_gap``). Decided so by
   measurement: the paper's experiment 4 (1.5 s) exported with 1 % of its rows dropped and
   imported with interpolation gave an exact MOGP whose 12 s-ahead validation error was 16 %
   larger than the native model's (chirp inputs change too fast between samples for a linear
   fill; the interpolated rudder of one row was 11 % of its range off). Decided so because a logger's time stamp
   jitter is noise on the *stamp* (the value was sampled on schedule and stamped late or
   early), and interpolating between jittered stamps then blends neighbouring samples: measured
   on the paper's experiment 4 exported with +/-20 ms of jitter at 1.5 s, interpolation made
   errors of up to 1.6 % of a channel's range and doubled the free-run RMSE of the MOGP trained
   on it, snapping recovers the record. (Where the sensor itself sampled at the jittered
   instants, snapping errs by the same jitter x slope as interpolation does.) A piece where more
   than 10 % of the samples lie beyond a quarter sample of any grid point is interpolated
   instead (``snapped`` says which). A channel at least twice as fast as
   the grid (``m = round(sample_time / its median step) >= 2``) is first interpolated linearly
   onto a grid ``m`` times finer that contains the target grid (which also evens out jittered
   stamps), then low-passed and taken at every ``m``-th point in one step by
   ``scipy.signal.resample_poly(y, 1, m)``: a zero-phase (delay-compensated) FIR, Kaiser window
   (beta 5), ``20 m + 1`` taps, cut-off at the new Nyquist frequency; each piece is first
   extended over the filter's half length by odd reflection about a straight line fitted to its
   ends (over one grid step), which continues a trend without pinning the end sample's noise
   (``anti_aliased``). A slower channel is interpolated linearly. Pieces between gaps are
   filtered (or snapped) separately.
7. **Segments.** A grid sample is kept where every channel has a value; the runs of kept
   samples are the segments. A segment shorter than ``min_segment`` samples (default 10) is
   dropped, with a note. Nothing left is an error. Dataset times are ``k * sample_time`` from
   the grid's start (``report["grid"]["t0"]``, in the log's own clock, seconds), so between
   two segments time jumps by at least two samples.
8. **Constant channels.** An output or input whose kept values are all equal is an error
   naming it (a model cannot learn from it); a state or auxiliary channel may be constant.

Channel order: a mapping with all twelve REMUS states (``u .. psi``, not inputs) and the three
REMUS commands (``rpm delta_r delta_s``, inputs) gives ``states`` and ``commands`` in REMUS order
(usable by every model and the surrogate env); otherwise ``states`` holds the non-input channels
and ``commands`` the inputs, each in the mapping's order.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from remus_env.dataset import NAME_PATTERN, Dataset
from remus_env.limits import check_allocation
from remus_env.simulator import COMMAND_NAMES, OBSERVATION_NAMES

from .mapping import ChannelSpec, LogError, Mapping
from .series import Series
from .units import UnitError, to_si

#: the robust standard deviation of a normal sample from its median absolute deviation
MAD_TO_STD = 1.4826
#: the window [samples] of the local robust scale of the differences in the spike test
SPIKE_WINDOW = 31
#: the odd-reflection padding of a piece before resampling, in grid samples (resample_poly's
#: filter reaches 10 grid samples either side)
PAD_PERIODS = 10
#: how many outlier and gap times the report lists per channel
REPORT_TIMES = 20
#: a channel is at the grid's rate when its median step is within this fraction of sample_time;
#: a stamp within this fraction of a grid point snaps to it
SNAP_FRACTION = 0.25
#: a piece with more off-grid samples than this fraction is interpolated, not snapped
MAX_OFF_GRID = 0.10


def build_dataset(series: dict[str, Series], mapping: Mapping, name: "str | None" = None,
                  where: str = "log") -> Dataset:
    """The cleaned, resampled, segmented dataset of ``series`` under ``mapping`` (module docstring).

    :param series: the reader's series by source key
    :param mapping: the channels, units, roles, sample time and cleaning settings
    :param name: the dataset name when the mapping has none (e.g. the file's stem; made a valid
        dataset name by replacing other characters with ``_``)
    :param where: what the messages start with (the file)
    :raises LogError: for a missing source, a clock reset, too little or constant data,
        a channel slower than ``max_gap``, or units the values contradict
    """
    dt = mapping.sample_time
    report: dict[str, Any] = {"sample_time": dt, "max_gap": mapping.max_gap,
                              "outliers": mapping.cleaning.outliers, "channels": {}, "notes": []}
    prepared = []
    for c in mapping.channels:
        if c.source not in series:
            keys = sorted(series)
            raise LogError(f"{where}: channel {c.name!r}: {c.source!r} is not in the log; it holds "
                           f"{len(keys)} series: {', '.join(keys[:60])}{' ...' if len(keys) > 60 else ''}")
        t, v, info = _prepare(series[c.source], c, mapping, where)
        prepared.append((c, t, v))
        report["channels"][c.name] = info
    start = max(float(t[0]) for _, t, _ in prepared)
    end = min(float(t[-1]) for _, t, _ in prepared)
    if end - start < dt:
        spans = ", ".join(f"{c.name} {t[0]:.6g}..{t[-1]:.6g} s" for c, t, _ in prepared)
        raise LogError(f"{where}: the channels do not overlap by one sample_time ({dt:g} s): {spans}")
    phase = _grid_phase([t for _, t, _ in prepared], dt)
    if phase is not None:  # grid points on the common sampling phase, up to a quarter sample beyond the overlap
        first = float(phase + np.ceil((start - phase) / dt - SNAP_FRACTION) * dt)
        last = float(phase + np.floor((end - phase) / dt + SNAP_FRACTION) * dt)
        tol = 1e-9 * max(1.0, abs(start), abs(end))  # stamps on the phase already: keep them exactly
        start = start if abs(first - start) <= tol else first
        end = end if abs(last - end) <= tol else last
    count = np.floor((end - start) / dt + 1e-9) + 1.0  # a float: a tiny dt gives more than any integer holds
    check_allocation(count * 8.0 * (3 * len(prepared) + 4), f"{where}: a grid of {count:.3g} samples at sample_time "
                     f"{dt:g} s over {end - start:g} s", "give a longer --sample-time (the mapping's sample_time)",
                     LogError)
    n = int(count)
    grid = start + np.arange(n) * dt
    report["grid"] = {"t0": start, "n": n, "seconds": (n - 1) * dt, "phase_from_stamps": phase is not None}
    columns = {}
    for c, t, v in prepared:
        columns[c.name], anti, snapped = _resample(t, v, grid, dt, mapping.max_gap, mapping.cleaning.fill,
                                                   f"{where}: channel {c.name!r}")
        report["channels"][c.name]["anti_aliased"] = anti
        report["channels"][c.name]["snapped"] = snapped
    valid = np.all(np.isfinite(np.column_stack(list(columns.values()))), axis=1)
    runs = _runs(valid)
    kept: list[tuple[int, int]] = []
    dropped: list[tuple[int, int]] = []
    for a, b in runs:
        (kept if b - a >= mapping.cleaning.min_segment else dropped).append((a, b))
    for a, b in dropped:
        report["notes"].append(f"dropped a segment of {b - a} samples at t = {a * dt:g} s "
                               f"(shorter than min_segment {mapping.cleaning.min_segment})")
    if not kept:
        raise LogError(f"{where}: no segment of at least {mapping.cleaning.min_segment} samples at "
                       f"{dt:g} s where every channel has data ({len(runs)} shorter pieces); "
                       f"check the overlap of the channels and cleaning.max_gap")
    idx = np.concatenate([np.arange(a, b) for a, b in kept])
    segments, pos = [], 0
    for a, b in kept:
        segments.append([pos, pos + b - a])
        pos += b - a
    report["segments"] = len(kept)
    report["samples"] = int(idx.size)
    report["gap_samples"] = int(n - valid.sum())
    for c in mapping.channels:
        if c.role in ("output", "input"):
            x = columns[c.name][idx]
            if np.ptp(x) <= 1e-12 * max(1.0, float(np.max(np.abs(x)))):
                raise LogError(f"{where}: channel {c.name!r} ({c.role}, from {c.source!r}) is constant "
                               f"({x[0]:.6g} {c.si_unit}) over the kept samples: a model cannot learn from "
                               f"it; give it role 'auxiliary' or leave it out")
    state_specs, input_specs = _order(mapping.channels)
    t_out = idx * dt
    states = np.column_stack([columns[c.name][idx] for c in state_specs])
    commands = (np.column_stack([columns[c.name][idx] for c in input_specs]) if input_specs
                else np.zeros((idx.size, 0)))
    ds_name = mapping.name or _dataset_name(name or "log")
    return Dataset.from_channels(
        t_out, states, commands,
        state_names=[c.name for c in state_specs], state_units=[c.si_unit for c in state_specs],
        state_roles=[c.role for c in state_specs],
        command_names=[c.name for c in input_specs], command_units=[c.si_unit for c in input_specs],
        sample_time=dt, name=ds_name, source="log", segments=segments,
        extra_meta={"import": {"mapping": mapping.to_dict(), "report": report}})


def _dataset_name(stem: str) -> str:
    name = "".join(ch if NAME_PATTERN.fullmatch(ch) else "_" for ch in stem)[:200]
    return name if name not in ("", ".", "..") else "log"


def _order(channels: tuple[ChannelSpec, ...]) -> tuple[list[ChannelSpec], list[ChannelSpec]]:
    """(states, inputs): REMUS order when all 12 + 3 REMUS channels are mapped, else the mapping's."""
    by_name = {c.name: c for c in channels}
    states = [c for c in channels if c.role != "input"]
    inputs = [c for c in channels if c.role == "input"]
    remus = (all(n in by_name and by_name[n].role != "input" for n in OBSERVATION_NAMES)
             and all(n in by_name and by_name[n].role == "input" for n in COMMAND_NAMES))
    if remus:
        rest = [c for c in states if c.name not in OBSERVATION_NAMES]
        states = [by_name[n] for n in OBSERVATION_NAMES] + rest
        inputs = [by_name[n] for n in COMMAND_NAMES] + [c for c in inputs if c.name not in COMMAND_NAMES]
    return states, inputs


def _prepare(s: Series, c: ChannelSpec, mapping: Mapping, where: str
             ) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """Steps 1-5 for one channel: sorted unique stamps and SI values of the finite samples, and the report."""
    what = f"{where}: channel {c.name!r} (from {c.source!r})"
    max_gap = mapping.max_gap
    t, v = s.t, s.values
    ok = np.isfinite(t)
    info: dict[str, Any] = {"from": c.source, "unit": c.unit, "si_unit": c.si_unit, "role": c.role,
                            "rows": int(t.size), "nan_stamps": int((~ok).sum())}
    rows = np.flatnonzero(ok)
    t, v = t[ok], v[ok]
    if t.size:
        step = np.diff(t)
        back = np.flatnonzero(step < -max_gap)
        if back.size:
            k = int(back[0])
            raise LogError(f"{what}: the clock jumps back by {-step[k]:.6g} s at row {int(rows[k + 1])} "
                           f"(t = {t[k]:.9g} s, then {t[k + 1]:.9g} s), more than max_gap {max_gap:g} s: a clock "
                           f"reset or two recordings in one file; split the file or fix the stamps")
        info["out_of_order"] = int((step < 0).sum())
    order = np.argsort(t, kind="stable")
    t, v = t[order], v[order]
    uniq, inv = np.unique(t, return_inverse=True)
    info["duplicates"] = int(t.size - uniq.size)
    if uniq.size != t.size:
        fin = np.isfinite(v)
        sums = np.bincount(inv, weights=np.where(fin, v, 0.0), minlength=uniq.size)
        counts = np.bincount(inv, weights=fin.astype(float), minlength=uniq.size)
        with np.errstate(invalid="ignore", divide="ignore"):
            v = np.where(counts > 0, sums / np.maximum(counts, 1.0), np.nan)
        t = uniq
    try:
        v = to_si(v, c.unit, c.quantity, c.name)
    except UnitError as e:
        raise LogError(f"{where}: {e}") from None
    info["nan_values"] = int((~np.isfinite(v)).sum())
    fin = np.isfinite(v)
    t, v = t[fin], v[fin]
    if t.size < 2:
        raise LogError(f"{what}: {t.size} finite values; at least 2 are needed")
    if c.role != "input" and mapping.cleaning.outliers != "none":
        spikes = find_spikes(v, mapping.cleaning.outlier_threshold)
        info["outliers"] = int(spikes.size)
        info["outlier_times"] = [float(x) for x in t[spikes[:REPORT_TIMES]]]
        if mapping.cleaning.outliers == "drop" and spikes.size:
            keep = np.ones(t.size, bool)
            keep[spikes] = False
            t, v = t[keep], v[keep]
            info["outliers_dropped"] = int(spikes.size)
    step = np.diff(t)
    median = float(np.median(step))
    info["median_step"] = median
    if median > max_gap:
        raise LogError(f"{what}: sampled every {median:.6g} s (median), more than max_gap {max_gap:g} s: every "
                       f"step would be a gap; raise cleaning.max_gap")
    gaps = np.flatnonzero(step > max_gap)
    info["gaps"] = int(gaps.size)
    info["gap_times"] = [[float(t[k]), float(t[k + 1])] for k in gaps[:REPORT_TIMES]]
    return t, v, info


def find_spikes(v: np.ndarray, threshold: float) -> np.ndarray:
    """Indices of one-sample spikes in ``v`` (step 4 of the module docstring).

    :param v: finite values in time order
    :param threshold: robust z-score of the differences
    """
    if v.size < 3:
        return np.zeros(0, dtype=int)
    d = np.diff(v)
    med = float(np.median(d))
    fallback = MAD_TO_STD * float(np.median(np.abs(d - med))) or float(np.std(d))
    if fallback <= 0.0:
        return np.zeros(0, dtype=int)
    w = min(SPIKE_WINDOW, d.size)
    from scipy import ndimage  # imported here: only spike detection needs it (about 60 MB)

    local_med = ndimage.median_filter(d, size=w, mode="nearest")
    sigma = MAD_TO_STD * ndimage.median_filter(np.abs(d - local_med), size=w, mode="nearest")
    sigma = np.where(sigma > 0.0, sigma, fallback)
    dev = d - local_med
    z = np.abs(np.concatenate([[0.0], dev / sigma, [0.0]]))  # z[i]: the step into sample i
    sign = np.sign(np.concatenate([[0.0], dev, [0.0]]))
    i = np.arange(1, v.size - 1)
    hit = ((z[i] > threshold) & (z[i + 1] > threshold) & (sign[i] != sign[i + 1])
           & (z[i - 1] < threshold / 2) & (z[i + 2] < threshold / 2))
    return i[hit]


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Half-open index ranges of the True runs of ``mask``."""
    m = np.concatenate([[False], mask, [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(m))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2])]


def _at_grid_rate(t: np.ndarray, dt: float) -> bool:
    return t.size >= 2 and abs(float(np.median(np.diff(t))) / dt - 1.0) < SNAP_FRACTION


def _grid_phase(stamps: list[np.ndarray], dt: float) -> "float | None":
    """The common sampling phase in [0, dt) of the channels logged at the grid's rate (the
    circular mean of their stamps modulo ``dt``), or None when there are none."""
    at_rate = [t for t in stamps if _at_grid_rate(t, dt)]
    if not at_rate:
        return None
    angle = 2.0 * np.pi * np.concatenate(at_rate) / dt
    mean = float(np.arctan2(np.sin(angle).mean(), np.cos(angle).mean()))
    return (mean / (2.0 * np.pi) * dt) % dt


def _snap(tp: np.ndarray, xp: np.ndarray, grid: np.ndarray, fill: str) -> "np.ndarray | None":
    """A piece at the grid's rate snapped onto ``grid`` (step 6; grid points without a sample
    NaN with ``fill="split"``, else interpolated), or None when too many of its samples are off
    the grid (then it is interpolated)."""
    dt = float(grid[1] - grid[0]) if grid.size > 1 else 1.0
    k = np.rint((tp - grid[0]) / dt).astype(np.int64)
    inside = (k >= 0) & (k < grid.size)
    near = inside & (np.abs(tp - grid[np.clip(k, 0, grid.size - 1)]) <= SNAP_FRACTION * dt)
    if (~near).sum() > MAX_OFF_GRID * tp.size or near.sum() < 2:
        return None
    k, x = k[near], xp[near]
    sums = np.bincount(k, weights=x, minlength=grid.size)
    counts = np.bincount(k, minlength=grid.size)
    have = np.flatnonzero(counts)
    out = np.full(grid.size, np.nan)
    if fill == "split":
        out[have] = sums[have] / counts[have]
        return out
    a, b = int(have[0]), int(have[-1]) + 1
    out[a:b] = np.interp(grid[a:b], grid[have], sums[have] / counts[have])
    return out


def _resample(t: np.ndarray, v: np.ndarray, grid: np.ndarray, dt: float, max_gap: float, fill: str = "split",
              where: str = "log") -> tuple[np.ndarray, bool, bool]:
    """Step 6 for one channel: its values on ``grid`` (NaN outside its pieces), whether it was
    low-passed and whether it was snapped (every piece)."""
    out = np.full(grid.size, np.nan)
    step = np.diff(t)
    m = int(round(dt / float(np.median(step))))
    snap = _at_grid_rate(t, dt)
    snapped = snap
    breaks = np.flatnonzero(step > max_gap)
    starts = np.concatenate([[0], breaks + 1])
    stops = np.concatenate([breaks + 1, [t.size]])
    eps = 1e-9 * max(1.0, abs(float(grid[0])))
    for a, b in zip(starts, stops):
        tp, xp = t[a:b], v[a:b]
        if snap:
            lo = int(np.searchsorted(grid, tp[0] - SNAP_FRACTION * dt - eps))
            hi = int(np.searchsorted(grid, tp[-1] + SNAP_FRACTION * dt + eps, side="right"))
            if hi - lo >= 2:
                y = _snap(tp, xp, grid[lo:hi], fill)
                if y is not None:
                    out[lo:hi] = y
                    continue
            snapped = False
        k0 = int(np.searchsorted(grid, tp[0] - eps))
        k1 = int(np.searchsorted(grid, tp[-1] + eps, side="right"))
        if k1 <= k0:
            continue
        if m < 2 or tp.size < 2:
            out[k0:k1] = np.interp(grid[k0:k1], tp, xp)
            continue
        # the fine grid starts on the grid point k0, so its every m-th point is a grid point
        h = dt / m
        count = np.floor((tp[-1] - grid[k0]) / h + 1e-6) + 1.0
        check_allocation(count * 8.0 * 6, f"{where}: anti-aliasing on a fine grid of {count:.3g} samples ({m} per "
                         f"sample_time)", "give a shorter --sample-time (the mapping's sample_time)", LogError)
        fine = grid[k0] + np.arange(int(count)) * h
        from scipy import signal  # imported here: only a rate change needs it (about 80 MB)

        y = signal.resample_poly(_odd_pad(np.interp(fine, tp, xp), PAD_PERIODS * m, 2 * m + 1), 1, m, padtype="line")
        out[k0:k1] = y[PAD_PERIODS:PAD_PERIODS + k1 - k0]
    return out, m >= 2, snapped


def _odd_pad(y: np.ndarray, n: int, w: int) -> np.ndarray:
    """``y`` extended by ``n`` samples at each end by odd reflection about the end value of a
    straight line fitted to the ``w`` samples there (one grid step either way): a trend
    continues, and the noise of the one end sample is not pinned (step 6 of the module docstring)."""
    if y.size <= n + 1:
        return np.pad(y, n, mode="reflect", reflect_type="odd") if y.size > 1 else np.full(2 * n + 1, y[0])
    w = min(y.size, w)
    x = np.arange(w, dtype=np.float64)
    start = float(np.polyval(np.polyfit(x, y[:w], 1), 0.0))
    end = float(np.polyval(np.polyfit(x, y[-w:], 1), w - 1.0))
    return np.concatenate([2 * start - y[1:n + 1][::-1], y, 2 * end - y[-n - 1:-1][::-1]])
