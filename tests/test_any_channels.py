"""The learners on a system that is not the REMUS: a nonlinear two-tank (2 outputs, 1 input).

Two cascaded tanks with free outflow (Torricelli), a pump filling the upper one::

    A h1' = k u - a sqrt(2 g h1),    A h2' = a sqrt(2 g h1) - a sqrt(2 g h2)

simulated here with RK4 at a 1 s sample time under a multilevel random-step pump signal, and
built in memory as a :class:`remus_env.dataset.Dataset` with the channel metadata of an
imported log (outputs ``h1``, ``h2``; input ``pump``). Every kind of the registry but the
grey-box (REMUS physics) is trained on it with tiny budgets, free-run on a held-out record and
scored; the MOGP and RNN1 must beat the trivial predictors (the training mean, holding the last
known value) clearly. Also: model files of other channels, old REMUS model files, the errors
of a model meeting other channels and of the REMUS-only parts, records with gaps, and the
command line end to end.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from remus_env.dataset import Dataset  # noqa: E402
from surrogates import registry  # noqa: E402
from surrogates.horizon import calibrate, predict_ahead  # noqa: E402
from surrogates.metrics import evaluate  # noqa: E402
from surrogates.narx import (  # noqa: E402
    VELOCITY_NAMES,
    NARXConfig,
    Scaler,
    check_dataset,
    record_segments,
    regressors,
    training_data,
)
from surrogates.simulate import simulate  # noqa: E402

pytestmark = pytest.mark.usefixtures("one_torch_thread")

DT = 1.0
NARX = NARXConfig(2, 2)
#: tiny budgets per kind (seconds of training each)
BUDGETS = {
    "mogp": {"restarts": 1, "max_iter": 20, "max_iter_independent": 30},
    "independent_gp": {"restarts": 1, "max_iter": 20, "max_iter_independent": 30},
    "mogp_pitc": {"restarts": 1, "max_iter": 15, "max_iter_independent": 15, "num_inducing": 25},
    "mogp_fitc": {"restarts": 1, "max_iter": 15, "num_inducing": 25},
    "rnn1": {"restarts": 1, "epochs": 40},
    "rnn2": {"restarts": 1, "epochs": 15},
    "gru": {"restarts": 1, "epochs": 15},
}


def tank_meta(name: str) -> dict:
    return {"name": name, "sample_time": DT, "source": "other",
            "channels": {"states": {"names": ["h1", "h2"], "units": ["m", "m"], "roles": ["output", "output"]},
                         "commands": {"names": ["pump"], "units": ["1"], "roles": ["input"]}}}


def two_tank(n: int, seed: int, name: str) -> Dataset:
    """``n`` samples of the two-tank under random pump levels held 4..15 samples."""
    rng = np.random.default_rng(seed)
    A, a, k, g = 1.0, 0.05, 0.3, 9.81
    u = np.empty(n)
    i = 0
    while i < n:
        hold = int(rng.integers(4, 16))
        u[i:i + hold] = rng.uniform(0.1, 0.9)
        i += hold

    def f(h: np.ndarray, p: float) -> np.ndarray:
        q1, q2 = a * np.sqrt(2 * g * max(h[0], 0.0)), a * np.sqrt(2 * g * max(h[1], 0.0))
        return np.array([(k * p - q1) / A, (q1 - q2) / A])

    h = np.array([0.4, 0.4])
    states = np.empty((n, 2))
    sub = 10
    for j in range(n):
        states[j] = h
        for _ in range(sub):  # RK4, the pump held over the sample
            s = DT / sub
            k1 = f(h, u[j])
            k2 = f(h + 0.5 * s * k1, u[j])
            k3 = f(h + 0.5 * s * k2, u[j])
            k4 = f(h + s * k3, u[j])
            h = h + s / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return Dataset(np.arange(n) * DT, u[:, None].copy(), states, tank_meta(name))


@pytest.fixture(scope="module")
def tanks() -> dict[str, Dataset]:
    return {"train": two_tank(220, 0, "tank_train"), "test": two_tank(120, 1, "tank_test")}


@pytest.fixture(scope="module")
def models(tanks) -> dict:
    out = {}
    for name, budget in BUDGETS.items():
        model = registry.make(name, NARX, seed=0, settings=budget)
        out[name] = model.fit([tanks["train"]])
    return out


def trivial_rmse(train: Dataset, test: Dataset, L: int) -> tuple[np.ndarray, np.ndarray]:
    """Physical RMSE per output of the training mean and of holding the last known value."""
    truth = test.outputs[L:]
    mean = np.sqrt(((truth - train.outputs.mean(0)) ** 2).mean(0))
    hold = np.sqrt(((truth - test.outputs[L - 1]) ** 2).mean(0))
    return mean, hold


# ----------------------------------------------------------------------------- NARX data
def test_narx_regressors_and_scaler_are_sized_from_the_data(tanks) -> None:
    ds = tanks["train"]
    narx = NARX.sized_for([ds])
    assert (narx.n_outputs, narx.n_inputs, narx.n_regressors) == (2, 1, 2 * 2 + 1 * 2)
    np.testing.assert_array_equal(NARXConfig(2, 2, layout="own").sized_for([ds]).columns(), [[0, 2, 4, 5], [1, 3, 4, 5]])
    X, Y, scaler = training_data([ds], narx)
    assert scaler.outputs == ("h1", "h2") and scaler.inputs == ("pump",)
    assert scaler.output_units == ("m", "m") and scaler.input_units == ("1",)
    assert X.shape == (len(ds) - 2, 6) and Y.shape == (len(ds) - 2, 2)
    v, c = scaler.scale_outputs(ds.outputs), scaler.scale_inputs(ds.inputs)
    assert v.min() == pytest.approx(-1.0) and v.max() == pytest.approx(1.0)
    np.testing.assert_allclose(X[0], [*v[1], *v[0], c[1, 0], c[0, 0]])  # row 0 predicts sample 2
    np.testing.assert_allclose(Y[0], v[2])
    np.testing.assert_allclose(scaler.unscale_outputs(v), ds.outputs)
    back = Scaler.from_dict(json.loads(json.dumps(scaler.to_dict())))
    assert back == scaler
    with pytest.raises(ValueError, match="expected 6 outputs and 3 inputs"):  # an unsized configuration
        regressors(ds, NARX, scaler)
    with pytest.raises(ValueError, match="REMUS roll and pitch"):
        check_dataset(ds, NARXConfig(2, 2, attitude="sin").sized_for([ds]))


def test_records_of_different_channels_are_refused_naming_both(tanks) -> None:
    other = two_tank(60, 3, "other_tank")
    other.meta["channels"]["states"]["names"] = ["level1", "level2"]
    with pytest.raises(ValueError, match=r"tank_train.*\['h1', 'h2'\].*other_tank.*\['level1', 'level2'\]"):
        registry.make("mogp", NARX).fit([tanks["train"], other])


def test_segments_are_split_so_that_no_window_crosses_a_gap(tanks) -> None:
    ds = two_tank(100, 4, "gappy")
    ds.t[60:] += 50.0  # a 50 s gap after sample 59
    ds.meta["segments"] = [[0, 60], [60, 100]]
    pieces = record_segments(ds)
    assert [len(p) for p in pieces] == [60, 40] and [p.name for p in pieces] == ["gappy.seg0", "gappy.seg1"]
    narx = NARX.sized_for([ds])
    scaler = Scaler.fit([ds])
    X, Y = regressors(ds, narx, scaler)
    X0, Y0 = regressors(pieces[0], narx, scaler)
    X1, Y1 = regressors(pieces[1], narx, scaler)
    assert len(X) == (60 - 2) + (40 - 2)  # the two windows that would cross the gap are gone
    np.testing.assert_array_equal(X, np.concatenate([X0, X1]))
    np.testing.assert_array_equal(Y, np.concatenate([Y0, Y1]))
    rnn = registry.make("rnn1", NARX, settings={"epochs": 2}).fit([ds])  # the networks train on the pieces too
    assert rnn.trained and rnn.trained_on == ["gappy"]
    run = simulate(rnn, ds)  # a free run restarts at every segment from its own true window
    np.testing.assert_array_equal(run.mean[60:62], run.truth[60:62])
    np.testing.assert_allclose(run.mean[60:], simulate(rnn, pieces[1]).mean)
    assert run.evaluated is not None and run.evaluated.sum() == (60 - 2) + (40 - 2)
    assert not run.evaluated[60:62].any() and run.info["segments"] == [[0, 60], [60, 100]]
    assert evaluate(run)["range"]["evaluated"] == 96
    short = two_tank(20, 5, "short_pieces")
    short.meta["segments"] = [[0, 3], [3, 6], [6, 9], [9, 12], [12, 15], [15, 18], [18, 20]]
    with pytest.raises(ValueError, match=r"short_pieces.*longest segment has 3\) are too few"):
        check_dataset(short, narx)


# ----------------------------------------------------------------------------- every kind
@pytest.mark.parametrize("kind", list(BUDGETS))
def test_every_kind_trains_and_free_runs_on_two_outputs(kind, models, tanks) -> None:
    model = models[kind]
    assert (model.narx.n_outputs, model.narx.n_inputs) == (2, 1)
    test = tanks["test"]
    run = simulate(model, test)
    L = model.narx.max_lag
    assert run.mean.shape == (len(test), 2) and run.cov.shape == (len(test), 2, 2) and run.pose is None
    assert not run.diverged
    assert np.isfinite(run.mean_phys[L:]).all()
    result = evaluate(run)
    assert set(result["per_output"]) == {"h1", "h2"} and set(result["physical"]["per_output"]) == {"h1", "h2"}
    assert all(np.isfinite(v) for v in result["metrics"].values())
    rmse = np.array([result["physical"]["per_output"][n]["rmse"] for n in ("h1", "h2")])
    mean, hold = trivial_rmse(tanks["train"], test, L)
    if kind in ("mogp", "rnn1", "independent_gp"):  # clearly better than either trivial predictor
        assert (rmse < 0.5 * np.minimum(mean, hold)).all(), (rmse, mean, hold)
    else:  # tiny budgets: at least not worse than the trivial predictors
        assert (rmse < np.maximum(mean, hold)).all(), (rmse, mean, hold)


def test_gp_propagations_and_horizon_on_two_outputs(models, tanks) -> None:
    model, test = models["mogp"], tanks["test"]
    naive = simulate(model, test, "naive")
    for propagation in ("mc", "taylor"):
        run = simulate(model, test, propagation, particles=20)
        assert run.cov.shape == (len(test), 2, 2) and np.isfinite(run.cov[2:]).all()
        assert (run.var[2:] > 0).all()
        np.testing.assert_allclose(run.mean[2:], naive.mean[2:], atol=0.15)  # same model, other propagation
    hp = predict_ahead(model, test, 5)
    assert hp.mean.shape == (len(test) - 2 - 5 + 1, 5, 2) and np.isnan(hp.pose).all()
    cal = calibrate(model, [test], horizon=5)
    assert cal.table.shape == (5, 2) and cal.outputs == ("h1", "h2")


def test_horizon_runs_never_cross_a_gap(models) -> None:
    model = models["mogp"]
    ds = two_tank(100, 4, "gappy")
    ds.t[60:] += 50.0  # a 50 s gap after sample 59
    ds.meta["segments"] = [[0, 60], [60, 100]]
    hp = predict_ahead(model, ds, 5)
    parts = [predict_ahead(model, piece, 5) for piece in ds.segments()]
    assert hp.mean.shape[0] == (60 - 2 - 5 + 1) + (40 - 2 - 5 + 1)  # 54 + 34 runs, none across the gap
    np.testing.assert_array_equal(hp.starts, np.concatenate([parts[0].starts, parts[1].starts + 60]))
    np.testing.assert_allclose(hp.mean, np.concatenate([p.mean for p in parts]), atol=1e-9)
    np.testing.assert_allclose(hp.truth, np.concatenate([p.truth for p in parts]), atol=0)
    with pytest.raises(ValueError, match=r"start 57 of record 'gappy'.*crosses a gap"):
        predict_ahead(model, ds, 5, starts=np.array([10, 57]))
    with pytest.raises(ValueError, match=r"longest segment has 60\) are too few"):
        predict_ahead(model, ds, 59)


def test_plots_have_one_panel_per_output(models, tanks, tmp_path: Path) -> None:
    from surrogates.plots import plot_freerun, plot_one_step

    run = simulate(models["mogp"], tanks["test"])
    path = plot_freerun(run, tmp_path / "freerun.png", "two-tank")
    one = plot_one_step(models["mogp"], tanks["test"], tmp_path / "one.png", "two-tank")
    assert path.stat().st_size > 1000 and one.stat().st_size > 1000


# ----------------------------------------------------------------------------- model files
@pytest.mark.parametrize("kind", list(BUDGETS))
def test_model_files_record_the_channels_and_round_trip(kind, models, tanks, tmp_path: Path) -> None:
    model = models[kind]
    model.save(tmp_path / kind)
    meta = json.loads((tmp_path / kind / "model.json").read_text())
    assert (meta["n_outputs"], meta["n_inputs"]) == (2, 1)
    assert meta["outputs"] == ["h1", "h2"] and meta["inputs"] == ["pump"] and meta["units"] == ["m", "m"]
    assert meta["config"]["narx"]["n_outputs"] == 2 and meta["config"]["narx"]["n_inputs"] == 1
    back = registry.load(tmp_path / kind)
    assert back.scaler == model.scaler and back.narx == model.narx
    a, b = simulate(model, tanks["test"]), simulate(back, tanks["test"])
    np.testing.assert_allclose(b.mean, a.mean, rtol=1e-5, atol=1e-6)


def remus_record(n: int = 80) -> Dataset:
    rng = np.random.default_rng(7)
    states = np.zeros((n, 12))
    states[:, :6] = np.cumsum(rng.normal(0, 0.01, (n, 6)), axis=0) + [1.5, 0, 0, 0, 0, 0]
    commands = np.stack([1500 + 100 * np.sin(np.arange(n) / 5), 0.05 * np.sin(np.arange(n) / 7),
                         0.02 * np.cos(np.arange(n) / 3)], axis=1)
    return Dataset(np.arange(n) * 1.5, commands, states, {"name": "remus_like", "sample_time": 1.5})


def test_a_model_meeting_other_channels_names_both(models, tanks, tmp_path: Path) -> None:
    models["mogp"].save(tmp_path / "tank")
    tank_model = registry.load(tmp_path / "tank")
    with pytest.raises(ValueError, match=r"trained on 2 outputs \['h1', 'h2'\].*remus_like.*6 outputs \['u', 'v'"):
        simulate(tank_model, remus_record())
    renamed = two_tank(50, 9, "renamed")
    renamed.meta["channels"]["commands"]["names"] = ["valve"]
    with pytest.raises(ValueError, match=r"inputs \['pump'\].*renamed.*inputs \['valve'\]"):
        simulate(models["rnn1"], renamed)
    with pytest.raises(ValueError, match=r"inputs \['pump'\].*renamed.*inputs \['valve'\]"):
        predict_ahead(models["gru"], renamed, 3)


def test_the_remus_only_parts_refuse_a_model_of_other_channels(models, tanks, tmp_path: Path) -> None:
    from surrogates.rollout import rollout
    from surrogates.surrogate_env import SurrogateEnv

    models["mogp"].save(tmp_path / "tank")
    for build in (lambda: SurrogateEnv(model=str(tmp_path / "tank")),
                  lambda: rollout(models["rnn1"], np.zeros(12), np.zeros((1, 3, 3)))):
        with pytest.raises(ValueError, match=r"needs the REMUS channels: outputs \['u', 'v', 'w', 'p', 'q', 'r'\].*"
                                             r"this model has outputs \['h1', 'h2'\] and inputs \['pump'\]"):
            build()
    with pytest.raises(ValueError, match=r"grey-box model needs the REMUS channels.*record 'tank_train' has outputs"):
        registry.make("greybox", NARX).fit([tanks["train"]])


def test_old_model_files_without_channels_load_as_remus(tmp_path: Path) -> None:
    model = registry.make("rnn1", NARXConfig(1, 1), settings={"epochs": 2}).fit([remus_record()])
    model.save(tmp_path / "old")
    path = tmp_path / "old" / "model.json"
    meta = json.loads(path.read_text())
    assert meta["n_outputs"] == 6 and meta["outputs"] == list(VELOCITY_NAMES)
    for key in ("n_outputs", "n_inputs", "input_units"):  # what a file of before the channel counts lacks
        del meta[key]
    del meta["config"]["narx"]["n_outputs"], meta["config"]["narx"]["n_inputs"]
    del meta["scaler"]["n_outputs"], meta["scaler"]["units"]
    path.write_text(json.dumps(meta))
    old = registry.load(tmp_path / "old")
    assert (old.narx.n_outputs, old.narx.n_inputs) == (6, 3) and old.scaler.outputs == VELOCITY_NAMES
    np.testing.assert_allclose(simulate(old, remus_record()).mean, simulate(model, remus_record()).mean)
    meta["scaler"]["lo"] = meta["scaler"]["lo"][:5]
    path.write_text(json.dumps(meta))
    with pytest.raises(registry.ModelFileError, match="9 numbers"):
        registry.load(tmp_path / "old")


def test_a_model_file_whose_counts_disagree_is_refused(models, tmp_path: Path) -> None:
    models["rnn1"].save(tmp_path / "m")
    path = tmp_path / "m" / "model.json"
    meta = json.loads(path.read_text())
    meta["config"]["narx"]["n_outputs"] = 3
    path.write_text(json.dumps(meta))
    with pytest.raises(registry.ModelFileError, match="3 outputs and 1 inputs.*scaler has 2 outputs"):
        registry.load(tmp_path / "m")


# ----------------------------------------------------------------------------- command line
def test_train_and_evaluate_on_the_command_line(tanks, tmp_path: Path) -> None:
    from remus_app.cli import main
    from remus_env import __version__

    for key in ("train", "test"):
        ds = tanks[key]
        record = Dataset(ds.t, ds.inputs, ds.states, {**ds.meta, "package_version": __version__})
        try:
            record.save(tmp_path / "data")
        except Exception as e:  # a dataset of other channels than the REMUS's: schema 2
            pytest.fail(f"saving a 2-output dataset is not possible yet ({type(e).__name__}: {e})")
    data = tmp_path / "data"
    for kind, budget in (("mogp", ["--restarts", "1", "--max-iter", "15"]), ("rnn1", ["--epochs", "30"])):
        out = tmp_path / kind
        assert main(["train", "--model", kind, "--data", str(data / "tank_train.npz"), "--out", str(out),
                     "--lags", "2", "--split", "1.0", "--quiet", *budget]) == 0
        ev = tmp_path / f"{kind}_eval"
        assert main(["evaluate", "--model", str(out), "--data", str(data / "tank_test.npz"), "--out", str(ev),
                     "--split", "all"]) == 0
        doc = json.loads((ev / "metrics.json").read_text())
        assert set(doc["per_output"]) == {"h1", "h2"}
        rmse = np.array([doc["physical"]["per_output"][n]["rmse"] for n in ("h1", "h2")])
        mean, hold = trivial_rmse(tanks["train"], tanks["test"], 2)
        assert (rmse < 0.5 * np.minimum(mean, hold)).all(), (kind, rmse, mean, hold)
        if kind == "mogp":
            assert set(doc["press_loo"]["per_output"]) == {"h1", "h2"}
