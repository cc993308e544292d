"""``remus import`` / ``remus export`` on tiny files: the summary line, the files, the one-line errors."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from remus_app.cli import main
from remus_env.dataset import load_dataset

pytest.importorskip("pandas")


def tiny_csv(path: Path, n: int = 80) -> Path:
    """A boat log: time in ms, speed in knots, yaw rate in deg/s, thrust in percent, a battery voltage."""
    t = np.arange(n) * 250.0  # 4 Hz
    rows = ["time_ms,speed_kn,yaw_dps,thrust,battery"]
    for k, tk in enumerate(t):
        rows.append(f"{tk:.0f},{2 + np.sin(k / 9):.6f},{10 * np.cos(k / 7):.6f},{50 + 20 * np.sin(k / 13):.6f},12.6")
    path.write_text("\n".join(rows) + "\n")
    return path


FLAGS = ["--time", "time_ms:ms", "--sample-time", "0.5", "--channel", "speed=speed_kn:knots:output",
         "--channel", "yaw_rate=yaw_dps:deg/s:output", "--channel", "thrust=thrust:1:input",
         "--channel", "battery=battery:1:auxiliary"]


def test_import_with_flags_then_export(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = tiny_csv(tmp_path / "boat.csv")
    assert main(["import", str(log), *FLAGS, "--out", str(tmp_path / "data")]) == 0
    line = capsys.readouterr().out.strip()
    assert line.startswith("boat: 40 samples at 0.5 s, 1 segment(s), 2 output(s), 1 input(s)")
    assert "resampled with anti-aliasing" in line and line.endswith(str(tmp_path / "data" / "boat.npz"))
    ds = load_dataset(tmp_path / "data" / "boat.npz")
    assert ds.output_names == ["speed", "yaw_rate"] and ds.input_names == ["thrust"]
    assert ds.meta["channels"]["states"]["units"] == ["m/s", "rad/s", "1"]
    assert ds.states[0, 0] == pytest.approx(2 * 1852 / 3600, rel=1e-3)
    # export as CSV, then the exported mapping imports it back into the same dataset
    out = tmp_path / "exp" / "boat_export.csv"
    assert main(["export", str(tmp_path / "data" / "boat.npz"), "--format", "csv", "--out", str(out)]) == 0
    assert "40 samples, 1 segment(s)" in capsys.readouterr().out
    assert main(["import", str(out), "--mapping", str(out.with_suffix(".toml")), "--name", "again",
                 "--out", str(tmp_path / "data")]) == 0
    capsys.readouterr()
    again = load_dataset(tmp_path / "data" / "again.npz")
    np.testing.assert_allclose(again.states, ds.states, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(again.commands, ds.commands, rtol=1e-12, atol=1e-12)
    assert main(["export", str(tmp_path / "data" / "again.json"), "--format", "mat", "--mat-version", "7.3",
                 "--out", str(tmp_path / "exp" / "again.mat")]) == 0
    assert (tmp_path / "exp" / "again.toml").exists()


def test_import_with_mapping_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = tiny_csv(tmp_path / "boat.csv")
    m = tmp_path / "m.toml"
    m.write_text('sample_time = 1.0\nname = "run1"\n[time]\nfrom = "time_ms"\nunit = "ms"\n'
                 '[channels.speed]\nfrom = "speed_kn"\nunit = "knots"\nrole = "output"\n'
                 '[channels.thrust]\nunit = "1"\nrole = "input"\n')
    assert main(["import", str(log), "--mapping", str(m), "--out", str(tmp_path / "d")]) == 0
    assert capsys.readouterr().out.startswith("run1: 20 samples at 1 s")
    meta = json.loads((tmp_path / "d" / "run1.json").read_text())
    assert meta["source"] == "log" and meta["import"]["format"] == "csv"
    assert meta["import"]["mapping"]["channels"]["thrust"]["from"] == "thrust"


@pytest.mark.parametrize("args, message", [
    (["--mapping", "MISSING"], r"remus import: mapping .*missing.toml: file not found"),
    (["--sample-time", "0.5", "--channel", "speed=nope:knots:output", "--time", "time_ms:ms"],
     r"remus import: log .*boat.csv: no column 'nope'; the columns are: time_ms, speed_kn"),
    (["--sample-time", "0.5", "--channel", "speed=speed_kn:furlong:output"], r"unit is required|unknown unit"),
    (["--channel", "speed=speed_kn:knots:output"], r"give --mapping FILE.toml or --sample-time"),
    (["--sample-time", "0.5", "--time", "time_ms:ms", "--channel", "speed=speed_kn:knots:output",
      "--channel", "battery=battery:1:input"], r"channel 'battery' \(input, from 'battery'\) is constant"),
    (["--sample-time", "-1", "--channel", "u=speed_kn"], r"remus import: argument --sample-time"),
])
def test_import_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str],
                                    message: str) -> None:
    log = tiny_csv(tmp_path / "boat.csv")
    args = [a.replace("MISSING", str(tmp_path / "missing.toml")) for a in args]
    assert main(["import", str(log), *args, "--out", str(tmp_path / "d")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert re.search(message, err), err


def test_import_missing_file_and_export_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["import", str(tmp_path / "none.csv"), *FLAGS, "--out", str(tmp_path / "d")]) == 2
    assert "none.csv: file not found" in capsys.readouterr().err
    assert main(["export", str(tmp_path / "none.npz"), "--format", "csv", "--out", str(tmp_path / "x.csv")]) == 2
    assert "remus export: dataset" in capsys.readouterr().err


def test_missing_pandas_is_the_install_hint(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    log = tiny_csv(tmp_path / "boat.csv")
    monkeypatch.setitem(sys.modules, "pandas", None)  # import pandas now fails as if not installed
    assert main(["import", str(log), *FLAGS, "--out", str(tmp_path / "d")]) == 2
    assert capsys.readouterr().err.strip() == 'remus import: needs pandas; install with pip install "remus100-gym[import]"'
    assert not (tmp_path / "d").exists()  # refused before any work
