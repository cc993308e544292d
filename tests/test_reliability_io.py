"""Reliability of every input and output path: bounded memory and time, no command that destroys
data, one line (never a traceback) for every malformed input.

Each command-line case runs ``remus`` in a subprocess and asserts its exit status, its one-line
message and its resources: wall time at most :data:`CASE_SECONDS` and peak resident memory
(``ru_maxrss`` of that child, from :func:`os.wait4` in a small launcher) at most :data:`CASE_BYTES`. The library
cases run in-process. The concurrent-writer profile runs :data:`ROUNDS` rounds by default and
:data:`SLOW_ROUNDS` under ``pytest -m slow``.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing
import os
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from remus_env.dataset import Dataset, DatasetError, load_dataset, save_dataset
from remus_env.limits import ENV, BudgetError, check_allocation, check_document, load_json, load_toml, max_memory

ROOT = Path(__file__).resolve().parents[1]
#: wall-clock limit of one command-line case [s]
CASE_SECONDS = 10.0
#: peak resident memory of one command-line case [bytes]
CASE_BYTES = 2 ** 30
#: concurrent-writer rounds per writer: default run and ``-m slow``
ROUNDS, SLOW_ROUNDS = 60, 1000


#: runs its arguments as a child and prints that child's exit status and peak RSS (KiB): Linux
#: counts the memory of the process that forks into a child's ``ru_maxrss``, so the command is
#: started from this small launcher, never from the (large) test process itself
LAUNCHER = ("import os, subprocess, sys\n"
            "p = subprocess.Popen(sys.argv[1:], stdout=subprocess.DEVNULL)\n"
            "_, status, usage = os.wait4(p.pid, 0)\n"
            "p.returncode = 0\n"
            "print(os.waitstatus_to_exitcode(status), usage.ru_maxrss)\n")


def remus(*args: str, cwd: Path, env: "dict[str, str] | None" = None) -> tuple[int, str, float, int]:
    """Run ``remus ARGS`` in ``cwd``: (exit status, stderr, wall seconds, peak RSS bytes)."""
    environ = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg", **(env or {})}
    err = cwd / ".stderr"
    t0 = time.perf_counter()
    with open(err, "wb") as e:
        done = subprocess.run([sys.executable, "-c", LAUNCHER, sys.executable, "-m", "remus_app", *args], cwd=cwd,
                              env=environ, stdout=subprocess.PIPE, stderr=e, check=True)
    seconds = time.perf_counter() - t0
    code, maxrss = (int(v) for v in done.stdout.split())
    return code, err.read_text(), seconds, maxrss * 1024


def refused(*args: str, cwd: Path, match: str, env: "dict[str, str] | None" = None) -> str:
    """Assert ``remus ARGS`` fails with one line containing ``match``, within the case's bounds."""
    code, err, seconds, rss = remus(*args, cwd=cwd, env=env)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "Traceback" not in err, err
    assert match in lines[0], lines[0]
    assert seconds <= CASE_SECONDS, f"{seconds:.1f} s"
    assert rss <= CASE_BYTES, f"{rss / 2**20:.0f} MB"
    return lines[0]


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def small_dataset(seed: int = 0, n: int = 50, name: str = "demo") -> Dataset:
    rng = np.random.default_rng(seed)
    return Dataset(np.arange(n) * 0.5, rng.normal(size=(n, 3)), rng.normal(size=(n, 12)),
                   {"name": name, "sample_time": 0.5, "mode": "open", "seed": seed, "package_version": "0-test",
                    "params": {"set": "test", "values": {"m": 30.48}}}, rng.normal(size=(n, 3)))


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder with a dataset, its CSV export and the mapping that imports it back."""
    d = tmp_path_factory.mktemp("logs")
    save_dataset(small_dataset(), d)
    code, err, _, _ = remus("export", "demo.npz", "--format", "csv", "--out", "g.csv", cwd=d)
    assert code == 0, err
    return d


# ----------------------------------------------------------------------------- the budget
def test_budget_is_one_setting(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(ENV, raising=False)
    assert max_memory() == 4 * 2 ** 30
    for text, value in (("512M", 2 ** 29), ("2GiB", 2 ** 31), ("1000", 1000), ("1.5G", 3 * 2 ** 29)):
        monkeypatch.setenv(ENV, text)
        assert max_memory() == value
    monkeypatch.setenv(ENV, "lots")
    with pytest.raises(BudgetError, match=ENV):
        max_memory()
    monkeypatch.setenv(ENV, "1M")
    check_allocation(2 ** 20, "x")
    with pytest.raises(BudgetError, match=r"x would need 1\.5 MiB, more than the memory budget of 1 MiB: give "
                                          r"fewer, or raise REMUS_MAX_MEMORY"):
        check_allocation(1.5 * 2 ** 20, "x", "give fewer")
    with pytest.raises(BudgetError):
        check_allocation(float("inf"), "x")


def test_resampling_grid_is_bounded(logs: Path) -> None:
    """A 1e-12 s grid over a minute asks for 10^4 TiB: refused before allocating."""
    refused("import", "g.csv", "--mapping", "g.toml", "--sample-time", "1e-12", "--max-gap", "10", "--out", "o",
            cwd=logs, match="give a longer --sample-time")
    line = refused("import", "g.csv", "--mapping", "g.toml", "--sample-time", "1e-3", "--out", "o", cwd=logs,
                   env={ENV: "1M"}, match="more than the memory budget of 1 MiB")
    assert ENV in line


def test_csv_reads_only_the_mapped_columns(tmp_path: Path) -> None:
    """20 000 unused columns: the mapped two are read, the rest skipped by the parser."""
    n_cols, rows = 20000, 40
    header = "t,u," + ",".join(f"c{j}" for j in range(n_cols))
    body = "\n".join(f"{0.5 * i},{np.sin(i) + 1.5}," + ",".join(["1"] * n_cols) for i in range(rows))
    (tmp_path / "wide.csv").write_text(header + "\n" + body + "\n")
    code, err, seconds, rss = remus("import", "wide.csv", "--sample-time", "0.5", "--channel", "u=u:m/s:output",
                                    "--out", "o", cwd=tmp_path)
    assert code == 0, err
    assert seconds <= CASE_SECONDS and rss <= CASE_BYTES
    from remus_io.tabular import read_table

    t0 = time.perf_counter()
    series = read_table(tmp_path / "wide.csv", columns=["u"])
    assert set(series) == {"u"} and time.perf_counter() - t0 < 5.0


def _mat73_with_huge_unused(path: Path) -> None:
    h5py = pytest.importorskip("h5py")
    with h5py.File(path, "w") as f:
        t = np.arange(200) * 0.1
        f["t"] = t[None, :]
        f["u"] = (np.sin(t) + 1.5)[None, :]
        f.create_dataset("huge", shape=(2 ** 20, 2 ** 17), dtype="f8", chunks=(1024, 1024), compression="gzip")
        f["soft"] = h5py.SoftLink("/nowhere")
        f["ext"] = h5py.ExternalLink("other.h5", "/x")


def test_mat73_reads_only_the_mapped_variables(tmp_path: Path) -> None:
    """A 5 kB file declaring a 1 TiB gzip dataset nobody maps: the mapped channel imports at once;
    mapping the huge one is refused by its declared size; links are refused, not followed."""
    _mat73_with_huge_unused(tmp_path / "big.mat")
    assert (tmp_path / "big.mat").stat().st_size < 8000
    code, err, seconds, rss = remus("import", "big.mat", "--sample-time", "0.5", "--channel", "u=u", "--out", "o",
                                    cwd=tmp_path)
    assert code == 0, err
    assert seconds <= CASE_SECONDS and rss <= CASE_BYTES
    import tracemalloc

    from remus_io.matlab import read_mat

    tracemalloc.start()
    t0 = time.perf_counter()
    try:
        series = read_mat(tmp_path / "big.mat", keys=["u"])
        seconds, peak = time.perf_counter() - t0, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert set(series) == {"u"} and seconds < 2.0 and peak < 200 * 2 ** 20, (seconds, peak)
    refused("import", "big.mat", "--sample-time", "0.5", "--channel", "u=huge", "--out", "o", cwd=tmp_path,
            match="'huge' (float64, 1048576x131072) would need 1 TiB")
    refused("import", "big.mat", "--sample-time", "0.5", "--channel", "u=soft", "--out", "o", cwd=tmp_path,
            match="'soft' is a soft link")
    refused("import", "big.mat", "--sample-time", "0.5", "--channel", "u=ext", "--out", "o", cwd=tmp_path,
            match="'ext' is an external link")


def test_mat5_reads_only_the_mapped_variables(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from scipy.io import savemat

    from remus_io.matlab import read_mat

    t = np.arange(100) * 0.1
    savemat(tmp_path / "v5.mat", {"t": t, "u": np.sin(t), "big": np.zeros((2000, 2000))})
    monkeypatch.setenv(ENV, "8M")  # "big" alone is 30 MiB
    assert set(read_mat(tmp_path / "v5.mat", keys=["u"])) == {"u"}
    from remus_io.mapping import LogError

    with pytest.raises(LogError, match="'big' .* would need 30.5 MiB"):
        read_mat(tmp_path / "v5.mat", keys=["big[:, 0]"])
    import tracemalloc

    savemat(tmp_path / "z.mat", {"t": t, "u": np.sin(t), "zeros": np.zeros((2048, 4096))}, do_compression=True)
    assert (tmp_path / "z.mat").stat().st_size < 200_000  # 64 MiB of zeros, compressed
    tracemalloc.start()
    try:
        assert set(read_mat(tmp_path / "z.mat", keys=["u"])) == {"u"}
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 8 * 2 ** 20, f"{peak / 2**20:.1f} MiB"  # the unused variable is never decompressed


# ----------------------------------------------------------------------------- documents
def test_documents_are_bounded() -> None:
    deep = "[" * 100000 + "]" * 100000
    with pytest.raises(ValueError, match="nested more than 64 levels"):
        load_json(deep, "f.json")
    with pytest.raises(ValueError, match="nested more than 64 levels"):
        load_json("[" * 100 + "]" * 100, "f.json")
    with pytest.raises(ValueError, match="outside the 64-bit range"):
        load_json('{"a": ' + "9" * 400 + "}", "f.json")
    with pytest.raises(ValueError, match="not a JSON file"):
        load_json('{"a": NaN}', "f.json")
    with pytest.raises(ValueError, match="at a.b is not finite"):
        load_json('{"a": {"b": 1e999}}', "f.json")
    with pytest.raises(ValueError, match="at x is outside the 64-bit range"):
        load_toml("x = " + "9" * 40, "f.toml")
    with pytest.raises(ValueError, match="nested more than 64 levels"):
        load_toml("x = " + "[" * 5000 + "]" * 5000, "f.toml")
    assert load_json('\ufeff{"a": [1, 2.5, "x"]}', "f.json") == {"a": [1, 2.5, "x"]}
    with pytest.raises(KeyError, match="at k"):  # the caller's error class
        check_document({"k": float("nan")}, "doc", KeyError)


def test_mapping_nested_deep_or_huge_integer_is_one_line(logs: Path) -> None:
    (logs / "deep.json").write_text('{"sample_time": 0.5, "x": ' + "[" * 100000 + "]" * 100000 + "}")
    refused("import", "g.csv", "--mapping", "deep.json", "--out", "o", cwd=logs, match="nested more than")
    (logs / "big.toml").write_text((logs / "g.toml").read_text().replace("sample_time = 0.5",
                                                                          "sample_time = " + "9" * 400))
    refused("import", "g.csv", "--mapping", "big.toml", "--out", "o", cwd=logs, match="outside the 64-bit range")


# ----------------------------------------------------------------------------- CSV shapes
@pytest.mark.parametrize("text", ["", "\n\n   \n", "# only\n# comments\n"])
def test_empty_blank_or_comment_only_csv_is_one_line(tmp_path: Path, text: str) -> None:
    (tmp_path / "e.csv").write_text(text)
    refused("import", "e.csv", "--sample-time", "0.5", "--channel", "u=u", "--out", "o", cwd=tmp_path,
            match="log e.csv: the file is empty")


def test_byte_order_mark_before_the_header(logs: Path) -> None:
    (logs / "bom.csv").write_bytes(b"\xef\xbb\xbf" + (logs / "g.csv").read_bytes())
    for log, out in (("bom.csv", "bom"), ("g.csv", "plain")):
        code, err, _, _ = remus("import", log, "--mapping", "g.toml", "--out", out, cwd=logs)
        assert code == 0, err
    with_bom, plain = load_dataset(logs / "bom" / "demo"), load_dataset(logs / "plain" / "demo")
    assert len(plain) == 50 and np.array_equal(with_bom.states, plain.states)


# ----------------------------------------------------------------------------- no data destroyed
def test_export_never_overwrites_its_input_or_its_own_mapping(logs: Path) -> None:
    before = {p.name: sha(p) for p in logs.glob("demo.*")}
    refused("export", "demo.npz", "--format", "csv", "--out", "demo.npz", cwd=logs, match="an input of this command")
    refused("export", "demo.npz", "--format", "mat", "--out", "demo.json", cwd=logs, match="an input of this command")
    refused("export", "demo.npz", "--format", "csv", "--out", "y.toml", cwd=logs,
            match="another file this command writes")
    assert {p.name: sha(p) for p in logs.glob("demo.*")} == before
    assert not (logs / "y.toml").exists()


def test_import_never_overwrites_its_input(logs: Path) -> None:
    (logs / "demo_log.json").write_bytes((logs / "g.csv").read_bytes())  # a CSV with an odd name
    before = sha(logs / "demo_log.json")
    refused("import", "demo_log.json", "--format", "csv", "--mapping", "g.toml", "--name", "demo_log", "--out", ".",
            cwd=logs, match="an input of this command")
    assert sha(logs / "demo_log.json") == before


def test_import_write_error_after_the_out_check_is_one_line(logs: Path) -> None:
    (logs / "w").mkdir(exist_ok=True)
    (logs / "w" / "demo.npz").mkdir(exist_ok=True)  # NAME.npz is a folder
    refused("import", "g.csv", "--mapping", "g.toml", "--out", "w", cwd=logs, match="remus import:")


# ----------------------------------------------------------------------------- concurrent writers
def _writer(folder: str, seed: int, rounds: int, errors: "list[str]") -> None:
    ds = small_dataset(seed)
    for _ in range(rounds):
        try:
            save_dataset(ds, folder)
        except OSError as e:  # the documented error of a save (disk full, permissions)
            errors.append(f"OSError {e}")
        except Exception as e:  # noqa: BLE001 - anything else fails the test
            errors.append(f"{type(e).__name__}: {e}")


def _reader(folder: str, stop: "threading.Event | None", done: "object", known: "dict[int, str]",
            errors: "list[str]") -> int:
    """Load the pair until told to stop; a DatasetError, or arrays that are not the ones of the
    sidecar's writer (a torn pair), is an error."""
    reads = 0
    while True:
        finished = stop.is_set() if stop is not None else done.value  # type: ignore[attr-defined]
        try:
            ds = load_dataset(Path(folder) / "demo")
            if known.get(ds.meta.get("seed")) != hashlib.sha256(ds.states.tobytes()).hexdigest():
                errors.append(f"sidecar of writer {ds.meta.get('seed')} beside another writer's arrays")
        except DatasetError as e:
            errors.append(f"{type(e).__name__}: {e}")
        reads += 1
        if finished:
            return reads


def _process_writer(folder: str, seed: int, rounds: int, queue: "multiprocessing.Queue[list[str]]") -> None:
    errors: list[str] = []
    _writer(folder, seed, rounds, errors)
    queue.put(errors)


def _process_reader(folder: str, done: object, known: "dict[int, str]",
                    queue: "multiprocessing.Queue[list[str]]") -> None:
    errors: list[str] = []
    warnings.simplefilter("error")  # its own process: an "interrupted write" recovery counts as an error too
    try:
        _reader(folder, None, done, known, errors)
    except RuntimeWarning as e:
        errors.append(f"RuntimeWarning: {e}")
    queue.put(errors)


def _concurrent_writers(folder: Path, rounds: int, writers: int = 3) -> None:
    known = {s: hashlib.sha256(small_dataset(s).states.tobytes()).hexdigest() for s in range(writers)}
    save_dataset(small_dataset(0), folder)
    # threads
    errors: list[str] = []
    stop = threading.Event()
    threads = [threading.Thread(target=_writer, args=(str(folder), s, rounds, errors)) for s in range(writers)]
    reader = threading.Thread(target=_reader, args=(str(folder), stop, None, known, errors))
    reader.start()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    stop.set()
    reader.join()
    assert errors == []
    # processes
    ctx = multiprocessing.get_context("fork")
    queue: "multiprocessing.Queue[list[str]]" = ctx.Queue()
    done = ctx.Value("b", 0)
    procs = [ctx.Process(target=_process_writer, args=(str(folder), s, rounds, queue)) for s in range(writers)]
    readers = [ctx.Process(target=_process_reader, args=(str(folder), done, known, queue)) for _ in range(2)]
    for p in readers + procs:
        p.start()
    results = [queue.get(timeout=600) for _ in procs]
    done.value = 1
    results += [queue.get(timeout=60) for _ in readers]
    for p in readers + procs:
        p.join(timeout=60)
        assert p.exitcode == 0
    assert [e for r in results for e in r] == []
    assert load_dataset(folder / "demo").name == "demo"
    assert sorted(p.name for p in folder.iterdir()) == ["demo.json", "demo.npz"]  # no backup or temporary left


def test_concurrent_writers_take_turns(tmp_path: Path) -> None:
    _concurrent_writers(tmp_path, ROUNDS)


@pytest.mark.slow
def test_concurrent_writers_take_turns_long(tmp_path: Path) -> None:
    _concurrent_writers(tmp_path, SLOW_ROUNDS)


def test_study_result_checksum_covers_every_metric() -> None:
    pytest.importorskip("torch")
    from remus_app.units import CHECKSUM, result_checksum

    doc = {"naive": {"all": {"metrics": {"rmse": 0.25, "nlpd": float("inf")}}}, "artefacts": {"a": "00"}}
    doc[CHECKSUM] = result_checksum(doc)
    back = json.loads(json.dumps({**doc, "naive": {"all": {"metrics": {"rmse": 0.25, "nlpd": None}}}}))
    assert result_checksum(back) == doc[CHECKSUM]  # as written: non-finite numbers are null
    back["naive"]["all"]["metrics"]["rmse"] = 0.2
    assert result_checksum(back) != doc[CHECKSUM]


# ----------------------------------------------------------------------------- control collection
def test_control_episodes_are_the_same_whatever_the_chunk() -> None:
    from remus_env.control_data import DEFAULT_RANDOMIZATION, collect_control

    for randomization in (None, DEFAULT_RANDOMIZATION):
        one = collect_control(4, record_seconds=5, seed=3, randomization=randomization, settle_seconds=5, chunk=4)
        for chunk in (1, 3):
            other = collect_control(4, record_seconds=5, seed=3, randomization=randomization, settle_seconds=5,
                                    chunk=chunk)
            for a, b in zip(one, other):
                assert a.name == b.name and np.array_equal(a.states, b.states)
                assert np.array_equal(a.commands, b.commands)
                assert json.dumps(a.meta, sort_keys=True, default=str) == json.dumps(b.meta, sort_keys=True, default=str)


def test_control_episodes_are_simulated_lazily_within_the_budget(monkeypatch: pytest.MonkeyPatch) -> None:
    from remus_env import control_data

    made: list[int] = []
    real = control_data.Remus100VectorEnv

    def counting(*args: object, **kwargs: object) -> object:
        made.append(int(kwargs["num_envs"]))  # type: ignore[call-overload]
        return real(*args, **kwargs)

    monkeypatch.setattr(control_data, "Remus100VectorEnv", counting)
    it = control_data.control_episodes(7, record_seconds=2, settle_seconds=0, chunk=3)
    assert made == [1]  # the arguments checked, nothing simulated yet
    next(it)
    assert made == [1, 3]  # one chunk, not seven vehicles
    assert len(list(it)) == 6 and made == [1, 3, 3, 1]
    monkeypatch.setenv(ENV, "1K")
    with pytest.raises(BudgetError, match="one control episode of 20 samples would need .* shorter --record-seconds"):
        control_data.control_episodes(1, record_seconds=10)


def test_collect_refuses_a_billion_episodes_at_once(tmp_path: Path) -> None:
    refused("collect", "--experiment", "control", "--episodes", "1000000000", "--record-seconds", "10", "--out", "c",
            "--no-plots", "--quiet", cwd=tmp_path, match="episodes must be an integer in 1..100000")
    assert not any((tmp_path / "c").glob("*.npz"))


@pytest.mark.slow
def test_control_collection_memory_does_not_grow_with_episodes(tmp_path: Path) -> None:
    peaks = []
    for episodes in (100, 1500):
        code, err, _, rss = remus("collect", "--experiment", "control", "--episodes", str(episodes),
                                  "--record-seconds", "2", "--out", f"c{episodes}", "--no-plots", "--quiet", cwd=tmp_path)
        assert code == 0, err
        peaks.append(rss)
    print("peak RSS [MB] at 100 and 1500 episodes:", [round(p / 2 ** 20) for p in peaks])
    assert peaks[1] < peaks[0] + 100 * 2 ** 20, [p / 2 ** 20 for p in peaks]


def test_collect_write_error_is_one_line(tmp_path: Path) -> None:
    (tmp_path / "c" / "control_s0_000.npz").mkdir(parents=True)  # a folder where the first file goes
    refused("collect", "--experiment", "control", "--episodes", "1", "--record-seconds", "2", "--out", "c",
            "--no-plots", "--quiet", cwd=tmp_path, match="remus collect:")


# ----------------------------------------------------------------------------- exports, bags, zoo, sweep
def test_csv_export_refuses_channel_names_a_header_cannot_hold(tmp_path: Path) -> None:
    from remus_io.export import export_csv

    rng = np.random.default_rng(0)
    for bad in ("a,b", "a\nb", 'a"b', "a#b", " a", "t"):
        ds = Dataset.from_channels(np.arange(20) * 0.5, rng.normal(size=(20, 2)), rng.normal(size=(20, 1)),
                                   state_names=[bad, "c"], state_units=["m/s", "m/s"], state_roles=["output", "output"],
                                   command_names=["d"], command_units=["rad"], sample_time=0.5, name="x", source="log")
        with pytest.raises(ValueError, match="cannot be a CSV column name"):
            export_csv(ds, tmp_path / "x.csv")
        assert not (tmp_path / "x.csv").exists()


def _zoo(tmp_path: Path, body: str) -> Path:
    p = tmp_path / "ppo.yml"
    p.write_text("Remus100-v0:\n  n_timesteps: 1000\n  policy: MlpPolicy\n" + body)
    return p


@pytest.mark.parametrize("body, match", [
    ("  n_envs: .inf\n", "at Remus100-v0.n_envs is not finite"),
    ("  gamma: .nan\n", "at Remus100-v0.gamma is not finite"),
    ("  learning_rate: .nan\n", "learning_rate is not finite"),
    ("  learning_rate: lin_nan\n", "not a finite number or a linear schedule"),
    ("  batch_size: " + "9" * 30 + "\n", "outside the 64-bit range"),
])
def test_zoo_yaml_numbers_are_bounded(tmp_path: Path, body: str, match: str) -> None:
    pytest.importorskip("yaml")
    from remus_control.zoo import load_zoo_hyperparams

    path = _zoo(tmp_path, body)
    with pytest.raises(ValueError, match=match) as e:
        load_zoo_hyperparams(path, "Remus100-v0")
    assert str(path) in str(e.value)


def test_zoo_yaml_directory_or_binary_names_the_file(tmp_path: Path) -> None:
    pytest.importorskip("yaml")
    from remus_control.zoo import load_zoo_hyperparams

    (tmp_path / "dir.yml").mkdir()
    (tmp_path / "bin.yml").write_bytes(b"\xff\xfe\x00garbage")
    for name in ("dir.yml", "bin.yml"):
        with pytest.raises(ValueError, match=str(tmp_path / name)):
            load_zoo_hyperparams(tmp_path / name, "Remus100-v0")


def test_sweep_space_blames_the_right_key_and_bounds_randint(tmp_path: Path) -> None:
    pytest.importorskip("torch")
    from remus_app.sweep import check_space, load_space

    (tmp_path / "t.json").write_text('{"target": {"value": {"x": 1}}}')
    with pytest.raises(ValueError, match=r"t\.json: target = \{'x': 1\}"):
        load_space(tmp_path / "t.json", "mogp")
    (tmp_path / "r.json").write_text('{"output_lags": {"randint": [1, 9223372036854775808]}}')
    with pytest.raises(ValueError, match="outside the 64-bit range"):
        load_space(tmp_path / "r.json", "mogp")
    with pytest.raises(ValueError, match="randint bounds must be 64-bit integers"):
        check_space("mogp", {"output_lags": {"randint": [1, 2 ** 70]}})
    (tmp_path / "d.json").write_text('{"x": ' + "[" * 100000 + "]" * 100000 + "}")
    with pytest.raises(ValueError, match="nested more than 64 levels"):
        load_space(tmp_path / "d.json", "mogp")


def test_nominal_json_nested_deep_is_one_line(tmp_path: Path) -> None:
    pytest.importorskip("torch")
    from remus_app.cli import nominal_overrides
    from remus_app.requires import UsageError

    (tmp_path / "n.json").write_text('{"Xuu": ' + "[" * 100000 + "]" * 100000 + "}")
    with pytest.raises(UsageError, match="nested more than 64 levels"):
        nominal_overrides(str(tmp_path / "n.json"))
    (tmp_path / "i.json").write_text('{"Xuu": ' + "9" * 400 + "}")
    with pytest.raises(UsageError, match="outside the 64-bit range"):
        nominal_overrides(str(tmp_path / "i.json"))


@pytest.fixture(scope="module")
def bag(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[str]]:
    pytest.importorskip("rosbags")
    from remus_io.bag import mapping_keys, write_bag

    d = tmp_path_factory.mktemp("bag")
    ds = small_dataset()
    return d / "run", mapping_keys(write_bag(ds, d / "run"))


def test_upper_case_mcap_is_read(bag: tuple[Path, list[str]], tmp_path: Path) -> None:
    from remus_io.api import detect_format
    from remus_io.bag import read_bag

    folder, keys = bag
    upper = tmp_path / "RUN.MCAP"
    upper.write_bytes((folder / "run.mcap").read_bytes())
    assert detect_format(upper) == "bag"
    a, b = read_bag(upper, keys), read_bag(folder / "run.mcap", keys)
    assert set(a) == set(b) and all(np.array_equal(a[k].values, b[k].values) for k in a)
    assert list(tmp_path.iterdir()) == [upper]


def test_bag_reader_error_while_iterating_is_a_bag_error(bag: tuple[Path, list[str]],
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    from rosbags.rosbag2 import Reader, ReaderError

    from remus_io.bag import BagError, read_bag

    real = Reader.messages

    def damaged(self: object, *args: object, **kwargs: object) -> object:
        for i, item in enumerate(real(self, *args, **kwargs)):  # type: ignore[arg-type]
            if i == 3:
                raise ReaderError("could not read chunk")
            yield item

    monkeypatch.setattr(Reader, "messages", damaged)
    folder, keys = bag
    with pytest.raises(BagError, match="cannot be read past a point .*ReaderError: could not read chunk"):
        read_bag(folder, keys)


# ----------------------------------------------------------------------------- model files
def test_cholesky_of_an_overflowing_matrix_raises() -> None:
    torch = pytest.importorskip("torch")
    from surrogates.linalg import NonFiniteMatrixError, robust_cholesky

    with pytest.raises(NonFiniteMatrixError, match="not finite"):
        robust_cholesky(torch.eye(3, dtype=torch.float64) * 1e308)
    L, _ = robust_cholesky(torch.eye(3, dtype=torch.float64) * 1e300)
    assert bool(torch.isfinite(L).all())


@pytest.fixture(scope="module")
def greybox(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A tiny trained grey-box model directory and the record it was trained on."""
    pytest.importorskip("torch")
    from remus_env.control_data import collect_control
    from surrogates import registry

    d = tmp_path_factory.mktemp("greybox")
    ds = collect_control(1, record_seconds=100, seed=0)[0]
    npz = ds.save(d)
    model = registry.make("greybox", settings={"restarts": 1, "max_iter": 3, "max_iter_independent": 3})
    model.fit([ds])
    model.save(d / "model")
    return d / "model", npz


def _edited(src: Path, dst: Path, edit: "object") -> Path:
    import shutil

    shutil.copytree(src, dst)
    meta = json.loads((dst / "model.json").read_text())
    edit(meta)  # type: ignore[operator]
    (dst / "model.json").write_text(json.dumps(meta))
    return dst


def test_greybox_partial_nominal_values_are_refused(greybox: tuple[Path, Path], tmp_path: Path) -> None:
    from surrogates import registry
    from surrogates.persistence import ModelFileError

    model_dir, _ = greybox
    bad = _edited(model_dir, tmp_path / "m", lambda m: [m["nominal"]["values"].pop(k) for k in ("Xuu", "Nrr")])
    with pytest.raises(ModelFileError, match="nominal.values lacks 2 parameter.*Nrr, Xuu"):
        registry.load(bad)


def test_greybox_integration_step_is_bounded(greybox: tuple[Path, Path], tmp_path: Path) -> None:
    from surrogates import registry
    from surrogates.persistence import ModelFileError

    model_dir, _ = greybox

    def tiny(meta: dict) -> None:
        meta["config"]["integration_step"] = 1e-7

    t0 = time.perf_counter()
    with pytest.raises(ModelFileError, match="more than 10000 RK4 sub-steps"):
        registry.load(_edited(model_dir, tmp_path / "m", tiny))
    assert time.perf_counter() - t0 < CASE_SECONDS


def test_model_and_record_are_matched_on_units(greybox: tuple[Path, Path], tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    from remus_app.cli import main
    from surrogates import registry
    from surrogates.narx import check_channels
    from surrogates.persistence import ModelFileError

    model_dir, npz = greybox
    record = load_dataset(npz)

    def top_only(meta: dict) -> None:
        meta["units"][0] = "knots"

    with pytest.raises(ModelFileError, match="units and input_units .* are not its scaler's units"):
        registry.load(_edited(model_dir, tmp_path / "a", top_only))

    def knots(meta: dict) -> None:
        meta["units"][0] = meta["scaler"]["units"][0] = "knots"

    model = registry.load(_edited(model_dir, tmp_path / "b", knots))
    with pytest.raises(ValueError, match=r"u \[knots\] vs \[m/s\]"):
        check_channels(record, model.scaler)
    capsys.readouterr()
    assert main(["evaluate", "--model", str(tmp_path / "b"), "--data", str(npz), "--propagation", "naive",
                 "--out", str(tmp_path / "ev")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "u [knots] vs [m/s]" in err[0], err

    def old(meta: dict) -> None:  # a file from before units were stored: the project's default units
        for key in ("units", "input_units"):
            meta.pop(key)
        meta["scaler"].pop("units")

    check_channels(record, registry.load(_edited(model_dir, tmp_path / "c", old)).scaler)


def test_evaluate_write_error_after_the_out_check_is_one_line(greybox: tuple[Path, Path], tmp_path: Path,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    from remus_app.cli import main

    model_dir, npz = greybox
    (tmp_path / "ev" / "metrics.json").mkdir(parents=True)
    capsys.readouterr()
    assert main(["evaluate", "--model", str(model_dir), "--data", str(npz), "--propagation", "naive",
                 "--out", str(tmp_path / "ev")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("remus evaluate:"), err


def test_disk_full_while_importing_is_one_line_and_keeps_the_previous_pair(logs: Path, tmp_path: Path,
                                                                           monkeypatch: pytest.MonkeyPatch,
                                                                           capsys: pytest.CaptureFixture[str]) -> None:
    import errno

    from remus_app.cli import main
    from remus_env import files

    out = tmp_path / "o"
    assert main(["import", str(logs / "g.csv"), "--mapping", str(logs / "g.toml"), "--out", str(out)]) == 0
    before = {p.name: sha(p) for p in out.iterdir()}
    real = files._write_temporary

    def full(path: Path, write: object) -> str:
        if path.suffix == ".json":
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
        return real(path, write)  # type: ignore[arg-type]

    monkeypatch.setattr(files, "_write_temporary", full)
    capsys.readouterr()
    assert main(["import", str(logs / "g.csv"), "--mapping", str(logs / "g.toml"), "--sample-time", "1.0",
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"remus import: {out / 'demo.json'}: No space left on device"], err
    assert {p.name: sha(p) for p in out.iterdir()} == before


def test_train_write_error_after_the_out_check_is_one_line(greybox: tuple[Path, Path], tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    from remus_app.cli import main

    _, npz = greybox
    (tmp_path / "t" / "tensors.pt").mkdir(parents=True)  # a folder where the tensors go
    capsys.readouterr()
    assert main(["train", "--model", "rnn1", "--data", str(npz), "--split", "1", "--out", str(tmp_path / "t"),
                 "--epochs", "1", "--restarts", "1", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("remus train:") and "tensors.pt" in err[0], err
