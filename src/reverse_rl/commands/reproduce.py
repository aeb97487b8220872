"""``rrl reproduce``: the paper's Table 1 and Figure 3 beside the published numbers
(options: :class:`~reverse_rl.experiments.config.ReproduceConfig`)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from reverse_rl.errors import UsageError
from reverse_rl.experiments.config import ReproduceConfig


def reproduce_command(cfg: ReproduceConfig, argv: Sequence[str] = ()) -> int:
    """Check the options, then run the reproduction into ``cfg.folder``."""
    if cfg.seeds is not None and cfg.seeds < 1:
        raise UsageError(f"--seeds must be at least 1, got {cfg.seeds}")
    if cfg.workers < 1:
        raise UsageError(f"--workers must be at least 1, got {cfg.workers}")
    out = cfg.folder
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} exists and is not a folder")
    progress = not cfg.quiet and cfg.progress is not False
    if cfg.policy is not None:
        if cfg.what != "scaling":
            raise UsageError("--policy is an option of rrl reproduce scaling")
        model = Path(cfg.policy) / "models" / "last" / "assembly.msgpack"
        if not model.is_file():
            raise UsageError(f"--policy {cfg.policy}: no assembly policy (looked for {model})")
    if cfg.what == "irreversible":
        from reverse_rl.experiments.irreversible import irreversible
        from reverse_rl.experiments.reproduce import default_cache_dir, seed_values

        irreversible(preset=cfg.preset, seeds=seed_values(cfg.seeds or 8), out=out,
                     smoke=cfg.smoke, force=cfg.force, workers=cfg.workers,
                     cache_dir=default_cache_dir() if cfg.cache else None,
                     argv=["rrl", *argv])  # fmt: skip
        return 0
    if cfg.what == "scaling":
        from reverse_rl.experiments.scaling import SEEDS, scaling

        scaling(preset=cfg.preset, seeds=cfg.seeds or SEEDS, out=out, smoke=cfg.smoke,
                force=cfg.force, workers=cfg.workers, cache=cfg.cache, progress=progress,
                policy=None if cfg.policy is None else Path(cfg.policy),
                argv=["rrl", *argv])  # fmt: skip
        return 0
    from reverse_rl.experiments.reproduce import reproduce

    reproduce(
        what=cfg.what,
        preset=cfg.preset,
        seeds=cfg.seeds or 8,
        out=out,
        smoke=cfg.smoke,
        force=cfg.force,
        workers=cfg.workers,
        cache=cfg.cache,
        progress=progress,
        argv=["rrl", *argv],
    )
    return 0
