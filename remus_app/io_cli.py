"""``remus import`` and ``remus export``: your own vehicle's logs in and datasets out.

    remus import FILE (--mapping M.toml | --sample-time DT --channel NAME=FROM[:UNIT][:ROLE] ...)
                 [--channel ...] [--time FROM[:UNIT]] [--sample-time DT] [--name NAME]
                 [--max-gap S] [--outliers flag|drop|none] [--format csv|mat|bag] --out DIR
    remus export DATASET --format csv|mat|bag --out PATH [--angle-unit deg|rad] [--mat-version 5|7.3]

``remus import`` reads the log (CSV/TSV, MAT or a ROS 2 bag; the format from the extension
unless ``--format``), applies the mapping (the file, then the flags on top: a ``--channel``
adds a channel or replaces the one of that name), cleans and resamples it
(:mod:`remus_io.timeline`) and writes ``DIR/NAME.npz`` + ``DIR/NAME.json`` (schema 2, source
``"log"``), then prints one line: the samples, the segments and what the cleaning did.
``remus export`` writes a dataset as CSV or MAT (each with the ``.toml`` mapping beside that
imports it back: ``remus import PATH --mapping PATH.toml``) or as a bag folder (with its
``mapping.toml``).

Errors are one line, exit status 2 (:mod:`remus_app.cli`): the mapping's, the reader's and the
timeline's (:class:`remus_io.mapping.LogError`, a ``ValueError``), the dataset loader's. A
missing pandas (CSV), h5py (MAT v7.3) or rosbags (bags) is the ``import`` extra's install hint.
``--out`` is checked before any work.
"""

from __future__ import annotations

import argparse
import importlib
from pathlib import Path
from typing import Any, Sequence

from . import argtypes
from .requires import DISTRIBUTION, MissingDependency, UsageError, check_out_dir, reported

#: the optional module each format needs (MAT v5 needs only scipy, a base dependency)
NEEDS = {"csv": "pandas", "mat73": "h5py", "bag": "rosbags"}
#: the extra that holds them
EXTRA = "import"


def require_import_extra(module: str, who: str) -> None:
    """Import ``module`` or raise :class:`~remus_app.requires.MissingDependency` with the ``import`` extra's hint.

    :param module: ``pandas``, ``h5py`` or ``rosbags``
    :param who: the command
    """
    try:
        importlib.import_module(module)
    except ImportError as e:
        if (e.name or module).split(".")[0] != module:
            raise
        raise MissingDependency(f'{who}: needs {module}; install with pip install "{DISTRIBUTION}[{EXTRA}]"') from None


def add_io_parsers(sub: "argparse._SubParsersAction[Any]") -> None:
    """Add ``remus import`` and ``remus export`` to the sub-parsers of ``remus``.

    :param sub: what ``add_subparsers`` returned
    """
    p = sub.add_parser("import", help="import your own vehicle's log (CSV, MAT, ROS 2 bag) as a dataset",
                       description="Read a log, map its signals to channels (units, roles), clean and resample "
                                   "it onto one grid, split it at gaps and write DIR/NAME.npz + DIR/NAME.json.")
    p.add_argument("file", metavar="FILE", help="the log: .csv/.tsv/.txt, .mat, .db3/.mcap or a bag folder")
    p.add_argument("--mapping", default=None, metavar="M.toml", help="the mapping file (docs: remus_io.mapping)")
    p.add_argument("--channel", action="append", default=[], metavar="NAME=FROM[:UNIT][:ROLE]",
                   help="add or replace a channel, e.g. u=dvl_u:knots:output (repeatable)")
    p.add_argument("--time", default=None, metavar="FROM[:UNIT]", help="the time stamps, e.g. t:ms (default t:s)")
    p.add_argument("--sample-time", type=argtypes.positive_seconds(3600.0), default=None,
                   help="resampling target [s] (overrides the mapping's)")
    p.add_argument("--name", default=None, help="dataset name (default: the mapping's, else the file's stem)")
    p.add_argument("--max-gap", type=argtypes.positive_seconds(1e6), default=None,
                   help="a hole longer than this [s] splits the record (default 5 sample times)")
    p.add_argument("--outliers", choices=("flag", "drop", "none"), default=None,
                   help="spikes: report them (flag, default), drop and interpolate them, or skip the test")
    p.add_argument("--format", choices=("csv", "mat", "bag"), default=None, help="default: from the extension")
    p.add_argument("--out", required=True, help="output folder (created if missing)")
    p.set_defaults(func=run_import)

    e = sub.add_parser("export", help="export a dataset as CSV, MAT or a ROS 2 bag (with the mapping back)",
                       description="Write a dataset as CSV or MAT (with PATH.toml, the mapping that imports it "
                                   "back) or as a ROS 2 bag folder (with its mapping.toml).")
    e.add_argument("dataset", metavar="DATASET", help="the dataset (.npz, .json or the stem)")
    e.add_argument("--format", choices=("csv", "mat", "bag"), required=True)
    e.add_argument("--out", required=True, metavar="PATH", help="the file (or bag folder) to write")
    e.add_argument("--angle-unit", choices=("deg", "rad"), default="deg", help="CSV: angles and rates in (default deg)")
    e.add_argument("--mat-version", choices=("5", "7.3"), default="5", help="MAT: file version (default 5)")
    e.set_defaults(func=run_export)


def _needs(fmt: str, path: Path) -> "str | None":
    """The optional module reading ``path`` in ``fmt`` needs (:data:`NEEDS`), or ``None``."""
    if fmt == "mat":
        from remus_io.matlab import is_mat73

        return NEEDS["mat73"] if path.is_file() and is_mat73(path) else None
    return NEEDS.get(fmt)


def run_import(args: argparse.Namespace) -> int:
    """``remus import``: build the mapping, check ``--out``, import, write, print the summary.

    :param args: the parsed options
    """
    who = "remus import"
    from remus_env.dataset import dataset_files
    from remus_io.api import detect_format, import_log
    from remus_io.mapping import apply_flags, load_mapping

    path = Path(args.file)
    with reported(who, ValueError):
        base = load_mapping(args.mapping) if args.mapping else None
        mapping = apply_flags(base, args.channel, args.time, args.sample_time, args.name, args.max_gap,
                              args.outliers)
        if not path.exists():
            raise UsageError(f"{who}: {path}: file not found")
        fmt = args.format or detect_format(path)
    module = _needs(fmt, path)
    if module:
        require_import_extra(module, who)
    out = check_out_dir(args.out, who)
    with reported(who, ValueError):
        ds = import_log(path, mapping, fmt)
    files = dataset_files(out / ds.name)
    _refuse_clash(who, files, [path])
    with reported(who, ValueError, OSError):  # a write error after the --out check: disk full, NAME.npz a folder
        npz = ds.save(out)
    print(summary(ds, npz))
    return 0


def _refuse_clash(who: str, outputs: "Sequence[Path]", inputs: "Sequence[Path]") -> None:
    """Refuse, before writing, an output that is an input or another output of the same command
    (:func:`remus_env.files.clash`): nothing a command writes may destroy what it reads."""
    from remus_env.files import clash

    found = clash(outputs, inputs)
    if found is not None:
        out, other, is_input = found
        what = "an input of this command" if is_input else "another file this command writes"
        raise UsageError(f"{who}: would overwrite {other}, {what}, with {out}; choose another --out")


def summary(ds: Any, npz: Path) -> str:
    """The one line ``remus import`` prints: samples, segments, what the cleaning did, where.

    :param ds: the imported dataset
    :param npz: the file written
    """
    rep = ds.meta["import"]["report"]
    chans = rep["channels"].values()
    parts = [f"{len(ds)} samples at {ds.sample_time:g} s", f"{rep['segments']} segment(s)",
             f"{len(ds.output_names)} output(s), {ds.commands.shape[1]} input(s)"]
    counts = {"resampled with anti-aliasing": sum(bool(c.get("anti_aliased")) for c in chans),
              "duplicate stamps averaged": sum(c.get("duplicates", 0) for c in chans),
              "rows out of order": sum(c.get("out_of_order", 0) for c in chans),
              "NaN values": sum(c.get("nan_values", 0) for c in chans),
              "gaps": sum(c.get("gaps", 0) for c in chans),
              "outliers " + ("dropped" if rep["outliers"] == "drop" else "flagged"):
                  sum(c.get("outliers", 0) for c in chans)}
    parts += [f"{v} {k}" for k, v in counts.items() if v]
    if rep["notes"]:
        parts.append(f"{len(rep['notes'])} short segment(s) dropped")
    return f"{ds.name}: " + ", ".join(parts) + f" -> {npz}"


def run_export(args: argparse.Namespace) -> int:
    """``remus export``: load the dataset, write it in the format asked.

    :param args: the parsed options
    """
    who = "remus export"
    from remus_env.dataset import dataset_files, load_dataset
    from remus_io.api import export_dataset

    with reported(who, ValueError):
        ds = load_dataset(args.dataset)
    module = NEEDS["mat73"] if args.format == "mat" and args.mat_version == "7.3" else NEEDS.get(args.format)
    if args.format == "csv":
        module = None  # writing CSV needs only numpy
    if module:
        require_import_extra(module, who)
    out = Path(args.out)
    if args.format in ("csv", "mat"):
        _refuse_clash(who, [out, out.with_suffix(".toml")], dataset_files(args.dataset))
    check_out_dir(out.parent, who, "--out's folder")
    with reported(who, ValueError, OSError):
        written = export_dataset(ds, out, args.format, angle_unit=args.angle_unit, mat_version=args.mat_version)
    extra = {"csv": f" (+ {written.with_suffix('.toml')})", "mat": f" (+ {written.with_suffix('.toml')})",
             "bag": ""}[args.format]
    print(f"{ds.name}: {len(ds)} samples, {len(ds.segment_bounds)} segment(s) -> {written}{extra}")
    return 0
