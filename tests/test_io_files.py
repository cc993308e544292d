"""CSV and MAT readers and writers on a real simulator record: export, mess it up like a real log
(jitter, dropped rows, a 30 s block missing, degrees, rps), import, compare with the native record."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from remus_env.control_data import collect_control
from remus_env.dataset import Dataset, load_dataset
from remus_io import LogError, export_csv, export_dataset, export_mat, import_log, load_mapping
from remus_io.matlab import is_mat73, read_mat
from remus_io.tabular import read_table

pd = pytest.importorskip("pandas")

DT = 0.5
JITTER = 0.02


@pytest.fixture(scope="module")
def record() -> Dataset:
    """120 s of a closed-loop control episode at 0.5 s (240 samples, all 12 states, 3 commands)."""
    return collect_control(1, sample_time=DT, record_seconds=120.0, seed=3)[0]


def interpolation_tolerance(x: np.ndarray, hole: float) -> np.ndarray:
    """Per column: the error bound of linear interpolation between stamps off by up to JITTER and
    samples up to ``hole`` seconds apart: 2 JITTER max|x'| (both neighbours' stamps moved) plus
    hole^2 / 8 max|x''| (the curvature term), from the native record's differences."""
    d1 = np.max(np.abs(np.diff(x, axis=0)), axis=0) / DT
    d2 = np.max(np.abs(np.diff(x, 2, axis=0)), axis=0) / DT ** 2
    return 2 * JITTER * d1 + hole ** 2 / 8 * d2 + 1e-9


def test_csv_round_trip_exact(tmp_path: Path, record: Dataset) -> None:
    path = tmp_path / "run.csv"
    mapping = export_csv(record, path)
    assert path.with_suffix(".toml").exists() and mapping["channels"]["psi"]["unit"] == "deg"
    assert mapping["channels"]["r"]["unit"] == "deg/s" and mapping["channels"]["rpm"]["unit"] == "rpm"
    header = path.read_text().splitlines()[0]
    assert header == "t,u,v,w,p,q,r,x,y,z,phi,theta,psi,rpm,delta_r,delta_s"
    back = import_log(path, path.with_suffix(".toml"))
    assert back.meta["channels"]["states"]["names"] == record.channels["states"]["names"]
    assert back.input_names == ["rpm", "delta_r", "delta_s"] and back.output_columns == list(range(6))
    np.testing.assert_allclose(back.states, record.states, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(back.commands, record.commands, rtol=1e-12, atol=1e-12)
    prov = back.meta["import"]
    assert prov["format"] == "csv" and prov["file"] == str(path.resolve()) and len(prov["sha256"]) == 64
    assert prov["mapping"]["sample_time"] == DT and prov["report"]["samples"] == 240
    assert load_dataset(back.save(tmp_path / "ds")).meta["import"] == prov


def test_csv_messy_log(tmp_path: Path, record: Dataset) -> None:
    """Jitter +/-20 ms, 1 % of rows dropped, 30 s removed, angles in degrees, the propeller in rps,
    one glitch: with fill="interpolate" the import gives two segments whose values agree with the
    native record within the interpolation bound (interpolation_tolerance); the glitch is the one
    outlier found and dropped. With the default fill="split" every dropped row and the glitch split
    the record instead, and every sample kept is the native one (the jitter snapped away)."""
    path = tmp_path / "messy.csv"
    export_csv(record, path)
    frame = pd.read_csv(path)
    rng = np.random.default_rng(7)
    n = len(frame)
    frame["t"] = frame["t"] + np.r_[0.0, rng.uniform(-JITTER, JITTER, n - 2), 0.0]  # ends kept exact
    frame.loc[200, "u"] += 0.5  # a DVL glitch at t = 100 s
    frame["rpm"] = frame["rpm"] / 60.0
    frame = frame.rename(columns={"rpm": "prop_rps"})
    drop = rng.choice(np.arange(1, n - 1), size=n // 100, replace=False)
    block = (record.t >= 50.0) & (record.t < 80.0)
    keep = np.ones(n, bool)
    keep[drop] = False
    keep &= ~block
    frame[keep].to_csv(path, index=False)
    mapping = load_mapping(path.with_suffix(".toml")).to_dict()
    mapping["channels"]["rpm"] = {"from": "prop_rps", "unit": "rps", "role": "input"}
    mapping["cleaning"]["outliers"] = "drop"
    split = import_log(path, mapping)
    rows = np.rint(split.t / DT).astype(int)
    assert not np.isin(rows, drop).any() and 200 not in rows and len(split.meta["segments"]) >= 2 + 1
    for got, native in ((split.states, record.states), (split.commands, record.commands)):
        np.testing.assert_allclose(got, native[rows], rtol=1e-12, atol=1e-12)
    mapping["cleaning"]["fill"] = "interpolate"
    ds = import_log(path, mapping)
    assert len(ds.meta["segments"]) == 2
    (a0, b0), (a1, b1) = ds.segment_bounds
    assert ds.t[b0 - 1] <= 50.0 and ds.t[a1] >= 79.5 and ds.t[b0 - 1] >= 48.0 and ds.t[a1] <= 81.0
    rows = np.rint(ds.t / DT).astype(int)
    np.testing.assert_allclose(ds.t, record.t[rows], atol=1e-12)  # on the native grid (t[0] exact)
    hole = 2 * DT + 2 * JITTER  # one dropped row (two in a row have probability < 1e-3 here)
    for got, native in ((ds.states, record.states), (ds.commands, record.commands)):
        tol = interpolation_tolerance(native, hole)
        err = np.abs(got - native[rows])
        assert np.all(err <= tol), f"largest error / tolerance {np.max(err / tol):.3g}"
    rep = ds.meta["import"]["report"]
    assert rep["channels"]["u"]["gaps"] == 1 and rep["channels"]["psi"]["unit"] == "deg"
    # the glitch is found (at its jittered stamp) and dropped; nothing in the real dynamics is
    assert rep["channels"]["u"]["outliers"] == 1 and abs(rep["channels"]["u"]["outlier_times"][0] - 100.0) <= JITTER
    assert sum(c.get("outliers", 0) for c in rep["channels"].values()) == 1
    assert rep["channels"]["u"]["outliers_dropped"] == 1
    assert ds.meta["channels"]["commands"]["units"] == ["rpm", "rad", "rad"]


@pytest.mark.parametrize("version", ["5", "7.3"])
def test_mat_round_trip(tmp_path: Path, record: Dataset, version: str) -> None:
    pieces = record.subset(0, 100, "a"), record.subset(130, 240, "b")  # a record with a gap
    gappy = Dataset.from_channels(
        np.concatenate([p.t for p in pieces]), np.vstack([p.states for p in pieces]),
        np.vstack([p.commands for p in pieces]), state_names=list(record.channels["states"]["names"]),
        state_units=list(record.channels["states"]["units"]), state_roles=["output"] * 6 + ["state"] * 6,
        command_names=list(record.channels["commands"]["names"]),
        command_units=list(record.channels["commands"]["units"]), sample_time=DT, name="gappy",
        segments=[[0, 100], [100, 210]])
    path = tmp_path / f"run{version}.mat"
    export_mat(gappy, path, version=version)
    assert is_mat73(path) == (version == "7.3")
    series = read_mat(path)  # every variable as long as t: the channels, not "segments"
    assert set(series) == set(record.channels["states"]["names"]) | set(record.channels["commands"]["names"])
    np.testing.assert_array_equal(series["u"].values, gappy.states[:, 0])
    back = import_log(path, path.with_suffix(".toml"))
    assert back.meta["segments"] == [[0, 100], [100, 210]] and back.name == "gappy"
    np.testing.assert_allclose(back.t, gappy.t, atol=1e-12)
    np.testing.assert_allclose(back.states, gappy.states, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(back.commands, gappy.commands, rtol=1e-12, atol=1e-12)
    assert back.meta["import"]["format"] == "mat"


def test_mat_keys_structs_and_columns(tmp_path: Path) -> None:
    from scipy.io import savemat

    t = np.arange(0, 20, 0.5)
    nav = {"u": np.sin(t)[:, None], "depth": np.cos(t)}
    pose = np.column_stack([t * 2, t * 3, np.sin(t) * 2])
    path = tmp_path / "v5.mat"
    savemat(path, {"time_ms": (t * 1000)[:, None], "nav": nav, "pose": pose, "label": "run"})
    s = read_mat(path, time="time_ms", time_unit="ms", keys=["nav.u", "pose[:, 2]", "pose[:,0]"])
    np.testing.assert_allclose(s["nav.u"].t, t)
    np.testing.assert_allclose(s["pose[:, 2]"].values, np.sin(t) * 2)
    np.testing.assert_allclose(s["pose[:,0]"].values, t * 2)
    every = read_mat(path, time="time_ms", time_unit="ms")
    assert set(every) == {"nav.u", "nav.depth", "pose[:, 0]", "pose[:, 1]", "pose[:, 2]"}
    for key, problem in [("nav.v", r"no variable 'nav.v' \(nav holds: depth, u\)"),
                         ("pose", r"'pose' has shape \(40, 3\); address a column: pose\[:, 0\] .. pose\[:, 2\]"),
                         ("pose[:, 3]", r"'pose' has 3 columns"), ("nav", r"'nav' is a struct; address a field"),
                         ("label", r"'label' is not numeric"), ("speed", r"no variable 'speed' \(the file holds")]:
        with pytest.raises(LogError, match=problem):
            read_mat(path, time="time_ms", keys=[key])


def test_mat73_struct(tmp_path: Path) -> None:
    h5py = pytest.importorskip("h5py")
    t = np.arange(0, 10, 0.5)
    path = tmp_path / "v73.mat"
    with h5py.File(path, "w", userblock_size=512) as f:
        f.create_dataset("t", data=t[None, :])  # MATLAB's n x 1, stored transposed
        g = f.create_group("nav")
        g.create_dataset("att", data=np.vstack([np.sin(t), np.cos(t)]))  # n x 2 in MATLAB
    with open(path, "r+b") as f:
        f.write(b"MATLAB 7.3 MAT-file".ljust(116, b" "))
    assert is_mat73(path)
    s = read_mat(path, keys=["nav.att[:, 1]"])
    np.testing.assert_allclose(s["nav.att[:, 1]"].values, np.cos(t))


def test_table_errors(tmp_path: Path) -> None:
    with pytest.raises(LogError, match=r"nope.csv: file not found"):
        read_table(tmp_path / "nope.csv")
    p = tmp_path / "noheader.csv"
    p.write_text("0,1.0,2.0\n0.5,1.1,2.1\n")
    with pytest.raises(LogError, match=r"no header row"):
        read_table(p)
    p = tmp_path / "log.csv"
    p.write_text("time,speed,mode\n0,1.0,auto\n0.5,,auto\n1.0,x1,auto\n")
    with pytest.raises(LogError, match=r"no time column 't'; the columns are: time, speed, mode"):
        read_table(p)
    with pytest.raises(LogError, match=r"no column 'depth'; the columns are: time, speed, mode"):
        read_table(p, time="time", columns=["depth"])
    with pytest.raises(LogError, match=r"column 'speed' is not numeric: line 4 holds 'x1'"):
        read_table(p, time="time", columns=["speed"])
    p.write_text("time;speed;mode\n0;1.0;auto\n0.5;;auto\n")
    s = read_table(p, time="time")
    assert set(s) == {"speed"} and np.isnan(s["speed"].values[1])  # the text column left out, hole kept


def test_table_datetime_and_tsv(tmp_path: Path) -> None:
    p = tmp_path / "log.tsv"
    p.write_text("when\tdepth\n2024-05-01T12:00:00.000\t1.5\n2024-05-01T12:00:00.250\t1.6\n\t1.7\n")
    s = read_table(p, time="when")
    t = s["depth"].t
    assert t[1] - t[0] == pytest.approx(0.25) and math.isnan(t[2])
    assert t[0] == pytest.approx(1714564800.0)


def test_export_dataset_dispatch(tmp_path: Path, record: Dataset) -> None:
    assert export_dataset(record, tmp_path / "a.csv", angle_unit="rad") == tmp_path / "a.csv"
    assert load_mapping(tmp_path / "a.toml").channels[11].unit == "rad"
    assert export_dataset(record, tmp_path / "b.mat", mat_version="7.3") == tmp_path / "b.mat"
    assert is_mat73(tmp_path / "b.mat")
    with pytest.raises(ValueError, match="unknown format 'xls'"):
        export_dataset(record, tmp_path / "c.xls", "xls")
    (tmp_path / "c.xls").write_text("t,u\n")
    with pytest.raises(LogError, match=r"cannot tell the format from the extension '.xls'"):
        import_log(tmp_path / "c.xls", tmp_path / "a.toml")


def test_bag_round_trip_through_the_api(tmp_path: Path, record: Dataset) -> None:
    """export_dataset(..., "bag") and import_log on the bag folder with the mapping written in it."""
    pytest.importorskip("rosbags")
    from remus_io.bag import MAPPING_FILE

    short = record.subset(0, 60, "short")
    bag = export_dataset(short, tmp_path / "run_bag", "bag")
    back = import_log(bag, bag / MAPPING_FILE)
    assert back.meta["import"]["format"] == "bag" and back.meta["segments"] == [[0, 60]]
    np.testing.assert_allclose(back.states, short.states, atol=1e-9)
    np.testing.assert_allclose(back.commands, short.commands, atol=1e-9)
