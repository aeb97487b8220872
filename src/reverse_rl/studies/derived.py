"""What a program can compute from its trained policies besides their evaluations, each
written as a job folder of its own (:attr:`reverse_rl.studies.job.Job.derived`).

``plan``: the inverted plan of each Reverse RL run, one successful disassembly of its
trained disassembly policy reversed and replayed open-loop in the assembly world: the
brick world's of :mod:`reverse_rl.agents.plan`, any other world's through its reversal
(:mod:`reverse_rl.studies.motion_plan`).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from typing import Any

__all__ = ["DERIVED", "plan_outputs"]


def plan_outputs(trainers: Any, runner: Any, seeds: Sequence[int], jobs: int) -> Any:
    """The inverted plan of every run of a program (batched ``[B]``, ``jobs`` jobs of
    ``seeds`` each): ``({"plan/found": [B, 1]}, its open-loop evaluation [B, episodes])``.
    Its keys are the seeds' plus one, apart from the training's."""
    import jax
    import numpy as np

    from reverse_rl.experiments.driver import seed_keys
    from reverse_rl.reversal.bricks import BrickReversal

    if isinstance(trainers.reversal, BrickReversal):
        one = _brick_plan
    else:
        # The episode limit is a traced number: the scan runs the longest of the batch.
        one = functools.partial(_motion_plan, length=int(np.max(trainers.env_params.max_steps)))
    keys = seed_keys([s + 1 for _ in range(jobs) for s in seeds])
    found, stats = jax.device_get(jax.jit(jax.vmap(one))(trainers, runner.disassembly.params, keys))
    return {"plan/found": np.asarray(found)[:, None].astype(float)}, stats


def _brick_plan(trainer: Any, params: Any, key: Any) -> Any:
    """The brick world's plan of one run: ``(found, its evaluation)``."""
    import jax

    from reverse_rl.agents.plan import disassembly_plan, evaluate_plan

    plan_key, eval_key = jax.random.split(key)
    policy = trainer.learner("disassembly").policy(params)
    plan = disassembly_plan(trainer.disassembly_env, trainer.assembly_env,
                            trainer.env_params, policy, plan_key,
                            length=4 * trainer.disassembly_env.max_bricks)  # fmt: skip
    stats = evaluate_plan(trainer.assembly_env, trainer.env_params, plan, eval_key,
                          trainer.config.eval_episodes)  # fmt: skip
    return plan.found, stats


def _motion_plan(trainer: Any, params: Any, key: Any, length: int) -> Any:
    """Any other world's plan of one run, through its reversal, from episodes of at most
    ``length`` steps: ``(found, its evaluation)``."""
    import jax

    from reverse_rl.studies.motion_plan import evaluate_plan, reversed_plan

    plan_key, eval_key = jax.random.split(key)
    policy = trainer.learner("disassembly").policy(params)
    plan = reversed_plan(trainer.reversal, trainer.env_params, policy, plan_key, length)
    stats = evaluate_plan(trainer.assembly_env, trainer.env_params, plan, eval_key,
                          trainer.config.eval_episodes)  # fmt: skip
    return plan.found, stats


DERIVED: dict[str, Callable[[Any, Any, Sequence[int], int], Any]] = {"plan": plan_outputs}
"""The derived outputs by name."""
