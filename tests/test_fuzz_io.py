"""Property-based fuzzing of the import readers (CSV, MAT v5 and v7.3, ROS 2 bags), mappings,
rl-zoo hyperparameter YAML and sweep spaces.

Oracle, the same for every case: the outcome is either the target's *documented* error (a
:class:`remus_io.mapping.LogError` for the readers and mappings, a ``ValueError`` for the zoo
files and sweep spaces) or a valid result (series of float64 values as long as their stamps; a
mapping; a space). Anything else fails, and so does a case that runs past
:data:`fuzzing.CASE_SECONDS` or grows the address space by more than
:data:`fuzzing.MEMORY_HEADROOM` (:func:`fuzzing.bounded`). Each case starts from a valid file,
mutates its bytes (:func:`fuzzing.mutate_bytes`) or its parsed document, and reads it.

Budgets: :data:`EXAMPLES` cases per property in the default run, :data:`SLOW_FACTOR` times as
many under ``pytest -m slow``; seeds are fixed per property and the example database is off.
"""

from __future__ import annotations

import json
import zlib
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest
from helpers import DEADLINE_MS, byte_mutations, mutate_bytes, outcome
from hypothesis import HealthCheck, given, seed, settings
from hypothesis import strategies as st

from remus_env.dataset import Dataset
from remus_io.mapping import LogError, Mapping, load_mapping

#: cases per property in the default run
EXAMPLES = {"csv": 200, "mapping": 300, "mat5": 200, "mat73": 150, "bag": 150, "zoo": 300, "space": 200}
#: the ``-m slow`` run: this many times as many
SLOW_FACTOR = 20
PROFILES = [pytest.param(False, id="default"), pytest.param(True, id="slow", marks=pytest.mark.slow)]
ROOT = Path(__file__).resolve().parents[1]


def run(name: str, strategy: st.SearchStrategy[Any], check: Callable[[Any], None], slow: bool) -> None:
    """Run ``check`` on ``strategy``'s cases with the property's budget and fixed seed."""
    @seed(zlib.crc32(f"io:{name}:{slow}".encode()))
    @settings(max_examples=EXAMPLES[name] * (SLOW_FACTOR if slow else 1), deadline=DEADLINE_MS, database=None,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large], print_blob=True)
    @given(strategy)
    def prop(case: Any) -> None:
        check(case)

    prop()


def valid_series(series: Any) -> None:
    assert isinstance(series, dict)
    for s in series.values():
        assert s.values.dtype == np.float64 and s.t.shape == s.values.shape


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """Valid inputs of every reader: a dataset exported as CSV (+ mapping), MAT v5 and v7.3 and a bag."""
    from remus_io.export import export_csv, export_mat

    d = tmp_path_factory.mktemp("fuzz_io")
    rng = np.random.default_rng(0)
    n = 40
    ds = Dataset(np.arange(n) * 0.5, rng.normal(size=(n, 3)), rng.normal(size=(n, 12)),
                 {"name": "demo", "sample_time": 0.5, "mode": "open", "seed": 0, "package_version": "0-test",
                  "params": {"set": "test", "values": {"m": 30.48}}}, rng.normal(size=(n, 3)))
    out: dict[str, Any] = {"dir": d}
    out["csv_mapping"] = export_csv(ds, d / "g.csv")
    out["csv"] = (d / "g.csv").read_bytes()
    out["toml"] = (d / "g.toml").read_bytes()
    out["mat5_mapping"] = export_mat(ds, d / "g5.mat", version="5")
    out["mat5"] = (d / "g5.mat").read_bytes()
    try:
        import h5py  # noqa: F401

        out["mat73_mapping"] = export_mat(ds, d / "g73.mat", version="7.3")
        out["mat73"] = (d / "g73.mat").read_bytes()
    except ImportError:
        pass
    try:
        from remus_io.bag import mapping_keys, write_bag

        out["bag_keys"] = mapping_keys(write_bag(ds, d / "bag"))
        out["mcap"] = (d / "bag" / "bag.mcap").read_bytes()
    except ImportError:
        pass
    return out


def _keys(mapping: dict[str, Any]) -> list[str]:
    return [c["from"] for c in mapping["channels"].values()]


def test_the_unmutated_inputs_read(files: dict[str, Any]) -> None:
    """The starting points are valid: the mutations start from files every reader accepts."""
    from remus_control.zoo import load_zoo_hyperparams
    from remus_io.matlab import read_mat
    from remus_io.tabular import read_table

    d = files["dir"]
    assert len(read_table(d / "g.csv", columns=_keys(files["csv_mapping"]))) == 15
    assert isinstance(load_mapping(d / "g.toml"), Mapping)
    for version in ("mat5", "mat73"):
        if version in files:
            name = "g5.mat" if version == "mat5" else "g73.mat"
            mapping = files[f"{version}_mapping"]
            assert len(read_mat(d / name, mapping["time"]["from"], keys=_keys(mapping))) == 15
    if "mcap" in files:
        from remus_io.bag import read_bag

        assert len(read_bag(d / "bag" / "bag.mcap", files["bag_keys"])) == len(files["bag_keys"])
    pytest.importorskip("yaml")
    assert load_zoo_hyperparams(ROOT / "hyperparams" / "ppo.yml", "Remus100-v0").n_timesteps > 0


@pytest.mark.parametrize("slow", PROFILES)
def test_fuzz_csv_bytes(files: dict[str, Any], tmp_path_factory: pytest.TempPathFactory, slow: bool) -> None:
    from remus_io.tabular import read_table

    path = tmp_path_factory.mktemp("csv") / "f.csv"

    def check(ops: Any) -> None:
        path.write_bytes(mutate_bytes(files["csv"], ops))
        r = outcome(lambda: read_table(path, columns=_keys(files["csv_mapping"])), (LogError,))
        if r is not None:
            valid_series(r)

    run("csv", byte_mutations(), check, slow)


@pytest.mark.parametrize("slow", PROFILES)
def test_fuzz_mapping_bytes(files: dict[str, Any], tmp_path_factory: pytest.TempPathFactory, slow: bool) -> None:
    path = tmp_path_factory.mktemp("mapping") / "m.toml"

    def check(ops: Any) -> None:
        path.write_bytes(mutate_bytes(files["toml"], ops))
        r = outcome(lambda: load_mapping(path), (LogError,))
        assert r is None or isinstance(r, Mapping)

    run("mapping", byte_mutations(), check, slow)


@pytest.mark.parametrize("version", ["mat5", "mat73"])
@pytest.mark.parametrize("slow", PROFILES)
def test_fuzz_mat_bytes(files: dict[str, Any], tmp_path_factory: pytest.TempPathFactory, slow: bool,
                        version: str) -> None:
    if version not in files:
        pytest.skip("h5py is not installed")
    from remus_io.matlab import read_mat

    path = tmp_path_factory.mktemp(version) / "f.mat"
    mapping = files[f"{version}_mapping"]

    def check(ops: Any) -> None:
        path.write_bytes(mutate_bytes(files[version], ops))
        r = outcome(lambda: read_mat(path, mapping["time"]["from"], keys=_keys(mapping)), (LogError,))
        if r is not None:
            valid_series(r)

    run(version, byte_mutations(), check, slow)


@pytest.mark.parametrize("slow", PROFILES)
def test_fuzz_bag_bytes(files: dict[str, Any], tmp_path_factory: pytest.TempPathFactory, slow: bool) -> None:
    if "mcap" not in files:
        pytest.skip("rosbags is not installed")
    from remus_io.bag import read_bag

    path = tmp_path_factory.mktemp("bag") / "f.mcap"

    def check(ops: Any) -> None:
        path.write_bytes(mutate_bytes(files["mcap"], ops))
        r = outcome(lambda: read_bag(path, files["bag_keys"]), (LogError,))
        if r is not None:
            valid_series(r)

    run("bag", byte_mutations(), check, slow)


@pytest.mark.parametrize("slow", PROFILES)
def test_fuzz_zoo_yaml_bytes(tmp_path_factory: pytest.TempPathFactory, slow: bool) -> None:
    pytest.importorskip("yaml")
    from remus_control.zoo import ZooHyperparams, load_zoo_hyperparams

    original = (ROOT / "hyperparams" / "ppo.yml").read_bytes()
    path = tmp_path_factory.mktemp("zoo") / "ppo.yml"
    edits = st.one_of(byte_mutations(), st.lists(st.sampled_from(
        [b" .inf", b" .nan", b" -.inf", b" 1e999", b" " + b"9" * 40, b" lin_nan", b" [[[[", b"\t", b"\xff"]),
        min_size=1, max_size=3).map(lambda xs: [("overwrite", 0.6, x) for x in xs]))

    def check(ops: Any) -> None:
        path.write_bytes(mutate_bytes(original, ops))
        r = outcome(lambda: load_zoo_hyperparams(path, "Remus100-v0"), (ValueError,))
        assert r is None or isinstance(r, ZooHyperparams)

    run("zoo", edits, check, slow)


def json_documents() -> st.SearchStrategy[Any]:
    leaf = st.one_of(st.none(), st.booleans(), st.integers(-(2 ** 70), 2 ** 70), st.floats(allow_nan=True),
                     st.text(max_size=8), st.sampled_from(["randint", "choice", "uniform", "loguniform", "value"]))
    return st.recursive(leaf, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                      st.dictionaries(st.sampled_from(
                                                          ["output_lags", "input_lags", "target", "attitude", "layout",
                                                           "randint", "choice", "uniform", "value", "x"]), inner,
                                                          max_size=4)), max_leaves=10)


@pytest.mark.parametrize("slow", PROFILES)
def test_fuzz_sweep_space(tmp_path_factory: pytest.TempPathFactory, slow: bool) -> None:
    pytest.importorskip("torch")
    from remus_app.sweep import load_space

    path = tmp_path_factory.mktemp("space") / "s.json"

    def check(doc: Any) -> None:
        path.write_text(json.dumps(doc))
        r = outcome(lambda: load_space(path, "mogp"), (ValueError,))
        assert r is None or isinstance(r, dict)

    run("space", json_documents(), check, slow)
