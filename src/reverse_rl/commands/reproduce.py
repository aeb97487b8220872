"""``rrl reproduce``: the paper's Table 1 and Figure 3 beside the published numbers."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from reverse_rl.cli import UsageError

TARGETS = ("all", "table1", "figure3", "updates")
PRESETS = ("fast", "paper")


def register(subparsers: Any) -> None:
    """Add the ``reproduce`` subcommand."""
    p = subparsers.add_parser(
        "reproduce",
        help="reproduce the paper's Table 1 and Figure 3",
        description="Train direct PPO and Reverse RL (corrected and as published) on the "
        "5- and 10-brick structures, every seed, and write Table 1 (CSV, Markdown, JSON) and "
        "Figure 3 (PNG, PDF) beside the paper's numbers. Finished experiments on disk are "
        "reused; results made with other settings are never overwritten without --force.",
    )
    add = p.add_argument
    add(
        "what",
        nargs="?",
        choices=TARGETS,
        default="all",
        help="all (Table 1 and the figures, the default), table1, figure3, or updates (corrected "
        "RRL with each assembly update: ppo, awr, bc)",
    )
    add(
        "--preset",
        choices=PRESETS,
        default="fast",
        help="fast: our quick setup (default); paper: the paper's exact setup",
    )
    add(
        "--seeds",
        type=int,
        default=8,
        metavar="N",
        help="seeds per experiment: 100, 200, ... (default: 8, as the paper)",
    )
    add(
        "--out",
        metavar="DIR",
        help="results folder (default: results/<preset>, results/smoke-<preset>)",
    )
    add(
        "--smoke",
        action="store_true",
        help="tiny budgets: exercises the pipeline, results are meaningless",
    )
    add(
        "--force",
        action="store_true",
        help="replace experiments on disk that were made with other settings",
    )
    add(
        "--workers",
        type=int,
        default=2,
        metavar="K",
        help="worker processes, one core each (default: 2)",
    )
    add(
        "--no-cache", action="store_true", help="do not keep compiled programs on disk between runs"
    )
    add(
        "--progress",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="progress bar (default: on a terminal)",
    )
    p.set_defaults(handler=reproduce_command)


def reproduce_command(args: argparse.Namespace) -> int:
    """Validate the arguments, then run the reproduction."""
    if args.seeds < 1:
        raise UsageError(f"--seeds must be at least 1, got {args.seeds}")
    if args.workers < 1:
        raise UsageError(f"--workers must be at least 1, got {args.workers}")
    default = f"results/smoke-{args.preset}" if args.smoke else f"results/{args.preset}"
    out = Path(args.out or default)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} exists and is not a folder")
    from reverse_rl.experiments.reproduce import ResultsConflict, reproduce

    progress = sys.stderr.isatty() if args.progress is None else args.progress
    try:
        reproduce(
            what=args.what,
            preset=args.preset,
            seeds=args.seeds,
            out=out,
            smoke=args.smoke,
            force=args.force,
            workers=args.workers,
            cache=not args.no_cache,
            progress=progress,
            argv=sys.argv,
        )
    except ResultsConflict as exc:
        raise UsageError(str(exc)) from None
    return 0
