"""Property-based fuzzing of every input the package reads: dataset files, model
directories and the env's arguments, actions and reset options.

Oracle, the same for every case: the outcome is either

- one of the *documented* errors of the target (the ``ALLOWED_*_ERRORS`` constants below), or
- a valid result: a loaded dataset whose arrays are finite float64 of consistent shapes; a loaded
  model that predicts one step with finite output; an env whose every observation is finite
  unless ``terminated`` is True for it.

Anything else fails: an undocumented exception type, a wrong valid-looking result, or a hang (each
case runs under a hard wall-clock alarm, :data:`helpers.CASE_SECONDS`, besides hypothesis's deadline) or a
runaway allocation (each case runs under an address-space limit of :data:`helpers.MEMORY_HEADROOM` bytes
above the process's size, so it raises instead of taking the shared machine's memory).

The expensive parts (a 30 s collection, four tiny trained models) are made once per module; a case
only rewrites small files and loads them, or builds an env and steps it a few times.

Budgets: the default run (``pytest``) runs :data:`DEFAULT_EXAMPLES` cases per property (>= 2000 in
all; ``test_zz_fuzz_case_count`` checks the count); ``pytest -m slow`` runs the same properties with
:data:`SLOW_FACTOR` times as many. Seeds are fixed per property (``hypothesis.seed``) and the
example database is off, so a run is reproducible.
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import string
import warnings
import zlib
from collections import Counter
from pathlib import Path
from typing import Any, Callable, Iterator, TypeVar

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, given, seed, settings
from hypothesis import strategies as st

import remus_env  # noqa: F401  (registers Remus100-v0)
from remus_env.collect import collect
from remus_env.dataset import Dataset, DatasetError, arrays_sha256, load_dataset
from remus_env.experiments import paper_experiment
from remus_env.params import Remus100Params

torch = pytest.importorskip("torch")

from helpers import DEADLINE_MS, bounded, byte_mutations, mutate_bytes, outcome  # noqa: E402

from surrogates import registry  # noqa: E402
from surrogates.mogp import MOGP, MOGPConfig  # noqa: E402
from surrogates.narx import NARXConfig  # noqa: E402
from surrogates.persistence import ModelFileError, tensors_sha256  # noqa: E402
from surrogates.rnn import GRU, RNN1, RNN2, GRUConfig, RNN1Config, RNN2Config  # noqa: E402
from surrogates.rnn_lm import LMConfig  # noqa: E402

# ----------------------------------------------------------------------------- the oracle
#: dataset files: docs/file-formats.md, "What the loader checks": every problem is a DatasetError
ALLOWED_DATASET_ERRORS: tuple[type[BaseException], ...] = (DatasetError,)
#: model directories: docs/file-formats.md, "Model directories" / docs/design.md "Save/load": any
#: problem of a bad directory is a ModelFileError
ALLOWED_MODEL_ERRORS: tuple[type[BaseException], ...] = (ModelFileError,)
#: env construction, reset and step: the Gymnasium convention the env docstring follows (NaN/inf
#: actions, bad options and bad kwargs raise ValueError; arguments of the wrong type TypeError)
ALLOWED_ENV_ERRORS: tuple[type[BaseException], ...] = (ValueError, TypeError)

#: cases per property in the default run (sum >= 2000)
DEFAULT_EXAMPLES = {
    "dataset_bytes": 300, "dataset_json": 350, "dataset_arrays": 350,
    "model_bytes": 150, "model_json": 250, "model_tensors": 250,
    "env_actions": 150, "env_reset": 150, "env_kwargs": 150, "vector_env": 100,
}
#: the ``-m slow`` run: this many times the default cases per property
SLOW_FACTOR = 20
#: the least the default run must execute in all
MIN_DEFAULT_CASES = 2000

CASES: Counter[str] = Counter()  # executed cases per property in this session (default run)
T = TypeVar("T")


def run_property(name: str, strategy: st.SearchStrategy[Any], check: Callable[[Any], None], slow: bool) -> None:
    """Run ``check`` on ``strategy``'s cases with this property's budget and fixed seed."""
    examples = DEFAULT_EXAMPLES[name] * (SLOW_FACTOR if slow else 1)

    @seed(zlib.crc32(f"{name}:{slow}".encode()))
    @settings(max_examples=examples, deadline=DEADLINE_MS, database=None, derandomize=False,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                     HealthCheck.filter_too_much], print_blob=True)
    @given(strategy)
    def prop(case: Any) -> None:
        if not slow:
            CASES[name] += 1
        check(case)

    prop()


PROFILES = [pytest.param(False, id="default"), pytest.param(True, id="slow", marks=pytest.mark.slow)]


#: raw JSON texts no json.dumps of a Python value gives (by label, so that examples print short):
#: deep nesting, overlong and overflowing numbers, a lone surrogate escape
RAW_JSON = {"deep_list_100000": "[" * 100_000 + "]" * 100_000, "deep_object_50000": '{"a":' * 50_000 + "1" + "}" * 50_000,
            "int_5000_digits": "1" * 5000, "neg_int_5000_digits": "-" + "9" * 5000, "1e400": "1e400", "-1e400": "-1e400",
            "1e-400": "1e-400", "NaN": "NaN", "Infinity": "Infinity", "-Infinity": "-Infinity",
            "int_30_digits": "123456789012345678901234567890", "lone_surrogate": '"\\ud800"', "-0": "-0", "[]": "[]",
            "{}": "{}", "null": "null"}


def json_values(max_leaves: int = 6) -> st.SearchStrategy[Any]:
    """Any JSON value (NaN and infinities included, as Python's json writes them), with huge numbers."""
    leaf = st.one_of(
        st.none(), st.booleans(), st.integers(), st.integers(-10**30, 10**30), st.sampled_from([0, -1, 1, 2**63, 10**400]),
        st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, -0.0, -1.0, 1e300, -1e300, 5e-324]),
        st.text(max_size=12), st.sampled_from(["", "open", "closed", "mogp", "rnn1", "torch.float64", "exact"]),
    )
    return st.recursive(leaf, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                      st.dictionaries(st.text(max_size=6), inner, max_size=4)),
                        max_leaves=max_leaves)


def json_paths(obj: Any, prefix: tuple[Any, ...] = ()) -> Iterator[tuple[Any, ...]]:
    """Every key / index path of a JSON document (depth first, containers before their items)."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield prefix + (k,)
            yield from json_paths(v, prefix + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj[:16]):
            yield prefix + (i,)
            yield from json_paths(v, prefix + (i,))


def json_edits(paths: list[tuple[Any, ...]]) -> st.SearchStrategy[list[tuple[Any, ...]]]:
    """1-4 edits of a document: delete a key, replace a value (any JSON, a raw text, a bool for a
    number, a number as a string, a nested copy), add an unknown key."""
    path = st.sampled_from(paths)
    op = st.one_of(
        st.tuples(st.just("delete"), path),
        st.tuples(st.just("replace"), path, json_values()),
        st.tuples(st.just("raw"), path, st.sampled_from(sorted(RAW_JSON))),
        st.tuples(st.just("bool"), path, st.booleans()),
        st.tuples(st.just("stringify"), path),
        st.tuples(st.just("nest"), path, st.integers(1, 3)),
        st.tuples(st.just("scale"), path, st.sampled_from([0, -1, 1e300, -1e300, 1e-300, math.nan, math.inf, 10**30])),
        st.tuples(st.just("add"), st.text(string.ascii_letters, min_size=1, max_size=8), json_values()),
    )
    return st.lists(op, min_size=1, max_size=4)


def apply_json_edits(doc: Any, edits: list[tuple[Any, ...]]) -> str:
    """The JSON text of ``doc`` after ``edits`` (NaN/inf allowed; raw texts spliced in)."""
    doc = json.loads(json.dumps(doc))
    raws: dict[str, str] = {}

    def parent(p: tuple[Any, ...]) -> "tuple[Any, Any] | None":
        node = doc
        for k in p[:-1]:
            try:
                node = node[k]
            except (KeyError, IndexError, TypeError):
                return None
        if isinstance(node, dict) or (isinstance(node, list) and isinstance(p[-1], int) and p[-1] < len(node)):
            if isinstance(node, dict) and p[-1] not in node and not isinstance(p[-1], str):
                return None
            return node, p[-1]
        return None

    for e in edits:
        if e[0] == "add":
            if isinstance(doc, dict):
                doc[e[1]] = e[2]
            continue
        found = parent(e[1])
        if found is None:
            continue
        node, key = found
        old = node.get(key) if isinstance(node, dict) else node[key]
        if e[0] == "delete":
            if isinstance(node, dict):
                node.pop(key, None)
            else:
                del node[key]
            continue
        if e[0] == "replace":
            new = e[2]
        elif e[0] == "raw":
            marker = f"__raw_{len(raws)}__"
            raws[marker] = RAW_JSON[e[2]]
            new = marker
        elif e[0] == "bool":
            new = e[2]
        elif e[0] == "stringify":
            new = json.dumps(old)
        elif e[0] == "nest":
            new = old
            for _ in range(e[2]):
                new = [new]
        else:  # scale: numbers times the factor, anything else replaced by it
            f = e[2]
            new = old * f if isinstance(old, (int, float)) and not isinstance(old, bool) else f
            if isinstance(new, float) and isinstance(old, int) and not math.isfinite(new):
                new = f
        node[key] = new
    text = json.dumps(doc, allow_nan=True)
    for marker, raw in raws.items():
        text = text.replace(json.dumps(marker), raw)
    return text


# ----------------------------------------------------------------------------- 1. dataset files
@pytest.fixture(scope="module")
def ref_dataset(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """A real 30 s collection (20 samples, with ``demanded``) saved once; its files' bytes."""
    folder = tmp_path_factory.mktemp("ref_dataset")
    ds = collect(paper_experiment(4, record_seconds=30.0))
    npz = ds.save(folder)
    arrays = {k: v.copy() for k, v in ds.arrays().items()}
    plain = io.BytesIO()
    np.savez(plain, **arrays)  # the same arrays, uncompressed: npy headers exposed to the bit flips
    return {"name": ds.name, "npz": npz.read_bytes(), "npz_plain": plain.getvalue(),
            "json": npz.with_suffix(".json").read_bytes(), "meta": json.loads(npz.with_suffix(".json").read_text()),
            "arrays": arrays, "work": tmp_path_factory.mktemp("dataset_cases")}


def check_loaded_dataset(ds: Dataset) -> None:
    """A dataset that loads is finite float64 with consistent shapes and sample count."""
    n = ds.t.shape[0] if ds.t.ndim == 1 else -1
    arrays = {"t": ds.t, "commands": ds.commands, "states": ds.states}
    if ds.demanded is not None:
        arrays["demanded"] = ds.demanded
    for key, a in arrays.items():
        assert isinstance(a, np.ndarray) and a.dtype == np.float64, f"loaded '{key}' has dtype {a.dtype}, not float64"
        assert np.all(np.isfinite(a)), f"loaded '{key}' holds NaN or inf"
    assert ds.t.shape == (n,), f"loaded 't' has shape {ds.t.shape}"
    for key, width in (("commands", 3), ("states", 12), ("demanded", 3)):
        if key in arrays:
            assert arrays[key].shape == (n, width), f"loaded '{key}' has shape {arrays[key].shape}, expected ({n}, {width})"
    assert len(ds) == n == ds.meta["n_samples"], "the sample count disagrees with the sidecar"
    assert n < 2 or np.all(np.diff(ds.t) > 0), "loaded 't' is not strictly increasing"


def load_and_check_dataset(npz: Path) -> None:
    ds = outcome(lambda: load_dataset(npz), ALLOWED_DATASET_ERRORS)
    if ds is not None:
        check_loaded_dataset(ds)


def _dataset_files(ref: dict[str, Any], npz: bytes, text: "str | bytes") -> Path:
    folder = ref["work"]
    path = folder / f"{ref['name']}.npz"
    path.write_bytes(npz)
    path.with_suffix(".json").write_bytes(text.encode("utf-8", "surrogatepass") if isinstance(text, str) else text)
    return path


@pytest.mark.parametrize("slow", PROFILES)
def test_fuzz_dataset_bytes(ref_dataset: dict[str, Any], slow: bool) -> None:
    """Truncated, bit-flipped, overwritten and extended .npz (compressed or not) and .json files."""
    ref = ref_dataset

    def check(case: tuple[str, list[tuple[Any, ...]]]) -> None:
        target, ops = case
        npz = ref["npz_plain"] if target == "npz_plain" else ref["npz"]
        text = ref["json"]
        if target == "json":
            text = mutate_bytes(text, ops)
        else:
            npz = mutate_bytes(npz, ops)
        load_and_check_dataset(_dataset_files(ref, npz, text))

    run_property("dataset_bytes", st.tuples(st.sampled_from(["npz", "npz_plain", "json"]), byte_mutations()), check, slow)


@pytest.mark.parametrize("slow", PROFILES)
def test_fuzz_dataset_sidecar_json(ref_dataset: dict[str, Any], slow: bool) -> None:
    """Random edits of the sidecar: deleted and replaced keys, wrong types, huge numbers, nesting,
    bools for integers, raw texts (deep nesting, 5000-digit numbers, 1e400), non-object documents."""
    ref = ref_dataset
    paths = list(json_paths(ref["meta"]))
    whole = st.one_of(json_values().map(lambda v: ("whole", v)), st.sampled_from(sorted(RAW_JSON)).map(lambda k: ("raw", k)))

    def check(case: Any) -> None:
        if isinstance(case, tuple) and case[0] in ("whole", "raw"):
            text = RAW_JSON[case[1]] if case[0] == "raw" else json.dumps(case[1])
        else:
            text = apply_json_edits(ref["meta"], case)
        load_and_check_dataset(_dataset_files(ref, ref["npz"], text))

    run_property("dataset_json", st.one_of(json_edits(paths), json_edits(paths), whole), check, slow)


ARRAY_DTYPES = ["float64", "float32", "float16", "longdouble", "int64", "int32", "int8", "uint8", "bool",
                "complex64", "complex128", ">f8", "<U4", "S3", "datetime64[s]", "timedelta64[ms]", "object"]


def array_edits() -> st.SearchStrategy[list[tuple[Any, ...]]]:
    name = st.sampled_from(["t", "commands", "states", "demanded"])
    special = st.sampled_from([math.nan, math.inf, -math.inf, 1e300, -1e300, 0.0, -0.0, 5e-324, 1.7e308])
    op = st.one_of(
        st.tuples(st.just("dtype"), name, st.sampled_from(ARRAY_DTYPES)),
        st.tuples(st.just("rows"), name, st.integers(0, 25)),
        st.tuples(st.just("reshape"), name, st.sampled_from(["T", "flat", "add_axis", "col", "scalar", "empty2d"])),
        st.tuples(st.just("value"), name, st.floats(0, 1, exclude_max=True), st.floats(0, 1, exclude_max=True), special),
        st.tuples(st.just("drop"), name),
        st.tuples(st.just("extra"), st.sampled_from(["x", "t2", "Demanded", "states "])),
        st.tuples(st.just("t"), st.sampled_from(["reverse", "repeat", "shift", "scale", "jitter", "zero"])),
    )
    return st.lists(op, min_size=1, max_size=4)


def edit_arrays(arrays: dict[str, np.ndarray], edits: list[tuple[Any, ...]]) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {k: v.copy() for k, v in arrays.items()}
    for e in edits:
        kind = e[0]
        if kind == "extra":
            out[e[1]] = np.zeros(len(arrays["t"]))
            continue
        if kind == "t":
            t = np.asarray(out.get("t", arrays["t"]), dtype=np.float64)
            if t.ndim != 1:  # an earlier edit reshaped it: these edits are about the time base
                continue
            with np.errstate(over="ignore"):
                t = {"reverse": t[::-1], "repeat": np.repeat(t[:1], len(t)), "shift": t + 1e9, "scale": t * 2.0,
                     "jitter": t + np.linspace(0, 1e-6, len(t)), "zero": np.zeros_like(t)}[e[1]]
            out["t"] = np.ascontiguousarray(t)
            continue
        key = e[1]
        if key not in out:
            continue
        a = out[key]
        if kind == "drop":
            del out[key]
        elif kind == "dtype":
            dt = np.dtype(e[2])
            if dt.kind == "O":
                out[key] = np.array([None] * a.size, dtype=object).reshape(a.shape)
            elif dt.kind in "mM":
                out[key] = a.astype(np.int64).astype(dt)
            else:
                with np.errstate(all="ignore"):
                    out[key] = a.astype(dt)
        elif kind == "rows":
            out[key] = np.resize(a, (e[2],) + a.shape[1:]) if a.ndim else a
        elif kind == "reshape":
            out[key] = {"T": a.T, "flat": a.reshape(-1), "add_axis": a[None], "col": a.reshape(-1, 1),
                        "scalar": np.asarray(a.reshape(-1)[0] if a.size else 0.0),
                        "empty2d": np.zeros((0, 0), a.dtype)}[e[2]]
        elif kind == "value" and a.size and a.dtype.kind == "f":
            flat = a.reshape(-1).copy()
            with np.errstate(all="ignore"):
                flat[int(e[2] * flat.size)] = e[4]
            out[key] = flat.reshape(a.shape)
    return out


@pytest.mark.parametrize("slow", PROFILES)
def test_fuzz_dataset_arrays(ref_dataset: dict[str, Any], slow: bool) -> None:
    """Arrays of other dtypes and shapes, NaN/inf/huge values, missing and extra arrays, broken time
    axes, rewritten with np.savez; mostly with the checksum (and the sample count) recomputed so that
    the checks behind the checksum are reached too."""
    ref = ref_dataset

    def check(case: tuple[list[tuple[Any, ...]], bool, bool]) -> None:
        edits, resign, recount = case
        arrays = edit_arrays(ref["arrays"], edits)
        buf = io.BytesIO()
        np.savez(buf, **arrays)  # object arrays are pickled here; the loader must refuse them
        meta = dict(ref["meta"])
        if resign:
            try:
                meta["arrays_sha256"] = arrays_sha256(arrays)
            except Exception:  # noqa: BLE001 - an array the checksum cannot hash keeps the old checksum
                pass
        if recount and "t" in arrays and np.ndim(arrays["t"]) >= 1:
            meta["n_samples"] = int(np.shape(arrays["t"])[0])
        load_and_check_dataset(_dataset_files(ref, buf.getvalue(), json.dumps(meta)))

    strategy = st.tuples(array_edits(), st.booleans() | st.just(True), st.booleans() | st.just(True))
    run_property("dataset_arrays", strategy, check, slow)


# ----------------------------------------------------------------------------- 2. model directories
NARX1 = NARXConfig(output_lags=1, input_lags=1)


@pytest.fixture(scope="module")
def ref_models(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    """Four tiny trained models (exact MOGP, RNN1, RNN2, GRU) saved once: their files and tensors."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        record = collect(paper_experiment(4, record_seconds=60.0))  # 40 samples
        models = {
            "mogp": MOGP(MOGPConfig(narx=NARX1, restarts=1, max_iter=3, max_iter_independent=3)),
            "rnn1": RNN1(RNN1Config(hidden=(3, 3), lm=LMConfig(epochs=2), restarts=1, narx=NARX1)),
            "rnn2": RNN2(RNN2Config(hidden=3, lm=LMConfig(epochs=2), restarts=1)),
            "gru": GRU(GRUConfig(hidden=4, window=8, batch_size=4, batches_per_epoch=1, epochs=2, val_every=1,
                                 restarts=1)),
        }
        root = tmp_path_factory.mktemp("ref_models")
        out: dict[str, Any] = {"work": tmp_path_factory.mktemp("model_cases")}
        for kind, model in models.items():
            model.fit([record])
            model.save(root / kind)
            meta, tensors = model.state()
            out[kind] = {"json": (root / kind / "model.json").read_bytes(), "pt": (root / kind / "tensors.pt").read_bytes(),
                         "meta": json.loads((root / kind / "model.json").read_text()),
                         "tensors": {k: v.detach().clone() for k, v in tensors.items()}}
        yield out
    finally:
        torch.set_num_threads(threads)


def predict_one_step(model: Any) -> None:
    """One step through the model's stepping protocol at in-range (scaled) inputs; all finite."""
    entry = registry.kind_of(model)
    rng = np.random.default_rng(0)
    if entry.stepping == "recurrent":
        L = model.init_window
        v = rng.uniform(-1, 1, (1, L, 6))
        h = model.initial_hidden(v)
        y, h2 = model.step_hidden(h, rng.uniform(-1, 1, (1, 3)), v[:, -1])
        outputs = {"velocities": y, "hidden": h2}
    else:
        X = rng.uniform(-1, 1, (2, model.narx.n_regressors))
        if entry.stepping == "gaussian":
            pred = model.predict(X)
            outputs = {"mean": pred["mean"], "cov_y": pred["cov_y"]}
        else:
            outputs = {"one_step": model.one_step(X)}
    for key, value in outputs.items():
        a = value.detach().numpy() if isinstance(value, torch.Tensor) else np.asarray(value)
        assert a.size and np.all(np.isfinite(a)), f"a loaded {entry.name} model predicts non-finite {key}: {a}"


def load_and_check_model(directory: Path) -> None:
    model = outcome(lambda: registry.load(directory), ALLOWED_MODEL_ERRORS)
    if model is not None:
        try:
            bounded(lambda: predict_one_step(model))
        except AssertionError:
            raise
        except Exception as e:
            raise AssertionError(f"a model that loaded cannot predict one step: {type(e).__name__}: {e}") from e


def _model_files(ref: dict[str, Any], kind: str, meta: "str | bytes", pt: bytes) -> Path:
    d = ref["work"] / kind
    d.mkdir(exist_ok=True)
    (d / "tensors.pt").write_bytes(pt)
    (d / "model.json").write_bytes(meta.encode("utf-8", "surrogatepass") if isinstance(meta, str) else meta)
    return d


KINDS = ("mogp", "rnn1", "rnn2", "gru")


@pytest.mark.parametrize("slow", PROFILES)
def test_fuzz_model_bytes(ref_models: dict[str, Any], slow: bool) -> None:
    """Truncated, bit-flipped, overwritten and extended tensors.pt and model.json files."""
    ref = ref_models

    def check(case: tuple[str, str, list[tuple[Any, ...]]]) -> None:
        kind, target, ops = case
        files = ref[kind]
        meta, pt = files["json"], files["pt"]
        if target == "json":
            meta = mutate_bytes(meta, ops)
        else:
            pt = mutate_bytes(pt, ops)
        load_and_check_model(_model_files(ref, kind, meta, pt))

    strategy = st.tuples(st.sampled_from(KINDS), st.sampled_from(["pt", "pt", "json"]), byte_mutations())
    run_property("model_bytes", strategy, check, slow)


@pytest.mark.parametrize("slow", PROFILES)
def test_fuzz_model_json(ref_models: dict[str, Any], slow: bool) -> None:
    """Random edits of model.json (config, scaler, narx, training record, tensor table, kind, ...)
    with the tensors untouched, so that everything behind the checksum is reached."""
    ref = ref_models
    paths = {kind: list(json_paths(ref[kind]["meta"])) for kind in KINDS}
    strategy = st.one_of(*[st.tuples(st.just(k), json_edits(paths[k])) for k in KINDS])  # built once (no flatmap)

    def check(case: tuple[str, list[tuple[Any, ...]]]) -> None:
        kind, edits = case
        text = apply_json_edits(ref[kind]["meta"], edits)
        load_and_check_model(_model_files(ref, kind, text, ref[kind]["pt"]))

    run_property("model_json", strategy, check, slow)


TENSOR_DTYPES = [torch.float64, torch.float32, torch.float16, torch.bfloat16, torch.int64, torch.int32, torch.uint8,
                 torch.bool, torch.complex128]


def tensor_edits() -> st.SearchStrategy[list[tuple[Any, ...]]]:
    idx = st.integers(0, 20)
    special = st.sampled_from([math.nan, math.inf, -math.inf, 0.0, -1.0, -1e300, 1e300, 1e-300, -0.0])
    op = st.one_of(
        st.tuples(st.just("dtype"), idx, st.sampled_from(TENSOR_DTYPES)),
        st.tuples(st.just("shape"), idx, st.sampled_from(["T", "flat", "add_axis", "drop_row", "add_row", "empty",
                                                          "scalar", "double"])),
        st.tuples(st.just("value"), idx, st.floats(0, 1, exclude_max=True), special),
        st.tuples(st.just("fill"), idx, special),
        st.tuples(st.just("drop"), idx),
        st.tuples(st.just("extra"), st.sampled_from(["extra", "Z", "ell_u", "ind_var", "W9", "encoder.bias2"])),
        st.tuples(st.just("layout"), idx, st.sampled_from(["noncontiguous", "sparse"])),
    )
    return st.lists(op, min_size=1, max_size=4)


def edit_tensors(tensors: dict[str, torch.Tensor], edits: list[tuple[Any, ...]]) -> dict[str, torch.Tensor]:
    out = {k: v.clone() for k, v in tensors.items()}
    for e in edits:
        if e[0] == "extra":
            out[e[1]] = torch.zeros(2, dtype=torch.float64)
            continue
        if not out:
            continue
        key = sorted(out)[e[1] % len(out)]
        a = out[key]
        if a.is_sparse and e[0] != "drop":  # a sparse tensor is a final edit: most ops do not apply to it
            continue
        if e[0] == "drop":
            del out[key]
        elif e[0] == "dtype":
            out[key] = a.to(e[2])
        elif e[0] == "shape":
            s = e[2]
            if s == "T":
                out[key] = a.T.contiguous() if a.ndim == 2 else a.reshape(-1)
            elif s == "flat":
                out[key] = a.reshape(-1)
            elif s == "add_axis":
                out[key] = a[None]
            elif s == "drop_row":
                out[key] = a[:-1] if a.ndim else a
            elif s == "add_row":
                out[key] = torch.cat([a, a[-1:]]) if a.ndim and a.shape[0] else a
            elif s == "empty":
                out[key] = a[:0] if a.ndim else a.reshape(-1)[:0]
            elif s == "scalar":
                out[key] = a.reshape(-1)[0].clone() if a.numel() else torch.tensor(0.0, dtype=a.dtype)
            else:
                out[key] = torch.cat([a, a], dim=-1) if a.ndim else a
        elif e[0] in ("value", "fill") and a.numel() and a.dtype.is_floating_point:
            flat = a.reshape(-1).clone()
            value = torch.tensor(e[3] if e[0] == "value" else e[2], dtype=torch.float64).to(a.dtype)  # +-inf if too big
            if e[0] == "value":
                flat[int(e[2] * flat.numel())] = value
            else:
                flat[:] = value
            out[key] = flat.reshape(a.shape)
        elif e[0] == "layout" and a.ndim == 2:
            out[key] = a.T.contiguous().T if e[2] == "noncontiguous" else a.to_sparse()
    return out


@pytest.mark.parametrize("slow", PROFILES)
def test_fuzz_model_tensors(ref_models: dict[str, Any], slow: bool) -> None:
    """tensors.pt rewritten with other dtypes and shapes, NaN/inf/0/negative/huge values, missing and
    extra tensors; mostly with model.json's tensor table and checksum recomputed so that the content
    checks are reached."""
    ref = ref_models

    def check(case: tuple[str, list[tuple[Any, ...]], bool, bool]) -> None:
        kind, edits, retable, resign = case
        tensors = edit_tensors(ref[kind]["tensors"], edits)
        buf = io.BytesIO()
        torch.save(tensors, buf)
        meta = json.loads(json.dumps(ref[kind]["meta"]))
        if retable:
            meta["tensors"] = {k: {"shape": list(v.shape), "dtype": str(v.dtype)} for k, v in tensors.items()}
        if resign:
            try:
                meta["tensors_sha256"] = tensors_sha256(tensors)
            except Exception:  # noqa: BLE001 - a tensor the checksum cannot hash keeps the old checksum
                pass
        load_and_check_model(_model_files(ref, kind, json.dumps(meta), buf.getvalue()))

    strategy = st.tuples(st.sampled_from(KINDS), tensor_edits(), st.booleans() | st.just(True),
                         st.booleans() | st.just(True))
    run_property("model_tensors", strategy, check, slow)


# ----------------------------------------------------------------------------- 3. env inputs
FLOAT_SPECIAL = [0.0, -0.0, -1.0, 1e300, -1e300, 1e-300, 5e-324, math.nan, math.inf, -math.inf, 1e38, 3.5e38]
PARAM_FIELDS = [f.name for f in dataclasses.fields(Remus100Params) if f.name != "name"]


def any_float() -> st.SearchStrategy[float]:
    return st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from(FLOAT_SPECIAL),
                     st.floats(-2.0, 2.0))


def weird_values() -> st.SearchStrategy[Any]:
    """Non-numeric and odd values for a numeric argument."""
    return st.one_of(st.none(), st.booleans(), st.text(max_size=5), st.sampled_from(["nan", "1e999", "3", "", "inf"]),
                     st.integers(), st.just(10**400), st.just(-(10**400)), st.just({}), st.just({"a": 1}),
                     st.just(complex(1, 1)), st.just(object()), st.lists(any_float(), max_size=4))


def arrays_of(shape: st.SearchStrategy[tuple[int, ...]]) -> st.SearchStrategy[np.ndarray]:
    dtype = st.sampled_from(["float64", "float32", "float16", "int64", "int8", "bool", "complex128", "object", "<U3"])

    def build(args: tuple[tuple[int, ...], str, list[float]]) -> np.ndarray:
        shp, dt, values = args
        n = int(np.prod(shp))
        base = np.resize(np.array(values or [0.5]), n).reshape(shp)
        if dt == "object":
            return base.astype(object)
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return base.astype(dt)

    return st.tuples(shape, dtype, st.lists(any_float(), min_size=1, max_size=8)).map(build)


def actions(n: "int | None" = None) -> st.SearchStrategy[Any]:
    """Actions: valid-looking ones (mostly), special values, wrong shapes, dtypes and types."""
    good = (3,) if n is None else (n, 3)
    valid = st.lists(st.floats(-1.5, 1.5), min_size=3, max_size=3).map(
        lambda v: np.array(v, dtype=np.float32) if n is None else np.tile(np.array(v, dtype=np.float32), (n, 1)))
    shapes = st.sampled_from([good, (), (2,), (4,), (1, 3), (3, 1), (0,), (2, 3), (3, 3), (1, 1, 3), (0, 3)])
    return st.one_of(valid, valid, arrays_of(st.just(good)), arrays_of(shapes),
                     st.lists(any_float(), min_size=0, max_size=5), weird_values())


def state_options() -> st.SearchStrategy[Any]:
    good = np.array([1.5, 0, 0, 0, 0, 0, 0, 0, 10.0, 0, 0, 0])

    def poke(args: tuple[int, float]) -> list[float]:
        s = good.copy()
        s[args[0]] = args[1]
        return s.tolist()

    return st.one_of(st.tuples(st.integers(0, 11), any_float()).map(poke),
                     arrays_of(st.sampled_from([(12,), (11,), (13,), (1, 12), (12, 1), (2, 12), (), (0,)])),
                     weird_values())


def reset_options(n: int = 1) -> st.SearchStrategy[Any]:
    keys = st.sampled_from(["state", "command", "reset_mask", "depth", "heading", "setpoints", "seed", "x", ""])
    value = st.one_of(state_options(), actions(), weird_values())
    opts = st.dictionaries(keys, value, max_size=3)
    named = st.fixed_dictionaries({}, optional={"state": state_options(), "command": actions(),
                                                "reset_mask": st.one_of(actions(), st.lists(st.booleans(), max_size=4))})
    return st.one_of(st.none(), opts, named, named, weird_values(), st.text(max_size=4),
                     st.lists(st.integers(), max_size=3), st.just(("state", 1)))


def params_overrides() -> st.SearchStrategy[Any]:
    field = st.sampled_from(PARAM_FIELDS + ["set", "name", "thruster_law", "m", "mass", ""])
    value = st.one_of(any_float(), any_float(), weird_values(),
                      st.sampled_from(["neutral", "prestero_symmetric", "ariza", "prestero_scaled", "nope"]))
    return st.one_of(st.dictionaries(field, value, min_size=1, max_size=4), st.dictionaries(field, value, max_size=2),
                     st.sampled_from(["neutral", "prestero_table82", "nope", ""]), weird_values())


def env_kwargs() -> st.SearchStrategy[dict[str, Any]]:
    """Constructor kwargs: parameter overrides, current, sensor noise, lags, reset noise, periods."""
    vec3 = st.one_of(st.lists(any_float(), min_size=3, max_size=3), arrays_of(st.sampled_from([(3,), (2,), (1, 3), ()])),
                     weird_values())
    noise = st.one_of(st.lists(any_float(), min_size=12, max_size=12),
                      st.dictionaries(st.sampled_from(["u", "v", "z", "psi", "q", "zz"]), any_float(), max_size=3),
                      arrays_of(st.sampled_from([(12,), (3,), (1, 12)])), weird_values())
    lag = st.one_of(st.booleans(), st.lists(any_float(), min_size=3, max_size=3),
                    st.dictionaries(st.sampled_from(["rpm", "rudder", "stern", "x"]), any_float(), max_size=3),
                    weird_values())
    period = st.one_of(st.floats(0.02, 1.0), st.sampled_from([0.0, -0.1, math.nan, math.inf, 1e-300]), weird_values())
    step = st.one_of(st.floats(0.002, 0.1), st.sampled_from([0.0, -0.02, math.nan, math.inf]), weird_values())
    return st.fixed_dictionaries({}, optional={
        "params": params_overrides(), "current": vec3, "sensor_noise": noise, "actuator_lag": lag,
        "reset_noise_scale": st.one_of(any_float(), weird_values()), "dt": period, "integration_step": step,
        "task": st.sampled_from(["free", "depth_heading", "nope", ""]),
    })


def check_obs(obs: Any, terminated: Any = None) -> None:
    """Every observation finite, unless ``terminated`` is True (per vehicle for the vector env)."""
    o = np.asarray(obs, dtype=np.float64)
    if terminated is None:
        assert np.all(np.isfinite(o)), f"reset returned a non-finite observation {o.tolist()}"
        return
    term = np.asarray(terminated, dtype=bool)
    rows = o if o.ndim == 2 else o[None]
    for i, row in enumerate(rows):
        if not bool(term.reshape(-1)[i]):
            assert np.all(np.isfinite(row)), f"a running env observes non-finite values {row.tolist()}"


def env_episode(make: Callable[[], Any], reset_seed: int, options: Any, steps: list[Any], vector: bool = False) -> None:
    """Build, reset, step; an allowed error ends the case, any result is checked."""
    env = outcome(make, ALLOWED_ENV_ERRORS)
    if env is None:
        return
    try:
        first = outcome(lambda: env.reset(seed=reset_seed, options=options), ALLOWED_ENV_ERRORS)
        if first is None:
            return
        check_obs(first[0])
        for a in steps:
            out = outcome(lambda a=a: env.step(a), ALLOWED_ENV_ERRORS)
            if out is None:
                return
            obs, _, terminated, truncated, _ = out
            check_obs(obs, terminated)
            if not vector and (terminated or truncated):
                return
    finally:
        env.close()


def _make_single(kwargs: dict[str, Any]) -> Callable[[], Any]:
    return lambda: gym.make("Remus100-v0", **kwargs)


@pytest.mark.parametrize("slow", PROFILES)
def test_fuzz_env_actions(slow: bool) -> None:
    """Steps with NaN, inf, huge, wrongly shaped, wrongly typed actions (and valid ones between)."""
    def check(case: tuple[int, list[Any]]) -> None:
        env_episode(_make_single({}), case[0], None, case[1])

    run_property("env_actions", st.tuples(st.integers(0, 2**32 - 1), st.lists(actions(), min_size=1, max_size=4)),
                 check, slow)


@pytest.mark.parametrize("slow", PROFILES)
def test_fuzz_env_reset_options(slow: bool) -> None:
    """reset(options=...) with non-dicts, unknown keys, wrong shapes and values of state / command."""
    def check(case: tuple[int, Any, bool]) -> None:
        kwargs = {"task": "depth_heading"} if case[2] else {}
        env_episode(_make_single(kwargs), case[0], case[1], [np.array([0.5, 0.1, -0.1], np.float32)] * 2)

    run_property("env_reset", st.tuples(st.integers(0, 2**32 - 1), reset_options(), st.booleans()), check, slow)


@pytest.mark.parametrize("slow", PROFILES)
def test_fuzz_env_kwargs(slow: bool) -> None:
    """Construction with random coefficient overrides (any float: 0, negative, 1e300, NaN, ...),
    unknown parameters, current, sensor noise, lags, reset noise and periods; then a short run."""
    def check(case: tuple[dict[str, Any], int, list[Any]]) -> None:
        env_episode(_make_single(case[0]), case[1], None, case[2])

    valid = st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3).map(lambda v: np.array(v, np.float32))
    run_property("env_kwargs", st.tuples(env_kwargs(), st.integers(0, 2**32 - 1), st.lists(valid, min_size=1, max_size=3)),
                 check, slow)


@pytest.mark.parametrize("slow", PROFILES)
def test_fuzz_vector_env(slow: bool) -> None:
    """The native vector env: random kwargs, reset options (reset_mask too) and batched actions."""
    def case_strategy(n: int) -> st.SearchStrategy[Any]:
        return st.tuples(st.just(n), env_kwargs(), st.integers(0, 2**32 - 1), reset_options(n),
                         st.lists(actions(n), min_size=1, max_size=3))

    def check(case: tuple[int, dict[str, Any], int, Any, list[Any]]) -> None:
        n, kwargs, s, options, steps = case
        env_episode(lambda: gym.make_vec("Remus100-v0", num_envs=n, vectorization_mode="vector_entry_point", **kwargs),
                    s, options, steps, vector=True)

    run_property("vector_env", st.one_of(*[case_strategy(n) for n in (1, 2, 3)]), check, slow)


# ----------------------------------------------------------------------------- the budget
def test_zz_fuzz_case_count(request: pytest.FixtureRequest) -> None:
    """The default run executed >= MIN_DEFAULT_CASES generated cases (runs after the fuzz tests)."""
    assert sum(DEFAULT_EXAMPLES.values()) >= MIN_DEFAULT_CASES
    total = sum(CASES.values())
    print(f"\nfuzz cases executed: {total} {dict(CASES)}")
    if set(CASES) != set(DEFAULT_EXAMPLES) or request.session.testsfailed:
        pytest.skip(f"not every default fuzz property ran to completion ({total} cases: {dict(CASES)})")
    assert total >= MIN_DEFAULT_CASES, dict(CASES)

