"""The one place where a config becomes a trainer: ``rrl train`` and ``rrl reproduce`` both
build theirs here, so a run and an experiment of the same config train the same program."""

from __future__ import annotations

from typing import Any

from reverse_rl.errors import UsageError
from reverse_rl.experiments import presets
from reverse_rl.experiments.config import TrainConfig, resolve
from reverse_rl.structures import load


def build_trainer(cfg: TrainConfig, max_bricks: int | None = None) -> Any:
    """The trainer of ``cfg`` (resolved here if it is not yet), before anything compiles.

    ``max_bricks`` pads the environment to that many bricks (the structure's own
    size when None), so structures of different sizes can share one program.
    Direct PPO learns ``cfg.direction``; Reverse RL learns disassembly and, from
    its reversed experience, assembly. Raises :class:`UsageError` in one line
    for a config the learners refuse.
    """
    cfg = resolve(cfg)
    assert cfg.ppo is not None and cfg.rules is not None and cfg.mask is not None  # resolved
    structure = load(cfg.structure, rules=cfg.rules)
    from reverse_rl.env import make

    direction = "disassembly" if cfg.algo == "rrl" else cfg.direction
    try:
        if cfg.structures is not None:
            env, env_params = _distribution(cfg, direction, max_bricks)
        else:
            env, env_params = make(
                direction, structure, rules=cfg.rules, mask=cfg.mask, max_bricks=max_bricks,
                max_steps=cfg.max_steps, reward_mode=cfg.reward_mode, slip=cfg.slip,
                drag=cfg.drag, goal_in_obs=cfg.ppo.network != "mlp",
            )  # fmt: skip
        if cfg.algo == "rrl":
            import dataclasses

            from reverse_rl.agents.reverse import make_rrl_train

            rrl = presets.rrl_config(cfg.preset, cfg.reversal, cfg.ppo, cfg.assembly_update,
                                     cfg.assembly_head, cfg.side_channel)  # fmt: skip
            rrl = dataclasses.replace(rrl, repairs=bool(cfg.repairs))
            if cfg.finetune:
                from reverse_rl.agents.finetune import make_finetune_train

                rrl = dataclasses.replace(rrl, finetune=cfg.finetune,
                                          finetune_reversed=cfg.finetune_reversed)  # fmt: skip
                return make_finetune_train(rrl, env, env_params)
            return make_rrl_train(rrl, env, env_params)
        from reverse_rl.agents.ppo import make_train

        return make_train(cfg.ppo, env, env_params)
    except ValueError as exc:  # the learners' and the environment's checks, one line each
        if isinstance(exc, UsageError):
            raise
        raise UsageError(str(exc)) from None


def _distribution(cfg: TrainConfig, direction: str, max_bricks: int | None) -> tuple[Any, Any]:
    """The goal-conditioned environment and the bank of ``cfg.structures``."""
    from reverse_rl.distributions import parse
    from reverse_rl.env import make_env
    from reverse_rl.env.bank import make_bank

    assert cfg.rules is not None and cfg.mask is not None  # resolved
    dist = parse(cfg.structures or "", rules=cfg.rules)
    size = dist.max_bricks if max_bricks is None else max_bricks
    env = make_env(direction, size, rules=cfg.rules, mask=cfg.mask, goal_in_obs=True)
    bank = make_bank(dist.structures, size, cfg.max_steps, cfg.reward_mode, cfg.slip, cfg.drag)
    return env, bank
