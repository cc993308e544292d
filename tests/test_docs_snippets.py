"""Every Python and shell block of README.md and docs/*.md runs, as a reader would run it.

Why a small extractor of our own rather than pytest-examples or doctest: the pages mix shell
and Python blocks that depend on each other in order (a ``remus collect`` block writes the data
the next Python block loads, a TOML block is the mapping file the next shell block imports), and
they share one working folder. doctest runs only ``>>>`` sessions, and pytest-examples runs each
Python block alone and has no shell blocks. The rules (also in ``docs/contributing.md``):

- A block fenced ```python (or ``py``) is run with ``exec`` in one namespace per page; ```bash,
  ``sh`` and ``console`` blocks (``$ `` prompts) are run with ``bash -euo pipefail``. Blocks run
  in page order, in one working folder per page, with the ``remus`` command on the ``PATH`` and
  this checkout first on ``PYTHONPATH``.
- Set-up lines are hidden, not left out: an HTML comment ``<!-- setup: ... -->`` just before a
  block holds code (in the block's language) that runs before it and is not shown.
- ``<!-- file: NAME -->`` before a block (TOML, JSON, ...) writes it to ``NAME`` in the working
  folder, so the next block can use it.
- ``<!-- doc-test: install -->`` marks an install block: it is not run (it would change the
  environment); instead every extra it names must exist in ``pyproject.toml``.
- Everything else must not be ``python``/``bash``: output, pseudo-code and maths are ```text
  (or ``json``, ``toml``, ...), and a fence without a language is an error.

README.md runs first, in a fresh clone of this repository (``git clone`` of the checkout; an
empty folder when the tree is not a git checkout) with nothing collected or trained: its quick
start is the path a new user takes, literally. The other pages run after it in the same folder,
so they may use the data and models the README made (``data/``, ``models/``, ``paper/``).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

try:
    import tomllib
except ImportError:  # Python 3.10
    import tomli as tomllib  # type: ignore[no-redef]

ROOT = Path(__file__).resolve().parent.parent
#: the pages whose blocks run; README.md first (the quick start from a fresh clone)
PAGES = ["README.md", *sorted(str(p.relative_to(ROOT)) for p in (ROOT / "docs").rglob("*.md")
                              if "results" not in p.relative_to(ROOT / "docs").parts)]
RUNNABLE = {"python": "python", "py": "python", "bash": "bash", "sh": "bash", "console": "console"}
FENCE = re.compile(r"^(?P<indent>[ \t]*)(?P<fence>```+|~~~+)[ \t]*(?P<lang>[^\s`{]*)[^\n]*$")
MARKER = re.compile(r"<!--\s*(?P<kind>setup|file|doc-test)\s*:\s*(?P<body>.*?)\s*-->", re.S)


@dataclass
class Block:
    """One fenced block of a page."""

    page: str
    line: int  # 1-based line of the opening fence
    lang: str
    code: str
    marker: "tuple[str, str] | None"  # (kind, body) of the comment just before it


def blocks(page: str) -> list[Block]:
    """The fenced blocks of ``page`` with the marker comment that precedes each."""
    text = (ROOT / page).read_text(encoding="utf-8")
    lines = text.splitlines()
    out: list[Block] = []
    i = 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        fence, indent = m["fence"], len(m["indent"])
        j = i + 1
        while j < len(lines) and not lines[j].strip().startswith(fence):
            j += 1
        code = "\n".join(line[indent:] if line[:indent].strip() == "" else line for line in lines[i + 1:j])
        before = "\n".join(lines[:i]).rstrip()
        marker = None
        if before.endswith("-->"):
            start = before.rfind("<!--")
            found = MARKER.fullmatch(before[start:])
            if found:
                marker = (found["kind"], found["body"])
        out.append(Block(page, i + 1, m["lang"].lower(), code + "\n", marker))
        i = j + 1
    return out


def _extras() -> set[str]:
    with open(ROOT / "pyproject.toml", "rb") as f:
        return set(tomllib.load(f)["project"]["optional-dependencies"])


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    env["PATH"] = os.pathsep.join([str(Path(sys.executable).parent), env.get("PATH", "")])
    env.setdefault("MPLBACKEND", "Agg")
    return env


def _script(page_blocks: list[Block]) -> str:
    """A Python program that runs the page's blocks in order (see the module docstring)."""
    steps: list[str] = []
    for b in page_blocks:
        kind = RUNNABLE.get(b.lang)
        if b.marker and b.marker[0] == "file":
            steps.append(f"write({b.marker[1]!r}, {b.code!r})")
            continue
        if kind is None or (b.marker and b.marker[0] == "doc-test"):
            continue
        code = b.code
        if kind == "console":
            code = "\n".join(line[2:] for line in code.splitlines() if line.startswith("$ ")) + "\n"
            kind = "bash"
        if b.marker and b.marker[0] == "setup":
            code = b.marker[1] + "\n" + code
        steps.append(f"run({kind!r}, {code!r}, {f'{b.page}:{b.line}'!r})")
    return RUNNER + "\n".join(steps) + "\n"


RUNNER = '''
import subprocess, sys, time
from pathlib import Path
NS = {"__name__": "__docs__"}
def write(name, text):
    Path(name).parent.mkdir(parents=True, exist_ok=True)
    Path(name).write_text(text)
def run(kind, code, where):
    t = time.perf_counter()
    print(f"--- {where} ({kind})", flush=True)
    if kind == "python":
        exec(compile(code, where, "exec"), NS)
    else:
        r = subprocess.run(["bash", "-euo", "pipefail", "-c", code])
        if r.returncode:
            sys.exit(f"{where}: the shell block exited with status {r.returncode}")
    print(f"--- {where}: {time.perf_counter() - t:.1f} s", flush=True)
'''


def _run_page(page: str, cwd: Path) -> float:
    script = _script(blocks(page))
    start = time.perf_counter()
    r = subprocess.run([sys.executable, "-c", script], cwd=cwd, env=_env(), capture_output=True, text=True,
                       timeout=600)
    wall = time.perf_counter() - start
    assert r.returncode == 0, f"{page}:\n{r.stdout[-4000:]}\n{r.stderr[-6000:]}"
    print(f"{page}: {wall:.1f} s;", "; ".join(line[4:] for line in r.stdout.splitlines()
                                            if line.startswith("--- ") and line.endswith(" s")))
    return wall


@pytest.fixture(scope="session")
def clone(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A fresh clone of this checkout in which README.md has run (the other pages run there too)."""
    where = tmp_path_factory.mktemp("docs") / "remus100-gym"
    if (ROOT / ".git").exists() and shutil.which("git"):
        subprocess.run(["git", "clone", "--quiet", str(ROOT), str(where)], check=True)
    else:
        where.mkdir()
    _run_page("README.md", where)
    return where


# ----------------------------------------------------------------------------- the rules


def test_the_extractor_reads_blocks_markers_and_languages(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    page = tmp_path / "page.md"
    page.write_text("text\n\n<!-- setup: x = 1 -->\n```python\nprint(x)\n```\n\n- item\n\n  ```bash\n  echo hi\n  ```\n"
                    "\n<!-- file: a.toml -->\n```toml\nk = 1\n```\n```text\nout\n```\n")
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    got = blocks("page.md")
    assert [(b.lang, b.code, b.marker) for b in got] == [
        ("python", "print(x)\n", ("setup", "x = 1")), ("bash", "echo hi\n", None),
        ("toml", "k = 1\n", ("file", "a.toml")), ("text", "out\n", None)]
    script = _script(got)
    assert "x = 1\\nprint(x)" in script and "write('a.toml'" in script and "'out" not in script


def test_a_failing_block_fails_the_page(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "bad.md").write_text("```bash\nfalse\n```\n")
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    with pytest.raises(AssertionError, match="exited with status 1"):
        _run_page("bad.md", tmp_path)


@pytest.mark.parametrize("page", PAGES)
def test_every_fence_has_a_language(page: str) -> None:
    bare = [b.line for b in blocks(page) if not b.lang]
    assert not bare, f"{page}: fences without a language at lines {bare} (use text for output and maths)"


@pytest.mark.parametrize("page", PAGES)
def test_install_blocks_name_only_existing_extras(page: str) -> None:
    extras = _extras()
    for b in blocks(page):
        if b.marker == ("doc-test", "install"):
            named = {e.strip() for group in re.findall(r"\.\[([^\]]+)\]", b.code) for e in group.split(",")}
            assert named and named <= extras, f"{page}:{b.line}: extras {sorted(named - extras)} not in pyproject.toml"


def test_the_readme_names_every_extra() -> None:
    install = [b for b in blocks("README.md") if b.marker == ("doc-test", "install")]
    named = {e for b in install for e in re.findall(r"\.\[([a-z]+)\]", b.code)}
    assert named == _extras()


# ----------------------------------------------------------------------------- the pages run


def test_readme_runs_from_a_fresh_clone(clone: Path) -> None:
    """The README's quick start and every other block, in order, in a fresh clone."""
    assert (clone / "models" / "greybox" / "model.json").exists()


@pytest.mark.parametrize("page", [p for p in PAGES if p != "README.md"
                                  and any(RUNNABLE.get(b.lang) for b in blocks(p))])
def test_page_runs(page: str, clone: Path, record_property: Any) -> None:
    record_property("seconds", _run_page(page, clone))
