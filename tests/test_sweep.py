"""``remus sweep``: Ray Tune over a model kind's settings, scored on a validation record.

One real sweep on a local Ray cluster (2 CPUs, started by the module's fixture and shut down
after it) through :func:`remus_app.cli.main`: four trials of the sparse MOGP (FITC) with a tiny
budget on two 60 s control episodes, scored 8 steps ahead on a 40 s episode of another seed. Its
space draws the output lags from [1, 150]: a trial with 150 lags cannot be trained on 120-sample
records and must be recorded as failed while the others score. The table, the default as trial
0, the best model directory (loaded by :func:`surrogates.registry.load`, rescored, evaluated by
``remus evaluate``) and the refusal of a rerun into the same folder are checked on it. The
user errors are one line, ``remus sweep: ...``, exit status 2, before Ray starts. The space's
checks and the model building run without Ray.
"""

from __future__ import annotations

import csv
import json
import math
import shutil
import tempfile
from pathlib import Path
from typing import Any, Iterator

import pytest

pytest.importorskip("torch")
ray = pytest.importorskip("ray")
pytest.importorskip("ray.tune")

from remus_app import sweep  # noqa: E402
from remus_app.cli import main  # noqa: E402
from remus_env.control_data import collect_control  # noqa: E402
from surrogates import registry  # noqa: E402
from surrogates.narx import Scaler  # noqa: E402
from surrogates.rnn import RNN1Config  # noqa: E402

pytestmark = pytest.mark.usefixtures("one_torch_thread")

KIND = "mogp_fitc"
HORIZON = 8
#: the test sweep's space: tiny budget; 150 output lags cannot be trained on 120 samples
SPACE = {"output_lags": [1, 150], "input_lags": 1, "target": "delta", "num_inducing": [8, 16],
         "max_iter": 3, "max_iter_independent": 3, "attitude": "none", "seed": {"randint": [0, 100]}}
TRIALS = 4


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    """Two 60 s control episodes (training), a 40 s one of another seed (validation), a short
    one (4 s), the space file and bad space files."""
    root = tmp_path_factory.mktemp("sweep")
    for ds in collect_control(2, record_seconds=60, seed=0):
        ds.save(root / "train")
    (val,) = collect_control(1, record_seconds=40, seed=1)
    val.save(root / "val")
    (short,) = collect_control(1, record_seconds=4, seed=2)
    short.save(root / "short")
    (root / "space.json").write_text(json.dumps(SPACE))
    bad = {"unknown_key.json": '{"dropout": [0.1, 0.2]}', "notjson.json": "{not json",
           "badtarget.json": '{"target": ["absolute", "sideways"]}', "zerolag.toml": "output_lags = [0, 1]\n",
           "emptylist.json": '{"num_inducing": []}', "baddist.toml": "num_inducing = {normal = [1, 2]}\n",
           "badbounds.json": '{"num_inducing": {"randint": [64, 8]}}', "list.json": "[1, 2]",
           "space.yaml": "output_lags: [1]\n", "nan.json": '{"num_inducing": {"uniform": [NaN, 1]}}'}
    for name, text in bad.items():
        (root / name).write_text(text)
    (root / "afile").write_text("not a folder\n")
    return {"t0": str(root / "train" / "control_s0_000.npz"), "t1": str(root / "train" / "control_s0_001.npz"),
            "val": str(root / "val" / "control_s1_000.npz"), "short": str(root / "short" / "control_s2_000.npz"),
            "space": str(root / "space.json"), "tmp": str(root), "file": str(root / "afile")}


@pytest.fixture(scope="module")
def local_ray() -> Iterator[None]:
    """A small local Ray cluster for this module (2 CPUs, no dashboard, short socket paths)."""
    temp = tempfile.mkdtemp(prefix="rsw", dir="/tmp")
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False, _temp_dir=temp)
    try:
        yield
    finally:
        ray.shutdown()
        shutil.rmtree(temp, ignore_errors=True)


def _argv(work: dict[str, str], out: str, *extra: str) -> list[str]:
    return ["sweep", "--model", KIND, "--data", work["t0"], work["t1"], "--validation", work["val"],
            "--out", out, "--horizon", str(HORIZON), "--quiet", *extra]


@pytest.fixture(scope="module")
def swept(work: dict[str, str], local_ray: None) -> dict[str, Any]:
    """The test sweep, run once through the CLI."""
    out = str(Path(work["tmp"]) / "run")
    status = main(_argv(work, out, "--trials", str(TRIALS), "--space", work["space"], "--seed", "3"))
    return {"status": status, "out": Path(out)}


def test_sweep_writes_table_default_first_and_records_failures(swept: dict[str, Any]) -> None:
    assert swept["status"] == 0
    out = swept["out"]
    doc = json.loads((out / "trials.json").read_text())
    trials = doc["trials"]
    assert [t["trial"] for t in trials] == list(range(TRIALS))
    default = sweep.default_config(KIND, SPACE)
    # trial 0 is the default: remus train's 3 output lags and 200 inducing points, the space's constants
    assert trials[0]["config"] == default and trials[0]["is_default"]
    assert default["output_lags"] == registry.make(KIND).narx.output_lags
    assert default["num_inducing"] == registry.make(KIND).config.num_inducing
    assert default["target"] == "delta" and default["max_iter"] == 3
    drawn = [t["config"]["output_lags"] for t in trials[1:]]
    assert set(drawn) == {1, 150}, drawn  # this seed draws both: a failing and a scoring trial
    for t in trials:
        if t["config"]["output_lags"] == 150:
            assert t["status"] == "failed" and t["score"] is None
            assert "ValueError" in t["error"] and "150" in t["error"], t["error"]
            assert "Traceback" in t["traceback"]
        else:
            assert t["status"] == "ok" and t["error"] is None
            assert math.isfinite(t["score"]) and 0 < t["score"] < 10
            assert t["runs"] > 0 and t["train_seconds"] > 0
            assert set(t["per_output"]) == {"u", "v", "w", "p", "q", "r"}
            assert t["config"]["num_inducing"] in (8, 16, 200)
    with (out / "trials.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [int(r["trial"]) for r in rows] == list(range(TRIALS))
    assert [r["status"] for r in rows] == [t["status"] for t in trials]
    assert rows[0]["is_default"] == "True" and rows[0]["output_lags"] == "3"
    assert all(r["error"] for r, t in zip(rows, trials) if t["status"] == "failed")
    summary = json.loads((out / "summary.json").read_text())
    scored = [t for t in trials if t["score"] is not None]
    best = min(scored, key=lambda t: t["score"])
    assert summary["best"]["trial"] == best["trial"] and summary["default"]["trial"] == 0
    assert summary["failed"] == sum(t["status"] == "failed" for t in trials) >= 1
    assert summary["best_beats_default"] == (best["score"] < trials[0]["score"])
    assert summary["improvement"] == pytest.approx(trials[0]["score"] - best["score"])
    assert summary["trials"] == TRIALS and summary["horizon_steps"] == HORIZON


def test_best_model_loads_and_predicts(swept: dict[str, Any], work: dict[str, str]) -> None:
    from remus_env.dataset import load_dataset

    out = swept["out"]
    summary = json.loads((out / "summary.json").read_text())
    model = registry.load(out / "best")
    assert model.kind == KIND
    assert model.narx.output_lags == summary["best"]["config"]["output_lags"]
    assert model.config.num_inducing == summary["best"]["config"]["num_inducing"]
    train = [load_dataset(work["t0"]), load_dataset(work["t1"])]
    again = sweep.horizon_score(model, [load_dataset(work["val"])], Scaler.fit(train), HORIZON)
    assert again["score"] == pytest.approx(summary["best"]["score"], rel=1e-9)
    assert summary["best_rescored"] == pytest.approx(summary["best"]["score"], rel=1e-9)
    ev = Path(work["tmp"]) / "evaluate"
    assert main(["evaluate", "--model", str(out / "best"), "--data", work["val"], "--out", str(ev)]) == 0
    assert math.isfinite(json.loads((ev / "metrics.json").read_text())["metrics"]["rmse"])


def test_rerun_into_the_same_folder_is_refused(swept: dict[str, Any], work: dict[str, str],
                                               capsys: pytest.CaptureFixture[str]) -> None:
    before = (swept["out"] / "trials.csv").read_bytes()
    capsys.readouterr()
    assert main(_argv(work, str(swept["out"]), "--trials", "2", "--space", work["space"])) == 2
    line = _one_line(capsys.readouterr().err)
    assert "already holds a sweep" in line
    assert (swept["out"] / "trials.csv").read_bytes() == before


def _one_line(err: str) -> str:
    assert "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("remus sweep: "), lines[0]
    return lines[0]


# (extra argv, a word the message must contain); each fails before Ray starts
ERRORS = [
    (["--trials", "0"], "--trials"),
    (["--trials", "x"], "--trials"),
    (["--cpus-per-trial", "0"], "--cpus-per-trial"),
    (["--seed", "-1"], "--seed"),
    (["--horizon", "0"], "--horizon"),
    (["--space", "{tmp}/nosuch.toml"], "no such file"),
    (["--space", "{tmp}/unknown_key.json"], "dropout"),
    (["--space", "{tmp}/notjson.json"], "notjson.json"),
    (["--space", "{tmp}/badtarget.json"], "sideways"),
    (["--space", "{tmp}/zerolag.toml"], "output_lags = 0"),
    (["--space", "{tmp}/emptylist.json"], "empty list"),
    (["--space", "{tmp}/baddist.toml"], "exactly one of the keys"),
    (["--space", "{tmp}/badbounds.json"], "low < high"),
    (["--space", "{tmp}/list.json"], "must hold a table"),
    (["--space", "{tmp}/space.yaml"], ".toml or .json"),
    (["--space", "{tmp}/nan.json"], "non-finite"),
    (["--kind", "rnn1"], "--kind is not an option; use --model"),  # the one flag vocabulary
]


@pytest.mark.parametrize("extra,word", ERRORS, ids=[" ".join(e).replace("{tmp}/", "") for e, _ in ERRORS])
def test_user_errors_are_one_line(extra: list[str], word: str, work: dict[str, str],
                                  capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(ray, "init", _no_ray)
    argv = _argv(work, str(Path(work["tmp"]) / "e"), *(x.format(**work) for x in extra))
    capsys.readouterr()
    assert main(argv) == 2
    line = _one_line(capsys.readouterr().err)
    assert word in line, line


def _no_ray(*args: Any, **kwargs: Any) -> None:
    raise AssertionError("Ray was started before the options were checked")


@pytest.mark.parametrize("which,word", [("data", "nosuch"), ("validation", "nosuch"), ("short", "fewer than"),
                                        ("kind", "unknown model kind"), ("out", "not a folder"),
                                        ("twice", "twice")])
def test_data_and_out_errors_are_one_line(which: str, word: str, work: dict[str, str],
                                          capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(ray, "init", _no_ray)
    argv = _argv(work, str(Path(work["tmp"]) / "e"))
    missing = str(Path(work["tmp"]) / "nosuch.npz")
    if which == "data":
        argv[argv.index(work["t0"])] = missing
    elif which == "validation":
        argv[argv.index(work["val"])] = missing
    elif which == "short":
        argv[argv.index(work["val"])] = work["short"]
    elif which == "kind":
        argv[argv.index(KIND)] = "svm"
    elif which == "out":
        argv[argv.index("--out") + 1] = work["file"]
    else:
        argv[argv.index(work["val"])] = work["t0"]
    capsys.readouterr()
    assert main(argv) == 2
    assert word in _one_line(capsys.readouterr().err)


# ----------------------------------------------------------------------------- without Ray
def test_space_file_overrides_the_default_key_by_key(tmp_path: Path) -> None:
    path = tmp_path / "s.toml"
    path.write_text('[space]\nnum_inducing = {randint = [16, 65]}\ntarget = "delta"\nmax_iter = 5\n')
    space = sweep.load_space(path, KIND)
    assert space["num_inducing"] == {"randint": [16, 65]} and space["target"] == "delta" and space["max_iter"] == 5
    for key in ("output_lags", "input_lags", "attitude", "seed"):
        assert space[key] == sweep.SPACES[KIND][key]
    trial0 = sweep.default_config(KIND, space)
    assert trial0["target"] == "delta" and trial0["max_iter"] == 5  # constants fix every trial
    assert trial0["num_inducing"] == registry.make(KIND).config.num_inducing  # searched: remus train's default


def test_build_model_sets_network_sizes_and_default_is_remus_train() -> None:
    model = sweep.build_model("rnn1", {"hidden": 7, "layers": 3, "output_lags": 2, "target": "delta", "seed": 4})
    assert model.config.hidden == (7, 7, 7) and model.narx.output_lags == 2 and model.narx.target == "delta"
    assert model.config.seed == 4
    default = sweep.default_config("rnn1")
    assert (default["hidden"], default["layers"]) == (RNN1Config().hidden[0], len(RNN1Config().hidden))
    assert default["epochs"] == sweep.budget("rnn1")["epochs"] and default["output_lags"] == 3
    gru = sweep.build_model("gru", {"hidden": 9})
    assert gru.config.hidden == 9
    with pytest.raises(ValueError, match="dropout"):
        sweep.build_model("gru", {"dropout": 0.1})
    for kind in registry.KINDS:  # every kind has a default space that its own checks accept
        assert sweep.check_space(kind, sweep.SPACES[kind]) == sweep.SPACES[kind]
        sweep.build_model(kind, sweep.default_config(kind))


def test_trials_are_ordered_by_their_tune_index_even_with_an_all_digit_id() -> None:
    assert sweep._trial_index("18644_00002", "") == 2  # the 5-hex-digit experiment id may be all digits
    assert sweep._trial_index("", "tune_trial_18644_00013_13_attitude=sin_2026-12-18_18-08-58") == 13
    assert sweep._trial_index("e5d7d_00000", "") == 0
