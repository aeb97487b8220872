"""``rrl reproduce``: the paper's Table 1 and Figure 3 beside the published numbers, and
the studies beyond it (options: :class:`~reverse_rl.experiments.config.ReproduceConfig`).
Each target is one study of :mod:`reverse_rl.studies`, run by its one executor."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from reverse_rl.errors import UsageError
from reverse_rl.experiments.config import ReproduceConfig


def study_of(cfg: ReproduceConfig) -> Any:
    """The study that ``rrl reproduce <what>`` runs."""
    from reverse_rl.studies.table1 import seed_values

    if cfg.what == "irreversible":
        from reverse_rl.studies.irreversible import Irreversible

        return Irreversible(cfg.preset, seed_values(cfg.seeds or 8), cfg.smoke)
    if cfg.what == "scaling":
        from reverse_rl.studies.scaling import SEEDS, Scaling

        policy = None if cfg.policy is None else Path(cfg.policy)
        return Scaling(cfg.preset, seed_values(cfg.seeds or SEEDS), smoke=cfg.smoke,
                       policy=policy)  # fmt: skip
    if cfg.what == "motion":
        from reverse_rl.studies.motion import SIZES, Motion

        known = sorted(s.bricks for s in SIZES)
        unknown = [n for n in cfg.sizes if n not in known]
        if unknown:
            raise UsageError(f"--sizes {unknown[0]}: motion's structures have {known} bricks")
        sizes = tuple(s for s in SIZES if not cfg.sizes or s.bricks in cfg.sizes)
        return Motion(cfg.preset, seed_values(cfg.seeds or 8), cfg.smoke, sizes=sizes)
    from reverse_rl.studies.table1 import Table1

    return Table1(cfg.preset, seed_values(cfg.seeds or 8), cfg.smoke, cfg.what)


def reproduce_command(cfg: ReproduceConfig, argv: Sequence[str] = ()) -> int:
    """Check the options, then run the study into ``cfg.folder``."""
    if cfg.seeds is not None and cfg.seeds < 1:
        raise UsageError(f"--seeds must be at least 1, got {cfg.seeds}")
    if cfg.workers < 1:
        raise UsageError(f"--workers must be at least 1, got {cfg.workers}")
    out = cfg.folder
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} exists and is not a folder")
    if cfg.sizes and cfg.what != "motion":
        raise UsageError("--sizes is an option of rrl reproduce motion")
    if cfg.policy is not None:
        if cfg.what != "scaling":
            raise UsageError("--policy is an option of rrl reproduce scaling")
        model = Path(cfg.policy) / "models" / "last" / "assembly.msgpack"
        if not model.is_file():
            raise UsageError(f"--policy {cfg.policy}: no assembly policy (looked for {model})")
    from reverse_rl.studies.execute import Execution, default_cache_dir
    from reverse_rl.studies.study import run_study

    study = study_of(cfg)  # every job's config resolved and checked before JAX starts
    how = Execution(
        workers=cfg.workers, cache_dir=default_cache_dir() if cfg.cache else None,
        progress=not cfg.quiet and cfg.progress is not False, force=cfg.force,
        address=cfg.address,
    )  # fmt: skip
    meta = run_study(study, out, how, argv=["rrl", *argv])
    return 1 if meta["failed"] else 0
