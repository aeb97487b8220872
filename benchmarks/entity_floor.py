"""Where an update of the entity network's learners goes, and the arithmetic under it.

For one of the two commands the speed targets name (``slip``: the slip done-command,
corrected Reverse RL then PPO fine-tuning with the auxiliary reversed update;
``distribution``: the goal-conditioned default on ``random:5-16``), the trainer is built
from that ``rrl train`` command line, all its seeds vmapped as the command runs them,
and each piece of one update is compiled and called on the same inputs (CPU seconds of
this process, best of ``--repeats``, pinned to one core, compilation apart):

- ``whole`` pieces: the trainer's own update (for ``slip`` each of its two phases);
- for ``slip``'s fine-tuning phase, its parts: the assembly learner's rollout, PPO's
  update on it, the reversal of the last disassembly rollout and the auxiliary update on it;
- ``networks``: each learner's forward and backward pass on one minibatch of real
  observations (from a rollout), its FLOPs (XLA's cost analysis) and FLOP rate, and how
  many such passes one update takes (epochs times minibatches; every seed at once, vmapped
  as the update runs them): their product is the part of an update that is the network's
  arithmetic alone;
- ``matmul``: one large float32 matmul (2048 x 2048 x 2048), this core's FLOP rate
  where the shapes do not hold it back, and ``dense``: a chain of the network's own dense
  layers (``tanh(x @ w)``, ``x`` ``[512 N, 32]``, ``w`` ``[32, 32]``, N its tokens), the
  rate its matrix shapes allow::

    python benchmarks/entity_floor.py slip --out benchmarks/results/entity_floor_slip.json
    python benchmarks/entity_floor.py distribution
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable
from typing import Any

import reverse_rl  # noqa: F401  (the safe XLA flag before any JAX import)
from update_profile import timed

COMMANDS = {
    "slip": ["--algo", "rrl", "--structure", "10", "--rules", "physical", "--slip", "0.2",
             "--finetune", "50000", "--preset", "fast"],
    "distribution": ["--algo", "rrl", "--structures", "random:5-16", "--preset", "fast"],
}  # fmt: skip
"""Each command's ``rrl train`` options (``--seeds`` is the script's)."""


def network_pass(learner: Any, params: Any, features: Any, actions: Any, repeats: int) -> dict:
    """One minibatch's forward and backward pass of ``learner``'s network for every seed,
    vmapped as the update runs it (``params`` ``[S]``, ``features`` ``[S, B, F]``: the
    first ``minibatch_size`` samples of each); with the autoregressive head the logits
    along the taken action only, as its losses compute them (``losses.action_terms``)."""
    import jax
    import jax.numpy as jnp

    from reverse_rl.agents.heads import AutoregressiveHead

    network = learner.network
    along = network.along_action and type(learner.head) is AutoregressiveHead
    size = learner.config.minibatch_size
    x, a = features[:, :size], actions[:, :size]

    def total(p: Any, x: Any, a: Any) -> Any:
        out = network.apply(p, x, a) if along else network.apply(p, x)
        return sum(jnp.sum(o) for o in out)

    _, row = timed(jax.vmap(jax.grad(total)), (params, x, a), repeats)
    flops = row["flops"]
    return {**rounded(row), "samples": size * x.shape[0], "mflop": round(flops / 1e6),
            "gflop_per_s": round(flops / row["cpu_s"] / 1e9, 1)}  # fmt: skip


def rounded(row: dict) -> dict:
    """A piece's seconds as the JSON keeps them: CPU to the millisecond, compile to 0.1 s."""
    return {"cpu_s": round(row["cpu_s"], 3), "compile_s": round(row["compile_s"], 1)}


def matmul_rate(repeats: int) -> float:
    """GFLOP/s of one 2048^3 float32 matmul on this core."""
    import jax.numpy as jnp

    x = jnp.ones((2048, 2048), jnp.float32)
    _, row = timed(lambda a: a @ a, (x,), repeats)
    return round(2 * 2048**3 / row["cpu_s"] / 1e9, 1)


def dense_rate(rows: int, width: int, repeats: int, layers: int = 100) -> float:
    """GFLOP/s of ``layers`` dense layers ``tanh(x @ w)`` one after another, ``x``
    ``[rows, width]``, ``w`` ``[width, width]`` (the matmul's FLOPs only)."""
    import jax
    import jax.numpy as jnp

    x = jnp.full((rows, width), 0.1, jnp.float32)
    w = jnp.eye(width, dtype=jnp.float32)

    def chain(x: jax.Array, w: jax.Array) -> jax.Array:
        return jax.lax.fori_loop(0, layers, lambda _, h: jnp.tanh(h @ w), x)

    _, row = timed(chain, (x, w), repeats)
    return round(2 * rows * width * width * layers / row["cpu_s"] / 1e9, 1)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("command", choices=sorted(COMMANDS))
    parser.add_argument("--seeds", type=int, default=8)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--core", type=int, default=0, help="the core to pin to (-1: none)")
    parser.add_argument("--out", default=None, help="also write the rows to this JSON file")
    args = parser.parse_args(argv)
    if args.seeds < 1 or args.repeats < 1:
        parser.error("--seeds and --repeats must be at least 1")
    if args.core >= 0 and hasattr(os, "sched_setaffinity"):
        cores = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cores[args.core % len(cores)]})
    import dataclasses

    import jax
    import jax.numpy as jnp

    from reverse_rl.agents.rollout import collect_rollout
    from reverse_rl.agents.rrl.finetune import FinetuneTrainer
    from reverse_rl.agents.rrl.trainer import assembly_loss
    from reverse_rl.cli import parse
    from reverse_rl.env.rules import GOAL_FEATURES
    from reverse_rl.env.wrappers import AutoReset
    from reverse_rl.experiments import driver
    from reverse_rl.experiments.factory import build_trainer
    from reverse_rl.experiments.resolve import (
        expand_aliases,
        given_paths,
        train_config,
        value_at,
    )

    options = ["train", *COMMANDS[args.command], "--seeds", str(args.seeds)]
    _, parsed = parse(options)
    given = given_paths(expand_aliases(options[1:]))
    trainer = build_trainer(train_config({path: value_at(parsed, path) for path in given}))
    batched, runner = driver.start_runs([trainer], list(range(args.seeds)))
    print(f"rrl train {' '.join(options[1:])}: {type(trainer).__name__}", flush=True)
    rows: dict[str, Any] = {}

    def piece(name: str, fn: Callable[..., Any], *inputs: Any, repeats: int = args.repeats) -> Any:
        out, row = timed(jax.vmap(fn), inputs, repeats)
        rows[name] = rounded(row)
        print(f"{name:>18}: {rows[name]['cpu_s']:7.2f} s cpu, compile {rows[name]['compile_s']} s",
              flush=True)  # fmt: skip
        return out

    learners = {d: trainer.learner(d) for d in ("disassembly", "assembly")}
    ppo = trainer.config.ppo
    rollout = piece("disassembly rollout", lambda t, r: collect_rollout(
        r.disassembly.params, r.env_state, r.obs, r.key, AutoReset(t.disassembly_env),
        t.env_params, learners["disassembly"].network, learners["disassembly"].head,
        ppo.num_steps)[2], batched, runner)  # fmt: skip
    keys = jax.random.split(jax.random.key(1), args.seeds)
    aux = piece("reversal", lambda t, r, k, traj: t.assembly_batch(
        traj, r, k, jnp.zeros(3, jnp.int32))[0], batched, runner, keys, rollout)  # fmt: skip
    # Each learner's gradient steps an update: epochs times the minibatches of its batch.
    per_epoch = {"disassembly": ppo.batch_size, "assembly": aux.weight.shape[1]}
    passes = {d: learners[d].config.update_epochs * n // learners[d].config.minibatch_size
              for d, n in per_epoch.items()}  # fmt: skip
    if isinstance(trainer, FinetuneTrainer):
        after, _ = piece("reverse phase", lambda t, r: t.reverse_phase(r), batched, runner)
        piece("finetune phase", lambda t, r: t.finetune_phase(r), batched, after)
        own = piece("own rollout", lambda t, r: collect_rollout(
            r.assembly.params, r.acting.env_state, r.acting.obs, r.key,
            AutoReset(t.assembly_env), t.training_params, learners["assembly"].network,
            learners["assembly"].head, ppo.num_steps)[2], batched, after)  # fmt: skip
        asm = learners["assembly"]
        piece("PPO update", lambda r, traj: asm.update(
            r.assembly, asm.own_batch(r.assembly.params, traj), r.key), after, own)  # fmt: skip
        piece("auxiliary update", lambda r, b, k: asm.update(
            r.assembly, b, k, assembly_loss(trainer.config)), after, aux, keys)  # fmt: skip
        # Fine-tuning: PPO on its own rollout, then the auxiliary update on the reversed one.
        passes["fine-tuning"] = passes["disassembly"] + passes["assembly"]
    else:
        piece("whole update", lambda t, r: t.update(r), batched, runner)
    features = rollout.features.reshape(args.seeds, -1, rollout.features.shape[-1])
    actions = rollout.action.reshape(args.seeds, -1, 3)
    networks = {}
    for direction, learner in learners.items():
        params = trainer.states(runner)[direction].params
        # Many repeats: one pass takes a fraction of a second, and a shared machine jitters.
        row = network_pass(learner, params, features, actions, max(args.repeats, 10))
        networks[direction] = {**row, "passes_per_update": passes[direction]}
        print(f"{direction:>18} network: {row['cpu_s'] * 1e3:.0f} ms cpu a minibatch of "
              f"{row['samples']} ({args.seeds} seeds), {row['mflop']} MFLOP, "
              f"{row['gflop_per_s']} GFLOP/s, {passes[direction]} an update",
              flush=True)  # fmt: skip
    rows["networks"] = networks
    rows["matmul_gflop_per_s"] = matmul_rate(max(args.repeats, 5))
    tokens = features.shape[-1] // GOAL_FEATURES
    rows["dense_gflop_per_s"] = dense_rate(ppo.minibatch_size * tokens, 32, max(args.repeats, 5))
    print(f"matmul 2048^3: {rows['matmul_gflop_per_s']} GFLOP/s; dense layers "
          f"[{ppo.minibatch_size * tokens}, 32] x [32, 32]: {rows['dense_gflop_per_s']} GFLOP/s",
          flush=True)  # fmt: skip
    if "fine-tuning" in passes:  # all of them the assembly learner's network
        rows["fine-tuning_passes_per_update"] = passes["fine-tuning"]
    if args.out:
        from program_timing import write_summary

        write_summary(args.out, "entity_floor.py", argv, trainer=type(trainer).__name__,
                      seeds=args.seeds, steps_per_update=ppo.batch_size * args.seeds,
                      config=dataclasses.asdict(trainer.config.ppo), rows=rows)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
