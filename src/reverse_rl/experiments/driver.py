"""The training driver: batches of runs trained by one compiled program.

A batch is ``B`` runs side by side, trained through the
:class:`~reverse_rl.agents.trainer.Trainer` interface alone. It is driven in
one of two ways:

- in chunks (``rrl train``): the seeds of one run share one trainer;
  :func:`run_chunk` trains every seed for a number of updates with one jitted,
  vmapped ``lax.scan`` and keeps, per seed and direction, the best policy that
  the updates' own evaluations found; :func:`final_evaluations` evaluates the
  finished run. Every update is a pure function of the runner, and every chunk
  of a given length runs through the same compiled program (a shorter last
  chunk skips its extra steps with a ``lax.cond``), so where a run is cut into
  chunks, or interrupted and resumed, never changes its result.
- to the end in one go (``rrl reproduce``): the trainers of several
  experiments, one per seed, are stacked along a leading axis
  (:func:`start_runs`), so runs that differ only in the traced part of their
  trainer (the structure, say) share the program; :func:`run_to_end` trains
  and evaluates them with the trainers' own batched-run function.

The ``<direction>/eval/*`` metrics of an update evaluate the policy that collected its
rollout (the parameters before that update), which is what the best policies
are chosen by.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from reverse_rl.agents.trainer import batch_trainer, compile_batched, stack_trainers, trace_once
from reverse_rl.evaluation import EpisodeStats

__all__ = [
    "Best",
    "final_evaluations",
    "initial_best",
    "policies_of",
    "reported_eval",
    "run_chunk",
    "run_to_end",
    "seed_keys",
    "start_runs",
    "with_final",
]


def seed_keys(seeds: Sequence[int]) -> jax.Array:
    """One PRNG key per seed value: ``[len(seeds)]``."""
    return jnp.stack([jax.random.key(s) for s in seeds])


def _host(tree: Any) -> Any:
    return jax.tree.map(np.asarray, jax.device_get(tree))


# --------------------------------------------------------------------------------------------
# In one go: stacked trainers, all updates, the final evaluations
# --------------------------------------------------------------------------------------------


def start_runs(trainers: Sequence[Any], seeds: Sequence[int]) -> tuple[Any, Any]:
    """The batch of runs of ``trainers`` (one static configuration), each for every seed:
    the stacked trainers and their initial runners, ``[len(trainers) * len(seeds)]``,
    trainer-major."""
    stacked = stack_trainers([batch_trainer(t, len(seeds)) for t in trainers])
    stacked = jax.tree.map(lambda x: x.reshape((-1, *x.shape[2:])), stacked)
    keys = seed_keys([s for _ in trainers for s in seeds])
    return stacked, trainers[0].init_many(stacked, keys)


def run_to_end(
    trainers: Any,
    runner: Any,
    num_updates: int,
    report: Callable[[int, float], None] | None = None,
    times: dict[str, float] | None = None,
) -> tuple[Any, dict[str, np.ndarray], dict[str, EpisodeStats]]:
    """Every update of every run of :func:`start_runs` and the final evaluations, in one
    compiled program; returns the runners, the metrics ``[B, updates]`` and the
    evaluations by direction ``[B, eval_episodes]``, on the host.

    With ``report``, the program also calls ``report(update, eval_return)`` on the
    host after every update of every run (``update`` counts from 1; ``eval_return``
    is :func:`reported_eval` of that update's metrics), so progress can be shown while
    it runs. The updates are the same either way. The program is compiled ahead of
    time, so ``times``, if given, receives the seconds spent compiling (``compile``)
    apart from those spent running (``run``)."""
    start = time.perf_counter()
    if report is None:
        program = compile_batched(trainers, runner, num_updates)
    else:
        program = _run_reporting.lower(trainers, runner, num_updates, report).compile()
    compiled = time.perf_counter()
    runner, metrics, finals = jax.block_until_ready(program(trainers, runner))
    if times is not None:
        times.update(compile=compiled - start, run=time.perf_counter() - compiled)
    return runner, _host(metrics), _host(finals)


def reported_eval(metrics: Mapping[str, jax.Array]) -> jax.Array:
    """The evaluation a progress line shows: assembly's normalized return where there
    are two policies, else the only one's; NaN where there is none."""
    for name in ("assembly/eval/return_normalized", "disassembly/eval/return_normalized"):
        if name in metrics:
            return metrics[name].astype(jnp.float32)
    return jnp.float32(jnp.nan)


def _run_reporting_impl(
    trainers: Any, runners: Any, num_updates: int, report: Callable[[int, float], None]
) -> tuple[Any, dict[str, jax.Array], dict[str, EpisodeStats]]:
    def one(trainer: Any, runner: Any) -> tuple[Any, dict[str, jax.Array], Any]:
        def body(runner: Any, i: jax.Array) -> tuple[Any, dict[str, jax.Array]]:
            runner, metrics = trainer.update_at(runner, i)
            # Under vmap the host hears every run's update on its own.
            jax.debug.callback(report, i + 1, reported_eval(metrics))
            return runner, metrics

        runner, metrics = jax.lax.scan(body, runner, jnp.arange(num_updates, dtype=jnp.int32))
        return runner, metrics, trainer.final_evaluations(runner)

    return jax.vmap(one)(trainers, runners)  # type: ignore[no-any-return]


_run_reporting = jax.jit(_run_reporting_impl, static_argnums=(2, 3))


# --------------------------------------------------------------------------------------------
# In chunks: one shared trainer, the best policies kept
# --------------------------------------------------------------------------------------------


@struct.dataclass
class Best:
    """The best evaluated policy of each seed, by direction (leading axis ``[S]``)."""

    params: dict[str, Any]
    """Policy parameters."""
    score: dict[str, jax.Array]
    """float32 [S]: their ``eval/return_normalized`` (-inf before any evaluation)."""
    update: dict[str, jax.Array]
    """int32 [S]: updates they had had."""


def policies_of(trainer: Any, runner: Any) -> dict[str, Any]:
    """The policy parameters of runners batched over seeds, by direction (leading axis [S])."""
    return jax.vmap(trainer.policies)(runner)


def initial_best(trainer: Any, runner: Any) -> Best:
    """No policy evaluated yet: the initial ones, scored -inf (batched like ``runner``)."""
    params = policies_of(trainer, runner)
    seeds = jax.tree.leaves(params)[0].shape[0]
    return Best(
        params,
        {d: jnp.full(seeds, -jnp.inf, jnp.float32) for d in params},
        {d: jnp.zeros(seeds, jnp.int32) for d in params},
    )


def _eval_metric(direction: str, metrics: Mapping[str, Any]) -> str | None:
    """The metric that evaluates ``direction``'s policy, where the update has one."""
    name = f"{direction}/eval/return_normalized"
    return name if name in metrics else None


def _consider(
    best: Best, before: dict[str, Any], metrics: Mapping[str, jax.Array], updates: jax.Array
) -> Best:
    """Keep ``before`` (evaluated by this update's ``eval/*``) where it scores at least the best."""
    params, score, update = dict(best.params), dict(best.score), dict(best.update)
    for d, p in before.items():
        name = _eval_metric(d, metrics)
        if name is None:
            continue
        new = metrics[name].astype(jnp.float32)
        better = new >= score[d]  # ties go to the later policy; NaN never wins
        params[d] = jax.tree.map(lambda a, b, w=better: jnp.where(w, a, b), p, params[d])
        score[d] = jnp.where(better, new, score[d])
        update[d] = jnp.where(better, updates.astype(jnp.int32), update[d])
    return Best(params, score, update)


def _chunk(
    trainer: Any, carry: tuple[Any, Best], start: jax.Array, count: jax.Array, length: int
) -> tuple[tuple[Any, Best], dict[str, jax.Array]]:
    def one_seed(carry: tuple[Any, Best]) -> tuple[tuple[Any, Best], dict[str, jax.Array]]:
        def step(carry: tuple[Any, Best], i: jax.Array) -> tuple[Any, dict[str, jax.Array]]:
            runner, best = carry
            before = trainer.policies(runner)
            runner, metrics = trainer.update_at(runner, start + i)
            return (runner, _consider(best, before, metrics, start + i)), metrics

        def body(carry: tuple[Any, Best], i: jax.Array) -> tuple[Any, dict[str, jax.Array]]:
            # The update traced once gives the skipped steps' shapes and runs as the branch.
            run, shapes = trace_once(step, carry, i)

            def skip(carry: tuple[Any, Best], i: jax.Array) -> tuple[Any, dict[str, jax.Array]]:
                return carry, jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes[1])

            return jax.lax.cond(i < count, run, skip, carry, i)

        return jax.lax.scan(body, carry, jnp.arange(length, dtype=jnp.int32))

    # The trainer is shared, not vmapped: its numbers stay scalars for every seed (a
    # stacked copy per seed can round differently, and runs must not change).
    return jax.vmap(one_seed)(carry)


_chunk_jitted = jax.jit(_chunk, static_argnames=("length",))


def run_chunk(
    trainer: Any, runner: Any, best: Best, start: int, count: int, length: int
) -> tuple[Any, Best, dict[str, np.ndarray]]:
    """``count`` (at most ``length``) updates of every seed of ``runner`` (batched ``[S]``),
    from update ``start``.

    Returns the runners, the best policies and the metrics ``[S, length]`` on
    the host (the steps past ``count`` are zeros). Chunks of one ``length``
    share one compiled program, the last and shorter one included.
    """
    (runner, best), metrics = _chunk_jitted(
        trainer, (runner, best), jnp.int32(start), jnp.int32(count), length=length
    )
    return runner, best, _host(metrics)


_final_evaluations = jax.jit(lambda trainer, runner: jax.vmap(trainer.final_evaluations)(runner))


def final_evaluations(trainer: Any, runner: Any) -> dict[str, EpisodeStats]:
    """The final deterministic evaluation of every seed, by direction, on the host: fields
    ``[S, eval_episodes]``."""
    return _host(_final_evaluations(trainer, runner))


def with_final(
    trainer: Any, runner: Any, best: Best, finals: Mapping[str, EpisodeStats], updates: int
) -> Best:
    """The final policies replace the best ones where their final evaluation scores at least as
    well (they were never evaluated during training)."""
    last = policies_of(trainer, runner)
    params, score, update = dict(best.params), dict(best.score), dict(best.update)
    for d, stats in finals.items():
        if d not in params:
            continue
        final = jnp.asarray(np.asarray(stats.return_normalized).mean(axis=-1), jnp.float32)
        better = final >= score[d]

        def pick(a: jax.Array, b: jax.Array, w: jax.Array = better) -> jax.Array:
            return jnp.where(w.reshape(w.shape + (1,) * (a.ndim - 1)), a, b)

        params[d] = jax.tree.map(pick, last[d], params[d])
        score[d] = jnp.where(better, final, score[d])
        update[d] = jnp.where(better, updates, update[d])
    return Best(params, score, update)
