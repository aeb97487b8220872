"""``rrl sweep``: a grid of training runs on Ray (options:
:class:`~reverse_rl.experiments.config.SweepConfig`), one study of the study core."""

from __future__ import annotations

from collections.abc import Sequence

from reverse_rl.errors import UsageError
from reverse_rl.experiments.config import SweepConfig


def sweep_command(cfg: SweepConfig, argv: Sequence[str] = ()) -> int:
    """Check the spec and options, then run the sweep; exit code 1 when a cell failed."""
    from reverse_rl.studies import sweep

    if cfg.cpus is not None and cfg.cpus < 1:
        raise UsageError(f"--cpus must be at least 1, got {cfg.cpus}")
    if cfg.cpus is not None and cfg.address is not None:
        raise UsageError("--cpus sizes a local Ray; a cluster (--address) has its own")
    out = cfg.folder
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} exists and is not a folder")
    spec = sweep.load_spec(cfg.spec)  # every cell checked before Ray or JAX start
    from reverse_rl.studies.execute import Execution, default_cache_dir
    from reverse_rl.studies.study import run_study

    how = Execution(cache_dir=default_cache_dir() if cfg.cache else None,
                    address=cfg.address or "local", cpus=cfg.cpus)  # fmt: skip
    meta = run_study(sweep.Sweep(spec), out, how, argv=["rrl", *argv])
    return 1 if meta["failed"] else 0
