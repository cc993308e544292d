"""Every user error of ``remus`` is one line, ``remus <command>: <message>``, exit status 2.

The bulk runs :func:`remus_app.cli.main` in-process (fast); a few real subprocesses prove that
no traceback reaches stderr of the console script. The inputs are tiny: a 120 s record (80
samples), a 6 s one (too short for any model) and an RNN1 trained for one epoch.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from remus_app.cli import main

ROOT = Path(__file__).resolve().parents[1]
RECORD = "exp4_chirp_ramp_all"


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    """Tiny inputs: a record, a too-short record, a trained RNN1, a corrupt model, a plain file."""
    root = tmp_path_factory.mktemp("cli_errors")
    for name, seconds, dt in (("data", "120", "1.5"), ("short", "6", "1.5"), ("slow", "120", "3.0")):
        assert main(["collect", "--experiment", "4", "--record-seconds", seconds, "--sample-time", dt,
                     "--out", str(root / name), "--quiet", "--no-plots"]) == 0
    data = root / "data" / f"{RECORD}.npz"
    assert main(["train", "--model", "rnn1", "--data", str(data), "--out", str(root / "rnn1"), "--epochs", "1",
                 "--restarts", "1", "--quiet"]) == 0
    shutil.copytree(root / "rnn1", root / "broken")
    (root / "broken" / "tensors.pt").unlink()
    (root / "afile").write_text("not a folder\n")
    (root / "empty.csv").write_text("")
    (root / "bom.csv").write_bytes(b"\xef\xbb\xbf# only a comment\n")
    (root / "deep.json").write_text('{"sample_time": 0.5, "x": ' + "[" * 100000 + "]" * 100000 + "}")
    (root / "huge.toml").write_text("sample_time = " + "9" * 400 + "\n")
    (root / "bad.mat").write_bytes(b"MATLAB 5.0 MAT-file" + bytes(200))
    return {"data": str(data), "short": str(root / "short" / f"{RECORD}.npz"), "model": str(root / "rnn1"),
            "slow": str(root / "slow" / f"{RECORD}.npz"),
            "broken": str(root / "broken"), "file": str(root / "afile"), "tmp": str(root)}


# (argv with {placeholders} of the fixture, a word the message must contain)
CASES: list[tuple[str, str]] = [
    # remus collect
    ("collect --experiment 4 --out {tmp}/c --record-seconds 0", "--record-seconds"),
    ("collect --experiment 4 --out {tmp}/c --record-seconds nan", "--record-seconds"),
    ("collect --experiment 4 --out {tmp}/c --record-seconds 1e12", "--record-seconds"),
    ("collect --experiment 4 --out {tmp}/c --record-seconds 2", "fewer than 2 samples"),
    ("collect --experiment 4 --out {tmp}/c --sample-time 0", "--sample-time"),
    ("collect --experiment 4 --out {tmp}/c --record-seconds 30 --sample-time 0.15", "multiple"),  # the collector's rule
    ("collect --experiment 4 --out {tmp}/c --params nosuch", "nosuch"),
    ("collect --experiment 4 --out {tmp}/c --seed -1", "--seed"),
    ("collect --experiment 9 --out {tmp}/c", "--experiment"),
    ("collect --experiment 4", "--out"),
    ("collect --experiment 4 --out {file}", "not a folder"),
    ("collect --experiment 4 --out {file}/sub", "cannot create"),
    # remus train
    ("train --model rnn1 --data {data} --out {tmp}/t --split 0", "--split"),
    ("train --model rnn1 --data {data} --out {tmp}/t --split 1.5", "--split"),
    ("train --model rnn1 --data {data} --out {tmp}/t --split nan", "--split"),
    ("train --model rnn1 --data {data} --out {tmp}/t --lags 0", "--lags"),
    ("train --model rnn1 --data {data} --out {tmp}/t --epochs -5", "--epochs"),
    ("train --model rnn1_ensemble --data {data} --out {tmp}/t --members 1", "--members"),
    ("train --model rnn1 --data {data} --out {tmp}/t --members 3", "does not apply"),
    ("train --model mogp_pitc --data {data} --out {tmp}/t --inducing -10", "--inducing"),
    ("train --model mogp --data {data} --out {tmp}/t --max-iter -1", "--max-iter"),
    ("train --model rnn1 --data {data} --out {tmp}/t --restarts 0", "--restarts"),
    ("train --model rnn1 --data {data} --out {tmp}/t --seed -3", "--seed"),
    ("train --model mogp --data {data} --out {tmp}/t --epochs 3", "does not apply"),
    ("train --model svm --data {data} --out {tmp}/t", "invalid choice"),
    ("train --model rnn1 --data {tmp}/nosuch.npz --out {tmp}/t", "nosuch"),
    ("train --model rnn1 --data {short} --out {tmp}/t --quiet", RECORD),  # the model's rule: too few samples
    ("train --model rnn1 --data {data} --out {file}", "not a folder"),
    ("train --model rnn1 --data {data} {slow} --out {tmp}/t --quiet", "sample time"),  # cause 2: 1.5 s and 3 s records
    ("train --model rnn1 --data {data} --out {file}/sub", "cannot create"),
    ("train --kind mogp --data {data} --out {tmp}/t", "use --model"),  # one flag vocabulary: --model
    # remus evaluate
    ("evaluate --model {model} --data {data} --out {tmp}/e --propagation mc", "predictive variance"),
    ("evaluate --model {model} --data {data} --out {tmp}/e --propagation taylor", "predictive variance"),
    ("evaluate --model {model} --data {data} --out {tmp}/e --propagation magic", "invalid choice"),
    ("evaluate --model {model} --data {data} --out {tmp}/e --particles 1", "--particles"),
    ("evaluate --model {model} --data {data} --out {tmp}/e --train-fraction 0", "--train-fraction"),
    ("evaluate --model {model} --data {data} --out {tmp}/e --seed -1", "--seed"),
    ("evaluate --model {model} --data {short} --out {tmp}/e", "too few"),
    ("evaluate --model {model} --data {slow} --out {tmp}/e", "sample time"),  # cause 2: a 1.5 s model, a 3 s record
    ("evaluate --model {tmp}/nomodel --data {data} --out {tmp}/e", "nomodel"),
    ("evaluate --model {broken} --data {data} --out {tmp}/e", "broken"),
    ("evaluate --model {model} --data {tmp}/nosuch.npz --out {tmp}/e", "nosuch"),
    ("evaluate --model {model} --data {data} --out {file}", "not a folder"),
    ("collect --experiment control --episodes 1000000000 --out {tmp}/c", "episodes"),
    # remus import / export
    ("import {tmp}/nosuch.csv --sample-time 0.5 --channel u=u --out {tmp}/i", "file not found"),
    ("import {tmp}/empty.csv --sample-time 0.5 --channel u=u --out {tmp}/i", "empty"),
    ("import {tmp}/bom.csv --sample-time 0.5 --channel u=u --out {tmp}/i", "empty"),
    ("import {tmp}/empty.csv --mapping {tmp}/deep.json --out {tmp}/i", "nested"),
    ("import {tmp}/empty.csv --mapping {tmp}/huge.toml --out {tmp}/i", "64-bit"),
    ("import {tmp}/bad.mat --sample-time 0.5 --channel u=u --out {tmp}/i", "MAT"),
    ("import {tmp}/empty.csv --sample-time 0.5 --channel u=u --out {file}", "not a folder"),
    ("export {data} --format csv --out {data}", "an input of this command"),
    ("export {data} --format mat --out {tmp}/y.toml", "another file this command writes"),
    ("export {tmp}/nosuch.npz --format csv --out {tmp}/x.csv", "nosuch"),
    ("evaluate --kind {model} --data {data} --out {tmp}/e", "use --model"),
    # remus reproduce
    ("reproduce --out {tmp}/r --threads -1", "--threads"),
    ("reproduce --out {tmp}/r --jobs 0", "--jobs"),
    ("reproduce --out {tmp}/r --seeds -1", "--seeds"),
    ("reproduce --out {tmp}/r --seeds 0 1099511627776", "--seeds"),
    ("reproduce --out {tmp}/r --seeds 1 1", "twice"),
    ("reproduce --out {tmp}/r --experiments 9", "--experiments"),
    ("reproduce --out {file} --quick", "not a folder"),
    # remus bench
    ("bench --out {file}", "not a folder"),
    ("bench --out {file}/sub", "cannot create"),
    ("bench --out {tmp}/b --only nosuch", "invalid choice"),
    # remus
    ("nosuch", "invalid choice"),
]


def _argv(template: str, work: dict[str, str]) -> list[str]:
    return template.format(**work).split()


def _one_line(err: str, command: str) -> str:
    assert "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    prefix = f"remus {command}: " if command in ("collect", "import", "export", "train", "evaluate", "reproduce",
                                                  "bench") else "remus: "
    assert lines[0].startswith(prefix), lines[0]
    return lines[0]


@pytest.mark.parametrize("template,word", CASES, ids=[c[0].split(" --out")[0][:40] + " | " + c[0][-28:] for c in CASES])
def test_user_error_is_one_line_exit_2(template: str, word: str, work: dict[str, str],
                                       capsys: pytest.CaptureFixture[str]) -> None:
    argv = _argv(template, work)
    capsys.readouterr()
    assert main(argv) == 2
    captured = capsys.readouterr()
    line = _one_line(captured.err, argv[0])
    assert word.format(**work) in line, line
    assert "Traceback" not in captured.out


def test_out_is_checked_before_any_work(work: dict[str, str], capsys: pytest.CaptureFixture[str],
                                        monkeypatch: pytest.MonkeyPatch) -> None:
    """A bad --out is refused before training, simulating or collecting starts."""
    import remus_env.collect
    import surrogates.simulate
    from surrogates.rnn import RNN1

    def never(*args: Any, **kwargs: Any) -> None:
        raise AssertionError("work started before --out was checked")

    monkeypatch.setattr(RNN1, "fit", never)
    monkeypatch.setattr(surrogates.simulate, "simulate", never)
    monkeypatch.setattr(remus_env.collect, "collect_batch", never)
    for argv in (f"train --model rnn1 --data {work['data']} --out {work['file']} --quiet",
                 f"evaluate --model {work['model']} --data {work['data']} --out {work['file']}/x",
                 f"collect --experiment 4 --record-seconds 30 --out {work['file']}"):
        assert main(argv.split()) == 2
        _one_line(capsys.readouterr().err, argv.split()[0])


def test_help_is_unchanged(capsys: pytest.CaptureFixture[str]) -> None:
    for argv in (["--help"], ["collect", "--help"], ["train", "--help"]):
        with pytest.raises(SystemExit) as e:
            main(argv)
        assert e.value.code == 0
        assert capsys.readouterr().out.startswith("usage: remus")


def test_other_value_errors_are_not_hidden(work: dict[str, str], monkeypatch: pytest.MonkeyPatch) -> None:
    """Only the documented errors of the named calls become one line; a bug elsewhere keeps its
    traceback (here: a ValueError raised while drawing the figure)."""
    import surrogates.plots

    def broken(*args: Any, **kwargs: Any) -> None:
        raise ValueError("a bug in the plotting code")

    monkeypatch.setattr(surrogates.plots, "plot_freerun", broken)
    with pytest.raises(ValueError, match="a bug in the plotting code"):
        main(["evaluate", "--model", work["model"], "--data", work["data"], "--out", f"{work['tmp']}/bug"])


def _strict(text: str) -> Any:
    def refuse(name: str) -> None:
        raise ValueError(f"non-standard JSON constant {name}")

    return json.loads(text, parse_constant=refuse)


def test_metrics_json_is_strict_json_for_a_diverged_run(work: dict[str, str], monkeypatch: pytest.MonkeyPatch,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    import surrogates.metrics

    real = surrogates.metrics.evaluate

    def diverged(*args: Any, **kwargs: Any) -> dict[str, Any]:
        result = real(*args, **kwargs)
        result["metrics"] = {**result["metrics"], "rmse": float("inf"), "sse": float("nan")}
        result["diverged"] = True
        return result

    monkeypatch.setattr(surrogates.metrics, "evaluate", diverged)
    out = Path(work["tmp"]) / "diverged"
    assert main(["evaluate", "--model", work["model"], "--data", work["data"], "--out", str(out)]) == 0
    doc = _strict((out / "metrics.json").read_text())
    assert doc["metrics"]["rmse"] is None and doc["metrics"]["sse"] is None
    assert doc["metrics"]["mae"] is not None and doc["diverged"] is True


def test_jsonio_refuses_nothing_and_writes_null() -> None:
    import numpy as np

    from remus_app.jsonio import dumps

    doc = {"a": float("nan"), "b": [np.float32(np.inf), np.int64(3), np.bool_(True)], "c": np.array([1.0, np.nan])}
    assert _strict(dumps(doc)) == {"a": None, "b": [None, 3, True], "c": [1.0, None]}


def _console(argv: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "remus_app", *argv], capture_output=True, text=True, timeout=300,
                          cwd=str(cwd))


@pytest.mark.parametrize("template", [
    "collect --experiment 4 --out {tmp}/s --record-seconds nan",
    "collect --experiment 4 --out {tmp}/s --record-seconds 30 --sample-time 0.15",
    "train --model rnn1 --data {data} --out {file} --quiet",
    "evaluate --model {model} --data {data} --out {tmp}/s --propagation mc",
    "reproduce --out {tmp}/s --jobs 0",
])
def test_console_script_prints_no_traceback(template: str, work: dict[str, str]) -> None:
    argv = _argv(template, work)
    proc = _console(argv, ROOT)
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    _one_line(proc.stderr, argv[0])
    assert proc.stdout == ""
