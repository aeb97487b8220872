"""``rrl train``: train into a run folder.

The options are :class:`~reverse_rl.experiments.config.TrainConfig`. The command line
is parsed once; the options it names are laid over the preset's config for the world
(or, with ``--resume``, the run's saved one) by
:func:`~reverse_rl.experiments.resolve.train_config`, once.
"""

from __future__ import annotations

from collections.abc import Sequence

from reverse_rl.experiments.config import TrainConfig
from reverse_rl.experiments.resolve import expand_aliases, given_paths, train_config, value_at


def train_command(parsed: TrainConfig, argv: Sequence[str]) -> int:
    """Train (or resume) the run that the options of ``argv`` (``train`` and its options,
    as parsed into ``parsed``) describe; ``argv`` is recorded in its ``config.json``."""
    given = given_paths(expand_aliases(argv[1:]))
    # Every option and the structure are checked before JAX is imported.
    cfg = train_config({path: value_at(parsed, path) for path in given})
    from reverse_rl.experiments import runs

    return runs.train(cfg, command=["rrl", *argv])
