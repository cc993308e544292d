"""Reliability of every input and output path: bounded memory and time, no command that destroys
data, one line (never a traceback) for every malformed input.

Each command-line case runs ``remus`` in a subprocess and asserts its exit status, its one-line
message and its resources: wall time at most :data:`CASE_SECONDS` and peak resident memory
(``ru_maxrss`` of that child, from :func:`os.wait4`) at most :data:`CASE_BYTES`. The library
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


def remus(*args: str, cwd: Path, env: "dict[str, str] | None" = None) -> tuple[int, str, float, int]:
    """Run ``remus ARGS`` in ``cwd``: (exit status, stderr, wall seconds, peak RSS bytes)."""
    environ = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg", **(env or {})}
    err = cwd / ".stderr"
    t0 = time.perf_counter()
    with open(err, "wb") as e, open(os.devnull, "wb") as o:
        proc = subprocess.Popen([sys.executable, "-m", "remus_app", *args], cwd=cwd, env=environ, stdout=o, stderr=e)
        try:
            _, status, usage = os.wait4(proc.pid, 0)
        finally:
            proc.returncode = 0  # reaped by wait4
    seconds = time.perf_counter() - t0
    return os.waitstatus_to_exitcode(status), err.read_text(), seconds, usage.ru_maxrss * 1024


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
    from remus_io.matlab import read_mat

    t0 = time.perf_counter()
    series = read_mat(tmp_path / "big.mat", keys=["u"])
    assert set(series) == {"u"} and time.perf_counter() - t0 < 2.0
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


# ----------------------------------------------------------------------------- documents
def test_documents_are_bounded() -> None:
    deep = "[" * 100000 + "]" * 100000
    with pytest.raises(ValueError, match="nested more than 64 levels"):
        load_json(deep, "f.json")
    with pytest.raises(ValueError, match="nested more than 64 levels"):
        load_json("[" * 100 + "]" * 100, "f.json")
    with pytest.raises(ValueError, match="outside the 64-bit range"):
        load_json('{"a": ' + "9" * 400 + "}", "f.json")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_json('{"a": NaN}', "f.json")
    with pytest.raises(ValueError, match="at a.b is not finite"):
        load_json('{"a": {"b": 1e999}}', "f.json")
    with pytest.raises(ValueError, match="at x is outside the 64-bit range"):
        load_toml("x = " + "9" * 40, "f.toml")
    with pytest.raises(ValueError, match="nested more than 64 levels"):
        load_toml("x = " + "[" * 5000 + "]" * 5000, "f.toml")
    assert load_json('\ufeff{"a": [1, 2.5, "x"]}', "f.json") == {"a": [1, 2.5, "x"]}
    with pytest.raises(KeyError, match="at k"):  # the caller's error class
        check_document({"k": float("nan")}, "doc", KeyError)  # type: ignore[arg-type]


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


def _reader(folder: str, stop: "threading.Event | None", done: "object", known: "set[str]",
            errors: "list[str]") -> int:
    reads = 0
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an "interrupted write" recovery would be a torn pair seen
        while True:
            finished = stop.is_set() if stop is not None else done.value  # type: ignore[attr-defined]
            try:
                ds = load_dataset(Path(folder) / "demo")
                if hashlib.sha256(ds.states.tobytes()).hexdigest() not in known:
                    errors.append("read a dataset no writer wrote")
            except (DatasetError, RuntimeWarning) as e:
                errors.append(f"{type(e).__name__}: {e}")
            reads += 1
            if finished:
                return reads


def _process_writer(folder: str, seed: int, rounds: int, queue: "multiprocessing.Queue[list[str]]") -> None:
    errors: list[str] = []
    _writer(folder, seed, rounds, errors)
    queue.put(errors)


def _process_reader(folder: str, done: object, known: "set[str]", queue: "multiprocessing.Queue[list[str]]") -> None:
    errors: list[str] = []
    _reader(folder, None, done, known, errors)
    queue.put(errors)


def _concurrent_writers(folder: Path, rounds: int, writers: int = 3) -> None:
    known = {hashlib.sha256(small_dataset(s).states.tobytes()).hexdigest() for s in range(writers)}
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
