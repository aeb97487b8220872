"""``rrl train``: train into a run folder.

The options are :class:`~reverse_rl.experiments.config.TrainConfig`; the
command line is laid over the preset's config (or, with ``--resume``, the run's
saved one): see :func:`~reverse_rl.experiments.config.command_line_base`.
"""

from __future__ import annotations

from collections.abc import Sequence

from reverse_rl.experiments.config import TrainConfig, resolve


def train_command(cfg: TrainConfig, argv: Sequence[str]) -> int:
    """Train (or resume) the run of ``cfg``; ``argv`` is recorded in its ``config.json``."""
    cfg = resolve(cfg)  # every option and the structure checked before JAX is imported
    from reverse_rl.experiments import runs

    return runs.train(cfg, command=["rrl", *argv])
