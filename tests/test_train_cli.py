"""``remus train`` for the planning-grade surrogates: whole control records (``--split 1``), the
grey-box model's options, the separate lags, the attitude and the horizon calibration.

Real runs on tiny data: two 100 s control episodes at 0.5 s (200 samples each), a 60 s paper
record at 1.5 s (the other sample time), the GPs with a few L-BFGS-B iterations; each run takes
a second or two. Every saved model is loaded with :func:`surrogates.registry.load` and steps
``Remus100Surrogate-v0``. The user errors are one line on stderr and exit status 2, before
``--out`` is made.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch")

import gymnasium as gym  # noqa: E402

import surrogates  # noqa: E402,F401  (registers Remus100Surrogate-v0)
from remus_app.cli import main  # noqa: E402
from remus_env.control_data import collect_control  # noqa: E402
from remus_env.dataset import Dataset, DatasetError, load_dataset  # noqa: E402
from remus_env.params import resolve_params  # noqa: E402
from remus_env.state import PHI, THETA  # noqa: E402
from surrogates import registry  # noqa: E402
from surrogates.greybox import perturbed_params  # noqa: E402
from surrogates.narx import NARXConfig, check_dataset  # noqa: E402

pytestmark = pytest.mark.usefixtures("one_torch_thread")

ENV_ID = "Remus100Surrogate-v0"
#: tiny budgets of the GP kinds
GP_BUDGET = ["--max-iter", "3", "--max-iter-independent", "3", "--restarts", "1", "--quiet"]
GREYBOX = ["--model", "greybox", *GP_BUDGET]


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    """Two control episodes (0.5 s), a paper record at 1.5 s and --nominal JSON files."""
    root = tmp_path_factory.mktemp("train_cli")
    control = root / "control"
    for ds in collect_control(2, record_seconds=100, seed=0):
        ds.save(control)
    assert main(["collect", "--experiment", "4", "--record-seconds", "60", "--sample-time", "1.5",
                 "--out", str(root / "paper"), "--quiet", "--no-plots"]) == 0
    (root / "nominal.json").write_text(json.dumps({"set": "prestero_appendixB", "Xuu": -2.0}))
    (root / "list.json").write_text("[1, 2]")
    (root / "badvalue.json").write_text('{"Xuu": "abc"}')
    (root / "badname.json").write_text('{"nosuch_coefficient": 1.0}')
    (root / "notjson.json").write_text("{not json")
    (root / "nan.json").write_text('{"Xuu": NaN}')
    return {"c0": str(control / "control_s0_000.npz"), "c1": str(control / "control_s0_001.npz"),
            "c0json": str(control / "control_s0_000.json"),
            "paper": str(root / "paper" / "exp4_chirp_ramp_all.npz"), "tmp": str(root)}


def _train(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    capsys.readouterr()
    assert main(["train", *argv]) == 0
    return capsys.readouterr().out


def _drive(model_dir: Path, steps: int = 4) -> None:
    """The saved model loads and steps the surrogate env."""
    env = gym.make(ENV_ID, model=str(model_dir))
    obs, _ = env.reset(seed=0)
    assert np.isfinite(obs).all()
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert np.isfinite(obs).all() and np.isfinite(reward)
    env.close()


def test_greybox_on_whole_control_records_with_calibration(work: dict[str, str], tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "greybox"
    text = _train(["--data", work["c0"], work["c1"], "--split", "1", "--out", str(out), *GREYBOX,
                   "--inference", "exact", "--nominal", str(Path(work["tmp"]) / "nominal.json"), "--calibrate", "4"],
                  capsys)
    # 2 records of 200 samples: the last 20 % of each held out, the first 160 of each fitted
    assert "greybox trained on 320 samples of 2 record(s)" in text, text
    assert "raw 2-sigma coverage u " in text and "calibrated std factor at step 4" in text, text
    model = registry.load(out)
    assert model.kind == "greybox" and model.sample_time == 0.5
    assert model.narx == NARXConfig(1, 1, attitude="sin")  # greybox: one lag of each, the attitude forced
    assert model.config.inference == "exact" and model.config.coupled is False
    assert model.config.nominal == {"set": "prestero_appendixB", "Xuu": -2.0}
    assert resolve_params(model.config.nominal).Xuu == -2.0
    cal = model.calibration["naive"]
    assert cal.table.shape == (4, 6) and len(cal.coverage_raw) == 6
    assert sorted(cal.records) == ["control_s0_000", "control_s0_001"]
    _drive(out)


def test_greybox_perturbed_nominal_coupled(work: dict[str, str], tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "greybox"
    text = _train(["--data", work["c0"], work["c1"], "--split", "1", "--out", str(out), *GREYBOX,
                   "--inference", "fitc", "--inducing", "16", "--coupled", "--nominal", "perturbed:0.3:1",
                   "--output-lags", "2", "--no-identify"], capsys)
    assert "400 samples of 2 record(s)" in text, text
    model = registry.load(out)
    assert model.config.coupled is True and model.config.inference == "fitc" and model.config.num_inducing == 16
    assert model.narx == NARXConfig(2, 1, attitude="sin")
    assert model.config.nominal == perturbed_params(0.3, 1) and model.config.identify is False
    assert model.params == resolve_params(perturbed_params(0.3, 1))  # not identified: the coefficients as given
    assert model.calibration == {}
    _drive(out)


def test_gp_separate_lags_attitude_and_calibration(work: dict[str, str], tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "gp"
    text = _train(["--model", "independent_gp", "--data", work["c0"], work["c1"], "--split", "1",
                   "--out", str(out), "--output-lags", "2", "--input-lags", "1", "--attitude", "sin",
                   "--target", "delta", "--calibrate", "4", "--calibration-fraction", "0.3", *GP_BUDGET], capsys)
    assert "280 samples of 2 record(s)" in text, text  # 200 - 60 held out of each
    model = registry.load(out)
    assert model.narx == NARXConfig(2, 1, attitude="sin", target="delta")
    assert model.calibration["naive"].table.shape == (4, 6)
    _drive(out)


def test_network_default_split_and_lags(work: dict[str, str], tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "rnn1"
    text = _train(["--model", "rnn1", "--data", work["c0"], "--out", str(out), "--input-lags", "2",
                   "--epochs", "1", "--restarts", "1", "--quiet"], capsys)
    assert "rnn1 trained on 100 samples of 1 record(s)" in text, text  # the default --split 0.5
    model = registry.load(out)
    assert model.narx == NARXConfig(3, 2)  # --output-lags left at the default 3
    _drive(out)


def test_rnn1_with_attitude(work: dict[str, str], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "rnn1"
    _train(["--model", "rnn1", "--data", work["c0"], "--out", str(out), "--attitude", "sin", "--lags", "1",
            "--epochs", "1", "--restarts", "1", "--quiet"], capsys)
    assert registry.load(out).narx == NARXConfig(1, 1, attitude="sin")
    _drive(out)


# (argv after "train" with {placeholders} of the fixture, a word the message must contain)
ERRORS: list[tuple[str, str]] = [
    ("--model greybox --data {c0} {paper} --split 1", "different sample times"),
    ("--model greybox --data {c0} --nominal nosuch", "unknown parameter set"),
    ("--model greybox --data {c0} --nominal {tmp}/missing.json", "no such file"),
    ("--model greybox --data {c0} --nominal {tmp}/list.json", "JSON object"),
    ("--model greybox --data {c0} --nominal {tmp}/notjson.json", "not a JSON file"),
    ("--model greybox --data {c0} --nominal {tmp}/nan.json", "non-finite"),
    ("--model greybox --data {c0} --nominal {tmp}/badvalue.json", "not a number"),
    ("--model greybox --data {c0} --nominal {tmp}/badname.json", "nosuch_coefficient"),
    ("--model greybox --data {c0} --nominal perturbed:1.5:0", "relative"),
    ("--model greybox --data {c0} --nominal perturbed:x", "perturbed:REL:SEED"),
    ("--model greybox --data {c0} --attitude none", "--attitude none does not apply to greybox"),
    ("--model greybox --data {c0} --target delta", "--target delta does not apply to greybox"),
    ("--model greybox --data {c0} --inference magic", "invalid choice"),
    ("--model greybox --data {c0} --coupled --independent", "not allowed with"),
    ("--model greybox --data {c0} --epochs 3", "--epochs does not apply to greybox"),
    ("--model mogp --data {c0} --nominal prestero_appendixB", "--nominal does not apply to mogp"),
    ("--model mogp_fitc --data {c0} --inference exact", "--inference does not apply to mogp_fitc"),
    ("--model mogp --data {c0} --independent", "--independent does not apply to mogp"),
    ("--model rnn1 --data {c0} --coupled", "--coupled does not apply to rnn1"),
    ("--model mogp --data {c0} --no-identify", "--no-identify does not apply to mogp"),
    ("--model rnn1 --data {c0} --max-iter-independent 3", "--max-iter-independent does not apply to rnn1"),
    ("--model gru --data {c0} --attitude sin", "--attitude sin does not apply to gru"),
    ("--model rnn1 --data {c0} --calibrate 4", "has no predictive variance"),
    ("--model mogp --data {c0} --calibration-fraction 0.3", "--calibrate"),
    ("--model mogp --data {c0} --calibrate 0", "--calibrate"),
    ("--model mogp --data {c0} --calibrate 20000", "1..10000"),
    ("--model mogp --data {paper} --calibrate 4", "fewer than 40 for calibration"),  # a 40-sample record
    ("--model mogp --data {c0} --split 1 --calibrate 60", "no held-out record is long enough"),
    ("--model rnn1 --data {c0} --lags 2 --output-lags 1", "not both"),
    ("--model rnn1 --data {c0} --lags 2 --input-lags 1", "not both"),
    ("--model rnn1 --data {c0} --output-lags 0", "--output-lags"),
    ("--model rnn1 --data {c0} --split 1.01", "--split"),
    ("--model rnn1 --data {c0} --split 0", "--split"),
    ("--model rnn1 --data {c0} {c0json}", "twice"),
]


def _one_line_error(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    capsys.readouterr()
    assert main(argv) == 2
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err + captured.out
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("remus train: "), captured.err
    return lines[0]


@pytest.mark.parametrize("template,word", ERRORS, ids=[e[0][8:60] for e in ERRORS])
def test_user_error_is_one_line_exit_2(template: str, word: str, work: dict[str, str], tmp_path: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "model"
    argv = ["train", *template.format(**work).split(), "--out", str(out), "--quiet"]
    line = _one_line_error(argv, capsys)
    assert word in line, line
    assert not out.exists(), "--out was made before the options and data were checked"


def _without_attitude(ds: Dataset) -> Dataset:
    states = ds.states.copy()
    states[:, [PHI, THETA]] = np.nan
    return Dataset(ds.t.copy(), ds.commands.copy(), states, {**ds.meta, "name": "no_attitude"})


def test_attitude_on_a_record_without_attitude(work: dict[str, str], tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    """The dataset format refuses NaN states (no file can lack the attitude), so the record
    without roll and pitch is made in memory: the library refuses it with the attitude and
    accepts it without, and ``remus train`` (its loader patched to return that record) says so
    in one line."""
    plain = _without_attitude(load_dataset(work["c0"]))
    with pytest.raises(DatasetError, match="non-finite"):
        plain.save(tmp_path / "nan")
    check_dataset(plain, NARXConfig(1, 1))
    with pytest.raises(ValueError, match="phi/theta"):
        check_dataset(plain, NARXConfig(1, 1, attitude="sin"))

    import remus_env.dataset

    monkeypatch.setattr(remus_env.dataset, "load_dataset", lambda path: plain)
    out = tmp_path / "model"
    for argv in (["--model", "greybox", "--split", "1"], ["--model", "rnn1", "--attitude", "sin"]):
        line = _one_line_error(["train", *argv, "--data", work["c0"], "--out", str(out), "--quiet"], capsys)
        assert "no_attitude" in line and "phi/theta" in line, line
        assert not out.exists()


def test_help_documents_the_new_options(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["train", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for option in ("--attitude", "--output-lags", "--input-lags", "--nominal", "perturbed:REL:SEED", "--inference",
                   "--coupled", "--independent", "--calibrate", "--calibration-fraction", "1: the whole records"):
        assert option in text, option

