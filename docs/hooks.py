"""MkDocs hook: one API reference page per public module of the five packages, generated at
build time (so a module added, moved or split needs no edit here), and ``api/index.md``, the
list of them. A module is public when no part of its dotted name starts with ``_``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from mkdocs.structure.files import File, Files

PACKAGES = ("remus_env", "surrogates", "remus_io", "remus_control", "remus_app")
TITLES = {"remus_env": "the simulator, its envs, tasks and datasets",
          "surrogates": "the learned models, free runs, metrics and the surrogate env",
          "remus_io": "import and export of your vehicle's logs",
          "remus_control": "planners, MPC, autopilots and RL adapters",
          "remus_app": "the remus command line, the study and the benchmarks"}


def _modules(root: Path, package: str) -> list[str]:
    names = []
    for path in sorted((root / package).rglob("*.py")):
        parts = path.relative_to(root).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        if any(p.startswith("_") for p in parts) or parts[-1] == "__main__":
            continue
        names.append(".".join(parts))
    return names


def on_files(files: Files, config: Any) -> Files:
    """Add ``api/<module>.md`` (``::: module``) for every public module and ``api/index.md``."""
    root = Path(config["config_file_path"]).parent
    index = ["# API reference", "",
             "Every public module of the five packages, rendered from its docstrings.", ""]
    for package in PACKAGES:
        modules = _modules(root, package)
        index += [f"## `{package}`: {TITLES[package]}", ""]
        for name in modules:
            files.append(File.generated(config, f"api/{name}.md", content=f"::: {name}\n"))
            index.append(f"- [`{name}`]({name}.md)")
        index.append("")
    files.append(File.generated(config, "api/index.md", content="\n".join(index)))
    return files
