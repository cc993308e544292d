"""The package layout's rules, checked on the source: no import circles (function-level imports
included), layers import only downwards, no probing of models outside the registry, no
branching on a kind's family above the model layer, no edits of the import path, scripts that import
only installed packages, tests that import no other test file, every document reference inside
the repository, release files present."""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("remus_env", "surrogates", "remus_io", "remus_control", "remus_app")
#: a package may import only the ones before it
LAYERS = {"remus_env": 0, "surrogates": 1, "remus_io": 1, "remus_control": 2, "remus_app": 3}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def package_modules() -> dict[str, Path]:
    return {module_name(p): p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))}


def imports_of(name: str, path: Path, known: set[str]) -> set[str]:
    """Project modules imported anywhere in the file (module level and inside functions)."""
    tree = ast.parse(path.read_text(), str(path))
    is_pkg = path.name == "__init__.py"
    base = name.split(".") if is_pkg else name.split(".")[:-1]
    found: set[str] = set()
    for node in ast.walk(tree):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                stem = ".".join(base[: len(base) - node.level + 1] + ([node.module] if node.module else []))
            else:
                stem = node.module or ""
            subs = [f"{stem}.{a.name}" for a in node.names]
            # `from pkg import submodule` imports the submodule; `from pkg import name` the package
            targets = subs + ([stem] if not all(t in known for t in subs) else [])
        for t in targets:
            while t and t not in known:  # `from pkg import submodule` or an attribute of a module
                t = t.rpartition(".")[0]
            if t and t != name:
                found.add(t)
    return found


def import_graph() -> dict[str, set[str]]:
    mods = package_modules()
    known = set(mods)
    return {name: imports_of(name, path, known) for name, path in mods.items()}


def test_there_are_no_import_circles() -> None:
    graph = import_graph()
    cycles: list[list[str]] = []
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n: str) -> None:
        state[n] = 1
        stack.append(n)
        for m in sorted(graph.get(n, ())):
            if m.startswith(tuple(f"{p}." for p in PACKAGES)) or m in PACKAGES:
                if state.get(m) == 1:
                    cycles.append(stack[stack.index(m):] + [m])
                elif m not in state:
                    visit(m)
        stack.pop()
        state[n] = 2

    for n in sorted(graph):
        if n not in state:
            visit(n)
    assert not cycles, "import circles: " + "; ".join(" -> ".join(c) for c in cycles)


def test_layers_import_only_downwards() -> None:
    bad = []
    for name, deps in import_graph().items():
        layer = LAYERS[name.split(".")[0]]
        for d in deps:
            if LAYERS[d.split(".")[0]] > layer:
                bad.append(f"{name} imports {d}")
    assert not bad, bad


def test_no_module_probes_a_model_outside_the_registry() -> None:
    probe = re.compile(r"\b(hasattr|getattr)\(\s*(self\.)?(model|m|net|surrogate)\b")
    hits = [f"{p.relative_to(ROOT)}:{i}: {line.strip()}"
            for p in package_modules().values() if p.name != "registry.py"
            for i, line in enumerate(p.read_text().splitlines(), 1) if probe.search(line)]
    assert not hits, hits


#: the scripts: run as ``python DIR/NAME.py``, importing only the installed packages
SCRIPT_DIRS = ("benchmarks", "studies", "examples")
#: what a test may import from ``tests/``
TEST_SHARED = {"conftest", "helpers"}


def tracked_python() -> list[Path]:
    out = subprocess.run(["git", "ls-files", "*.py"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    return [ROOT / f for f in out.split() if (ROOT / f).is_file()]


def imported_names(path: Path) -> set[str]:
    """Top-level module names a file imports (absolute imports, anywhere in it)."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
            names.add(node.module.split(".")[0])
    return names


#: an edit of the import path (written in pieces so that this file does not match it)
EDITS_PATH = re.compile(r"\bsys\." r"path\b|syspath" r"_prepend")


def test_nothing_edits_the_import_path() -> None:
    """No file of the repository puts a folder on the import path by hand: the packages are
    installed, the scripts import only them, the tests share ``tests/helpers.py``."""
    hits = [f"{p.relative_to(ROOT)}:{i}" for p in tracked_python()
            for i, line in enumerate(p.read_text().splitlines(), 1) if EDITS_PATH.search(line)]
    assert not hits, hits


def test_scripts_import_only_installed_packages() -> None:
    """A benchmark, study or example imports no other script and nothing under ``tests/``."""
    scripts = {p.stem for d in SCRIPT_DIRS for p in (ROOT / d).glob("*.py")}
    tests = {p.stem for p in (ROOT / "tests").glob("*.py")}
    bad = [f"{p.relative_to(ROOT)} imports {n}" for d in SCRIPT_DIRS for p in sorted((ROOT / d).glob("*.py"))
           for n in sorted(imported_names(p) & (scripts | tests))]
    assert not bad, bad


def test_tests_import_no_other_test_file() -> None:
    """Shared fixtures live in ``conftest.py``, shared helpers in ``helpers.py``; a test file
    imports neither another test file nor a script (it loads a script from its path)."""
    local = {p.stem for p in (ROOT / "tests").glob("*.py")} - TEST_SHARED
    scripts = {p.stem for d in SCRIPT_DIRS for p in (ROOT / d).glob("*.py")}
    bad = [f"tests/{p.name} imports {n}" for p in sorted((ROOT / "tests").glob("*.py"))
           for n in sorted(imported_names(p) & (local | scripts | set(SCRIPT_DIRS)))]
    assert not bad, bad


def test_app_layers_never_branch_on_a_kinds_family() -> None:
    """What a kind can do is asked of the kind (its registry fields) or the model, never read off
    its family: nothing above the model layer looks at ``.family``."""
    places = [p for pkg in ("remus_app", "remus_control") for p in (ROOT / pkg).rglob("*.py")]
    places += [p for d in SCRIPT_DIRS for p in (ROOT / d).glob("*.py")]
    hits = [f"{p.relative_to(ROOT)}:{i}: {line.strip()}" for p in places
            for i, line in enumerate(p.read_text().splitlines(), 1) if re.search(r"\.family\b", line)]
    assert not hits, hits


def test_every_document_reference_is_inside_the_repository() -> None:
    files = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    # written in two pieces so that this file does not match the pattern it looks for
    pattern = re.compile(r"refer" r"ence/[A-Za-z0-9_-]+\.md|DES" r"IGN\.md")
    hits = []
    for f in files:
        path = ROOT / f
        if path.suffix in {".png", ".npz", ".pt"} or not path.is_file():
            continue
        for i, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
            if pattern.search(line):
                hits.append(f"{f}:{i}")
    assert not hits, hits
    # the project's own pages, docs/<page>.md; deeper paths (docs/guide/...) are other projects' docs
    cited = {m for f in files if f.endswith((".py", ".md"))
             for m in re.findall(r"(?<![\w/.])docs/[A-Za-z0-9_-]+\.md", (ROOT / f).read_text(errors="replace"))}
    missing = sorted(c for c in cited if not (ROOT / c).is_file())
    assert not missing, missing


def test_release_files_exist() -> None:
    for name in ("LICENSE", "CITATION.cff", "CHANGELOG.md", "remus_env/py.typed", "surrogates/py.typed",
                 "remus_io/py.typed", "remus_control/py.typed", "remus_app/py.typed"):
        assert (ROOT / name).is_file(), name
    assert "MIT" in (ROOT / "LICENSE").read_text()


def test_the_version_has_one_source() -> None:
    from importlib.metadata import version

    import remus_env
    import surrogates

    assert remus_env.__version__ == surrogates.__version__ == version("remus100-gym")


@pytest.mark.parametrize("env_id", ["remus_env:Remus100-v0"])
def test_module_qualified_id_makes_the_env_in_a_fresh_interpreter(env_id: str) -> None:
    """``gym.make("remus_env:Remus100-v0")`` (the form RLlib, rl-zoo and CleanRL use) imports the
    package itself: checked in a fresh interpreter where nothing was imported before."""
    code = (f"import gymnasium as gym; env = gym.make({env_id!r}); obs, _ = env.reset(seed=0); "
            "print(env.spec.id, obs.shape)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["Remus100-v0", "(12,)"]
    assert gym.spec("Remus100-v0").entry_point == "remus_env.env:Remus100Env"
