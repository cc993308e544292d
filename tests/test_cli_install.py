"""The ``remus`` command line as a base install (no torch) and an installed package sees it.

torch is not a base dependency: ``remus --help`` and ``remus collect`` must run without it,
and the commands that learn must say in one line how to install it (exit status 2, no
traceback). The subprocesses below make torch unimportable (``sys.modules["torch"] = None``:
any ``import torch`` raises ImportError), which is what a ``pip install remus100-gym`` without
the ``learn`` extra looks like to the code.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

BLOCK_TORCH = "import sys; sys.modules['torch'] = None; "


def _run(code: str, *, env: "dict[str, str] | None" = None, cwd: "Path | None" = None,
         timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, **(env or {})}, cwd=str(cwd or ROOT))


def _remus_without_torch(argv: list[str], **kw) -> subprocess.CompletedProcess:
    return _run(BLOCK_TORCH + f"from remus_app.cli import main; sys.exit(main({argv!r}))", **kw)


def _one_line_hint(proc: subprocess.CompletedProcess) -> str:
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr + proc.stdout
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    return lines[0]


def test_importing_the_cli_imports_neither_torch_nor_the_models() -> None:
    proc = _run("import json, sys, remus_app.cli, remus_app.collect_cli, remus_app.requires, remus_app.bench; "
                "print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in ('torch', 'surrogates'))))")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout) == []


@pytest.mark.parametrize("argv", [
    ["train", "--model", "mogp", "--data", "x.npz", "--out", "m"],
    ["train", "--help"],
    ["evaluate", "--model", "m", "--data", "x.npz", "--out", "e"],
    ["reproduce", "--out", "r", "--quick"],
    ["bench", "--out", "b", "--quick"],
])
def test_learning_commands_without_torch_print_one_line_install_hint(argv, tmp_path) -> None:
    proc = _remus_without_torch(argv, cwd=tmp_path)
    line = _one_line_hint(proc)
    assert line.startswith(f"remus {argv[0]}: needs torch") and 'pip install "remus100-gym[learn]"' in line
    assert proc.stdout == ""
    assert not any(tmp_path.iterdir())  # nothing written before the check


def test_help_and_collect_run_without_torch(tmp_path) -> None:
    proc = _remus_without_torch(["--help"])
    assert proc.returncode == 0 and "collect" in proc.stdout and "Traceback" not in proc.stderr
    out = tmp_path / "D"
    proc = _run(BLOCK_TORCH + "from remus_app.cli import main; rc = main(" + repr(
        ["collect", "--experiment", "4", "--record-seconds", "60", "--out", str(out), "--quiet"]) + "); "
        "assert not [m for m in sys.modules if m.split('.')[0] == 'surrogates'], 'collect imported surrogates'; "
        "sys.exit(rc)")
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    assert {p.name for p in out.iterdir()} == {"exp4_chirp_ramp_all.npz", "exp4_chirp_ramp_all.json",
                                               "exp4_chirp_ramp_all.png"}


def test_require_names_the_extra_and_reraises_other_import_errors() -> None:
    from remus_app.requires import MissingDependency, hint, require

    assert hint("stable_baselines3", "examples/sb3_surrogate.py") == (
        'examples/sb3_surrogate.py: needs stable-baselines3; install with pip install "remus100-gym[rl]"')
    with pytest.raises(MissingDependency, match=r'remus x: needs no_such_module_here; install with pip install '
                                                r'no_such_module_here'):
        require("no_such_module_here", "remus x")
    assert require("json", "remus x") is json


def test_bench_from_an_installed_package_needs_a_source_checkout(tmp_path) -> None:
    """An installed (non-editable) remus_app has no benchmarks/ beside it: one line, exit 2."""
    site = tmp_path / "site-packages"
    for package in ("remus_env", "surrogates", "remus_io", "remus_app"):  # these sources, whatever else is installed
        shutil.copytree(ROOT / package, site / package, ignore=shutil.ignore_patterns("__pycache__"))
    (site / "benchmarks").mkdir()  # some other distribution's top-level benchmarks/ is not ours
    out = tmp_path / "b"
    proc = _run("import sys, remus_app.cli; assert remus_app.cli.__file__.startswith(" + repr(str(site)) + "); "
                "sys.exit(remus_app.cli.main(" + repr(["bench", "--out", str(out)]) + "))",
                env={"PYTHONPATH": str(site)}, cwd=tmp_path)
    line = _one_line_hint(proc)
    assert line.startswith("remus bench: needs a source checkout")
    assert not out.exists()


def test_bench_checks_out(tmp_path) -> None:
    from remus_app.bench import check_bench
    from remus_app.cli import main
    from remus_app.requires import UsageError

    (tmp_path / "file").write_text("x")
    with pytest.raises(UsageError, match="exists and is not a folder"):
        check_bench(tmp_path / "file")
    assert main(["bench", "--out", str(tmp_path / "file" / "sub")]) == 2
    assert check_bench(tmp_path / "new", ["env"]) == ROOT / "benchmarks" and (tmp_path / "new").is_dir()


def test_train_with_registry_names_and_old_spellings_rejected(tmp_path, capsys) -> None:
    from remus_app.cli import main
    from surrogates.registry import KINDS, load

    data = tmp_path / "data"
    assert main(["collect", "--experiment", "4", "--out", str(data), "--record-seconds", "120", "--quiet",
                 "--no-plots"]) == 0
    npz = str(data / "exp4_chirp_ramp_all.npz")
    capsys.readouterr()
    assert main(["train", "--model", "independent_gp", "--data", npz, "--out", str(tmp_path / "gp"),
                 "--max-iter", "3", "--quiet"]) == 0
    assert "independent_gp trained on" in capsys.readouterr().out
    assert load(tmp_path / "gp").kind == "independent_gp"
    for old in ("independent-gp", "mogp-pitc", "mogp-fitc"):
        assert main(["train", "--model", old, "--data", npz, "--out", str(tmp_path / "x")]) == 2
        err = capsys.readouterr().err
        assert err.startswith("remus train: ") and len(err.strip().splitlines()) == 1
        assert f"invalid choice: {old!r}" in err and all(repr(k) in err for k in KINDS)
    # an option the kind has no setting for is refused, not ignored
    assert main(["train", "--model", "independent_gp", "--data", npz, "--out", str(tmp_path / "y"),
                 "--epochs", "3"]) == 2
    assert capsys.readouterr().err.startswith("remus train: --epochs does not apply to independent_gp")
    assert not (tmp_path / "y").exists()


def test_train_help_lists_the_registry_kinds(capsys) -> None:
    from remus_app.cli import main
    from surrogates.registry import KINDS

    with pytest.raises(SystemExit) as e:
        main(["train", "--help"])
    assert e.value.code == 0
    assert ", ".join(KINDS) in " ".join(capsys.readouterr().out.split())


def test_packaging_declares_four_typed_packages_and_one_version() -> None:
    from importlib.metadata import version

    import remus_env
    import surrogates

    tomllib = pytest.importorskip("tomllib")  # Python >= 3.11
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    packages = project["tool"]["setuptools"]["packages"]
    assert packages == ["remus_env", "surrogates", "remus_io", "remus_control", "remus_app"]
    for name in packages:
        assert (ROOT / name / "py.typed").is_file()
        assert project["tool"]["setuptools"]["package-data"][name] == ["py.typed"]
    assert project["project"]["scripts"]["remus"] == "remus_app.cli:main"
    assert "torch" not in " ".join(project["project"]["dependencies"])
    assert remus_env.__version__ == surrogates.__version__ == version("remus100-gym") == project["project"]["version"]


def test_python_dash_m_remus_app() -> None:
    proc = subprocess.run([sys.executable, "-m", "remus_app", "--version"], capture_output=True, text=True,
                          cwd=str(ROOT), timeout=120)
    assert proc.returncode == 0 and proc.stdout.strip().startswith("remus100-gym ")
