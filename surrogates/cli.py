"""``remus``: the project's command line.

    remus collect --experiment 1..8|all --out DIR [--seed S] [--mode open|closed]
                  [--record-seconds T] [--sample-time DT]
    remus collect --list

Each sub-command explains itself with ``--help``. torch is only imported by the commands that
need it, so ``remus --help`` is instant.
"""

from __future__ import annotations

import argparse
import sys

from remus_env import __version__
from remus_env.cli import add_collect_parser


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="remus",
        description="REMUS 100 simulator, identification datasets and learned surrogates.",
    )
    parser.add_argument("--version", action="version", version=f"remus100-gym {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    add_collect_parser(sub)
    return parser


def main(argv: "list[str] | None" = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
