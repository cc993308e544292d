"""The one training entry point (:mod:`surrogates.training`), the kinds' own knowledge
(:class:`surrogates.registry.ModelKind`: regressors, settings, budgets, cost) and the grey-box's
named variants (:data:`surrogates.registry.PRESETS`, ``--nominal`` presets), on tiny data: two
60 s control episodes at 0.5 s, the GPs with a few L-BFGS-B iterations.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch")

from remus_app.cli import main  # noqa: E402
from remus_env.control_data import collect_control  # noqa: E402
from remus_env.params import resolve_params  # noqa: E402
from surrogates import registry, training  # noqa: E402
from surrogates.greybox import NOMINAL_PRESETS, nominal_from_spec, perturbed_params  # noqa: E402

pytestmark = pytest.mark.usefixtures("one_torch_thread")

TINY_GP = {"restarts": 1, "max_iter": 3, "max_iter_independent": 3, "num_inducing": 16}


@pytest.fixture(scope="module")
def records():
    return collect_control(2, record_seconds=60, seed=0)


def test_every_kind_knows_its_regressors_settings_budgets_and_cost() -> None:
    for kind in registry.KINDS.values():
        defaults = kind.defaults()
        assert set(defaults) == set(kind.settings), kind.name  # every setting has its default
        for name in ("quick", "full", "loop", "sweep"):
            assert set(kind.budget(name)) <= set(kind.settings), (kind.name, name)
        assert kind.narx().output_lags >= 1 and kind.narx("planning").output_lags == 1
        for field, (value, _) in kind.fixed.items():
            assert getattr(kind.narx("default", **{field: "none" if field == "attitude" else "delta"}), field) == value
        assert kind.cost.seconds_for(667.0, {}) > 8.0
    assert registry.get("greybox").narx().attitude == "sin" and registry.get("mogp").narx().output_lags == 3
    assert registry.get("rnn1").narx("planning").target == "delta"
    with pytest.raises(ValueError, match="unknown budget"):
        registry.get("mogp").budget("huge")
    assert registry.get("mogp").defaults()["hyperprior"] == "none"  # ML-II unless a prior is asked for
    assert training.build("mogp_fitc", settings={"hyperprior": "ell=0.5"}).config.hyperprior == "ell=0.5"
    with pytest.raises(ValueError, match="unknown settings"):
        training.build("greybox", settings={"hyperprior": "ell=0.5"})


def test_nominal_presets_are_the_benchmark_variants() -> None:
    assert nominal_from_spec("prestero_appendixB") == "prestero_appendixB"
    assert nominal_from_spec("perturbed:0.3:1") == perturbed_params(0.3, seed=1)
    assert nominal_from_spec("added_mass:0.3:1") == perturbed_params(0.3, seed=1, added_mass=True)
    structural = nominal_from_spec("structural:0.3:1")
    assert structural == {**perturbed_params(0.3, seed=1), "thruster_law": "prestero_constant"}
    assert resolve_params(structural).thruster_law == "prestero_constant"
    assert set(NOMINAL_PRESETS) == {"perturbed", "added_mass", "structural"}
    for bad, word in (("perturbed:x", "perturbed:REL:SEED"), ("added_mass:1.5:0", "relative"),
                      ("structural:0.3:-1", "SEED")):
        with pytest.raises(ValueError, match=word):
            nominal_from_spec(bad)
    # a preset of the registry trains the same model as the kind with its --nominal
    kind, settings = registry.resolve("greybox_added_mass")
    assert kind.name == "greybox" and settings == {"nominal": "added_mass:0.3:1"}
    a = training.build("greybox_added_mass", budget="quick")
    b = training.build("greybox", budget="quick", settings={"nominal": "added_mass:0.3:1"})
    assert a.config == b.config and a.params == resolve_params(perturbed_params(0.3, seed=1, added_mass=True))
    assert training.build("greybox_fixed").config.identify is False
    with pytest.raises(ValueError, match="presets: greybox_fixed"):
        registry.resolve("greybox_wrong")


def test_train_fits_calibrates_and_records_provenance(records, tmp_path: Path) -> None:
    model = training.train("greybox_structural", records, narx="planning", settings=TINY_GP,
                           calibrate=training.Calibrate(8, fraction=0.4), seed=3)
    record = model.provenance
    assert record["kind"] == "greybox" and record["preset"] == "greybox_structural" and record["seed"] == 3
    assert record["settings"]["nominal"] == "structural:0.3:1" and record["calibration_horizon"] == 8
    assert record["training_samples"] + record["calibration_samples"] == sum(len(d) for d in records)
    assert record["train_seconds"] > 0 and record["calibration_seconds"] > 0
    cal = model.calibration["naive"]
    assert cal.horizon == 8 and list(cal.records) == record["calibration_records"]
    loaded = registry.load(model.save(tmp_path / "m"))
    assert loaded.provenance == json.loads((tmp_path / "m" / "model.json").read_text())["provenance"]
    assert loaded.meta["kind"] == "greybox" and loaded.provenance["preset"] == "greybox_structural"
    assert loaded.params.thruster_law == "prestero_constant"
    np.testing.assert_array_equal(loaded.calibration["naive"].table, cal.table)


def test_train_refuses_before_any_work(records) -> None:
    with pytest.raises(ValueError, match="no held-out record is long enough"):
        training.prepare("mogp_fitc", records, settings=TINY_GP, calibrate=training.Calibrate(200, fraction=0.4))
    with pytest.raises(ValueError, match="no predictive variance"):
        training.prepare("rnn1", records, calibrate=4)
    assert training.prepare("rnn1", records, calibrate=training.Calibrate(4, if_variance=True)).calibrate is None
    with pytest.raises(ValueError, match="unknown settings"):
        training.prepare("rnn2", records, settings={"layers": 2})
    with pytest.raises(ValueError, match="no training data"):
        training.prepare("mogp", [])


def test_progress_counts_the_kinds_own_steps(records) -> None:
    seen: list[tuple[int, int, str]] = []
    model = training.train("rnn1", records, narx="planning", settings={"restarts": 1, "epochs": 2, "hidden": 4},
                           progress=lambda done, total, unit, loss: seen.append((done, total, unit)))
    assert seen and all(unit == "epoch" and 0 <= done <= total == model.training_steps()[0]
                        for done, total, unit in seen)
    assert model.config.hidden == (4, 4)


def test_remus_train_trains_the_structurally_wrong_greybox(records, tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    """``remus train --model greybox --nominal added_mass:0.3:1`` is the planning benchmark's
    ``greybox_added_mass``; ``--model greybox_added_mass`` the same by its preset name."""
    paths = []
    for d in records:
        d.save(tmp_path / "data")
        paths.append(str(tmp_path / "data" / f"{d.name}.npz"))
    budget = ["--max-iter", "3", "--max-iter-independent", "3", "--inducing", "16", "--quiet", "--split", "1"]
    for name, extra in (("by_nominal", ["--model", "greybox", "--nominal", "added_mass:0.3:1"]),
                        ("by_preset", ["--model", "greybox_added_mass"])):
        assert main(["train", *extra, "--data", *paths, "--out", str(tmp_path / name), *budget]) == 0
    a, b = (registry.load(tmp_path / n) for n in ("by_nominal", "by_preset"))
    want = resolve_params(perturbed_params(0.3, seed=1, added_mass=True)).to_dict()
    assert a.meta["nominal"]["given"] == b.meta["nominal"]["given"] == want
    assert b.provenance["preset"] == "greybox_added_mass" and "preset" not in a.provenance
    capsys.readouterr()
