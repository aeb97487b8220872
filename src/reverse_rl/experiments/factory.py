"""The one place where a config becomes a trainer: ``rrl train`` and the studies both
build theirs here, so a run and a study's job of the same config train the same program."""

from __future__ import annotations

from typing import Any

from reverse_rl.agents.config import RRLConfig
from reverse_rl.errors import UsageError
from reverse_rl.experiments.config import TrainConfig
from reverse_rl.structures import Structure
from reverse_rl.world import World


def make_env(
    direction: str, world: World, max_bricks: int | None = None, goal_in_obs: bool = False,
    structure: Structure | None = None,
) -> tuple[Any, Any]:  # fmt: skip
    """The environment of ``direction`` in ``world`` and its parameters, in whichever world
    ``world.kind`` names (the brick world's observation with the goal where asked);
    ``structure``, where given, instead of the one the world names (a saved run's goal)."""
    if world.kind == "gripper":
        from reverse_rl.gripper import from_world as gripper_world

        return gripper_world(direction, world, max_bricks=max_bricks, structure=structure)
    from reverse_rl.env import from_world

    return from_world(direction, world, max_bricks=max_bricks, goal_in_obs=goal_in_obs,
                      structure=structure)  # fmt: skip


def build_trainer(cfg: TrainConfig, max_bricks: int | None = None) -> Any:
    """The trainer of the resolved ``cfg``
    (:func:`~reverse_rl.experiments.resolve.train_config`), before anything compiles.

    ``max_bricks`` pads the environment to that many bricks (the structure's own
    size when None), so structures of different sizes can share one program.
    Direct PPO and SAC learn ``cfg.direction``; Reverse RL learns disassembly and, from
    its reversed experience, assembly. Raises :class:`UsageError` in one line
    for a config the learners refuse.
    """
    learner = cfg.sac if cfg.algo == "sac" else cfg.ppo
    if learner is None or cfg.world.rules is None or (cfg.algo == "rrl" and cfg.rrl is None):
        raise ValueError("build_trainer needs a resolved config (resolve.train_config)")
    try:
        if cfg.algo == "sac":
            assert cfg.sac is not None
            from reverse_rl.agents.sac import make_sac_train

            return make_sac_train(cfg.sac, *make_env(cfg.trained_on, cfg.world, max_bricks))
        assert cfg.ppo is not None
        env, env_params = make_env(cfg.trained_on, cfg.world, max_bricks,
                                   goal_in_obs=cfg.ppo.network != "mlp")  # fmt: skip
        if cfg.rrl is not None:
            rrl = RRLConfig.of(cfg.rrl, cfg.ppo)
            if rrl.assembly_update == "sac":
                assert cfg.sac is not None
                from reverse_rl.agents.rrl.offpolicy import make_offpolicy_rrl_train

                return make_offpolicy_rrl_train(rrl, cfg.sac, env, env_params)
            if rrl.finetune:
                from reverse_rl.agents.rrl.finetune import make_finetune_train

                return make_finetune_train(rrl, env, env_params)
            from reverse_rl.agents.rrl.trainer import make_rrl_train

            return make_rrl_train(rrl, env, env_params)
        from reverse_rl.agents.ppo import make_train

        return make_train(cfg.ppo, env, env_params)
    except ValueError as exc:  # the learners' and the environment's checks, one line each
        if isinstance(exc, UsageError):
            raise
        raise UsageError(str(exc)) from None
