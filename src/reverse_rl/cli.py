"""The ``rrl`` command.

Each subcommand lives in a module of :mod:`reverse_rl.commands` that exposes
``register(subparsers)``; it adds its parser and sets ``handler`` to a function
of the parsed arguments returning an exit code. Modules are imported without
JAX, so a bad argument is refused in well under a second, before anything is
compiled.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from typing import NoReturn

from reverse_rl.errors import StructureError, UsageError

__all__ = ["EXIT_USAGE", "StructureError", "UsageError", "build_parser", "main"]

COMMAND_MODULES = (
    "reverse_rl.commands.pictures",
    "reverse_rl.commands.train",
    "reverse_rl.commands.reproduce",
)

EXIT_USAGE = 2
"""Exit code of bad input: arguments, structures, configs, checkpoints."""


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (no usage block), exit code 2."""

    def error(self, message: str) -> NoReturn:
        """Print ``prog: error: message`` and exit with code 2."""
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    """The full ``rrl`` parser with every available subcommand."""
    from reverse_rl import __version__

    parser = Parser(prog="rrl", description="Reverse Reinforcement Learning for assembly.")
    parser.add_argument("--version", action="version", version=f"reverse-rl {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:  # a command not built (yet); keep the others usable
                continue
            raise
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``rrl``; returns the exit code (also used by the console script)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.handler(args) or 0)
    except (UsageError, StructureError) as exc:
        print(f"rrl {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    # Run the importable module, not this ``__main__`` copy, so that the commands'
    # ``reverse_rl.cli.UsageError`` is the class ``main`` catches.
    from reverse_rl.cli import main as _main

    sys.exit(_main())
