"""Where one update of a ``rrl reproduce`` program spends its time, piece by piece.

For the first trainer of a preset's program (``--only`` picks it by experiment name,
all its seeds vmapped as in ``rrl reproduce``), each piece is jitted, compiled and
called on the same inputs: ``rollout`` (one rollout of every environment), ``update``
(GAE and every minibatch step of the learner's update on that rollout), ``evaluation``
(one greedy episode, what each update evaluates) and ``whole`` (the trainer's own
update, all of it; for Reverse RL it also holds the reversal and the second learner).
For PPO, ``networks`` is the update's arithmetic floor: the actor's and critic's own
forward and backward passes on as many minibatches of the rollout as the update takes,
one after another, and nothing else (no distribution, loss, clipping, optimizer, GAE or
shuffling); ``update`` minus ``networks`` is what the learner adds around them.
Reported per call: the best of ``--repeats`` in this process's CPU seconds, which
other jobs on a shared machine inflate far less than wall seconds, with compile
seconds and the jaxpr's equation count::

    python benchmarks/update_profile.py --preset paper --only ppo-5
    python benchmarks/update_profile.py --preset fast --only ppo-10
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable
from typing import Any

import reverse_rl  # noqa: F401  (the safe XLA flag before any JAX import)


def timed(fn: Callable[..., Any], args: tuple[Any, ...], repeats: int) -> tuple[Any, dict]:
    """``fn`` jitted and compiled for ``args``, then called ``repeats`` times: its output,
    the compilation's wall seconds (``compile_s``), a call's best CPU seconds (``cpu_s``)
    and the FLOPs XLA counts in the compiled program (``flops``, NaN where it has none)."""
    import jax

    start = time.perf_counter()
    program = jax.jit(fn).lower(*args).compile()
    compiled = time.perf_counter() - start
    out = jax.block_until_ready(program(*args))
    best = float("inf")
    for _ in range(repeats):
        start = time.process_time()
        out = jax.block_until_ready(program(*args))
        best = min(best, time.process_time() - start)
    cost = program.cost_analysis()
    cost = (cost[0] if isinstance(cost, list) else cost) or {}
    return out, {"cpu_s": best, "compile_s": compiled, "flops": float(cost.get("flops", "nan"))}


def profile(name: str, fn: Callable[..., Any], args: tuple[Any, ...], repeats: int) -> Any:
    """Compile ``vmap(fn)`` for ``args``, call it ``repeats`` times, print the best."""
    import jax

    batched = jax.vmap(fn)
    eqns = len(jax.make_jaxpr(batched)(*args).eqns)
    out, row = timed(batched, args, repeats)
    print(f"{name:>10}: {row['cpu_s'] * 1e3:9.1f} ms cpu per call, compile "
          f"{row['compile_s']:5.1f} s, {eqns} jaxpr equations", flush=True)  # fmt: skip
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="paper", choices=["fast", "paper"])
    parser.add_argument("--only", default="ppo-5", help="an experiment of Table 1, by name")
    parser.add_argument("--seeds", type=int, default=8)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--core", type=int, default=0, help="the core to pin to (-1: none)")
    args = parser.parse_args(argv)
    if args.seeds < 1 or args.repeats < 1:
        parser.error("--seeds and --repeats must be at least 1")
    from pathlib import Path

    from reverse_rl.studies.table1 import Table1, seed_values

    jobs = Table1(args.preset, seed_values(args.seeds)).jobs(Path("."))
    experiments = {job.name: job for job in jobs}
    if args.only not in experiments:
        parser.error(f"--only {args.only}: choose one of {', '.join(experiments)}")
    if args.core >= 0 and hasattr(os, "sched_setaffinity"):
        cores = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cores[args.core % len(cores)]})
    import jax

    from reverse_rl.agents.networks import forward
    from reverse_rl.agents.ppo import PPOTrainer
    from reverse_rl.agents.rollout import collect_rollout
    from reverse_rl.env.wrappers import AutoReset
    from reverse_rl.evaluation import run_episode
    from reverse_rl.experiments import driver
    from reverse_rl.experiments.factory import build_trainer

    exp = experiments[args.only]
    trainer = build_trainer(exp.config, max_bricks=exp.max_bricks)
    batched, runner = driver.start_runs([trainer], exp.seeds)
    print(f"{exp.name} ({args.preset} preset), {len(exp.seeds)} seeds vmapped:", flush=True)
    if isinstance(trainer, PPOTrainer):
        learner, cfg = trainer.learner, trainer.config

        def rollout(t: Any, r: Any) -> Any:
            return collect_rollout(r.learner.params, r.env_state, r.obs, r.key,
                                   AutoReset(t.env), t.env_params, learner.network,
                                   learner.head, cfg.num_steps)[2]  # fmt: skip

        def update(r: Any, traj: Any) -> Any:
            batch = learner.own_batch(r.learner.params, traj)
            return learner.update(r.learner, batch, r.key)

        def evaluation(t: Any, r: Any) -> Any:
            return run_episode(t.env, t.env_params, learner.policy(r.learner.params), r.key)

        def networks(r: Any, traj: Any) -> Any:
            features = traj.features.reshape(-1, traj.features.shape[-1])
            per_epoch = features.shape[0] // cfg.minibatch_size
            batches = features[: per_epoch * cfg.minibatch_size].reshape(
                per_epoch, cfg.minibatch_size, -1
            )

            def total(params: Any, x: Any) -> Any:
                logits, value = forward(learner.network, params, x)
                return logits.sum() + value.sum()

            def step(params: Any, x: Any) -> tuple[Any, None]:
                # Each step's parameters depend on the last step's gradient, as in the
                # update, so that XLA cannot run the minibatches side by side.
                grad = jax.grad(total)(params, x)
                return jax.tree.map(lambda p, g: p - 1e-9 * g, params, grad), None

            def epoch(params: Any, _: Any) -> tuple[Any, None]:
                return jax.lax.scan(step, params, batches)[0], None

            return jax.lax.scan(epoch, r.learner.params, None, length=cfg.update_epochs)[0]

        traj = profile("rollout", rollout, (batched, runner), args.repeats)
        profile("update", update, (runner, traj), args.repeats)
        profile("networks", networks, (runner, traj), args.repeats)
        profile("evaluation", evaluation, (batched, runner), args.repeats)
    profile("whole", lambda t, r: t.update(r), (batched, runner), args.repeats)
    return 0


if __name__ == "__main__":
    sys.exit(main())
