"""A minimal PureJaxRL-style PPO: one file, one jitted program, seeds vmapped.

The third peer of ``benchmarks/sb3_compare.py``: the way a JAX user would write PPO for
our functional core without this package's learner (after PureJaxRL's ``ppo.py``: flax
networks, optax, the rollout and the update under one ``lax.scan``), with SB3's PPO
defaults so that all three learn the same thing:

- one environment, 2048 steps per rollout, 10 epochs of minibatches of 64 (shuffled
  each epoch), Adam at 3e-4 (eps 1e-5), gradients clipped to norm 0.5;
- gamma 0.99, GAE lambda 0.95, clip 0.2, no value clipping, value coefficient 0.5,
  entropy coefficient 0, advantages normalized per minibatch;
- SB3's ``MlpPolicy``: separate actor and critic, 64-64 tanh, orthogonal initialization
  (gain sqrt 2, 0.01 for the action logits, 1 for the value), one categorical per branch
  of the ``(brick, target, position)`` action, no mask;
- a time limit bootstraps as SB3 does (the truncated step's reward gains gamma times the
  value of the observation it led to); as many rollouts as SB3 takes for the budget.

The final evaluation is SB3's ``evaluate_policy``: 10 greedy episodes per seed.

    python benchmarks/purejaxrl_ppo.py --bricks 5 --steps 100000 --seeds 8
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from typing import Any, NamedTuple

# isort: off
import reverse_rl  # noqa: F401  (sets XLA_FLAGS, which JAX reads once, on import)
import jax
import jax.numpy as jnp

# isort: on
import flax.linen as nn
import numpy as np
import optax

from reverse_rl.env import AutoReset, make

GAMMA, GAE_LAMBDA, CLIP, VF_COEF, LR, MAX_GRAD_NORM = 0.99, 0.95, 0.2, 0.5, 3e-4, 0.5
EPOCHS, MINIBATCH, EVAL_EPISODES = 10, 64, 10


def _dense(features: int, gain: float) -> nn.Dense:
    return nn.Dense(features, kernel_init=nn.initializers.orthogonal(gain),
                    bias_init=nn.initializers.zeros)  # fmt: skip


class ActorCritic(nn.Module):
    """SB3's ``MlpPolicy`` for a MultiDiscrete action: the logits of every branch
    side by side, and the value, from two separate 64-64 tanh networks."""

    branches: tuple[int, ...]

    @nn.compact
    def __call__(self, x: jax.Array) -> tuple[jax.Array, jax.Array]:
        pi, vf = x, x
        for _ in range(2):
            pi = nn.tanh(_dense(64, math.sqrt(2))(pi))
            vf = nn.tanh(_dense(64, math.sqrt(2))(vf))
        return _dense(sum(self.branches), 0.01)(pi), _dense(1, 1.0)(vf)[..., 0]


def _split(logits: jax.Array, branches: tuple[int, ...]) -> list[jax.Array]:
    cuts = np.cumsum(branches)[:-1].tolist()
    return [jax.nn.log_softmax(part) for part in jnp.split(logits, cuts, axis=-1)]


def log_prob(logits: jax.Array, action: jax.Array, branches: tuple[int, ...]) -> jax.Array:
    """The summed log-probability of each branch's entry in ``action``."""
    parts = _split(logits, branches)
    return jnp.stack(
        [jnp.take_along_axis(p, action[..., i : i + 1], -1)[..., 0] for i, p in enumerate(parts)]
    ).sum(axis=0)


class Transition(NamedTuple):
    obs: jax.Array
    action: jax.Array
    log_prob: jax.Array
    value: jax.Array
    reward: jax.Array
    done: jax.Array


def make_train(bricks: str, steps: int, n_steps: int = 2048):
    """``key -> (network parameters, the number of rollouts)`` training one seed, and
    ``(key, parameters) -> normalized returns [10]`` evaluating it (both jittable)."""
    core, params = make("assembly", bricks)
    env = AutoReset(core)
    branches = tuple(core.action_shape)
    network = ActorCritic(branches)

    def forward(train_params: Any, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        return network.apply(train_params, obs)  # type: ignore[return-value]

    updates = -(-steps // n_steps)  # SB3 collects whole rollouts until the budget is met
    optimizer = optax.chain(optax.clip_by_global_norm(MAX_GRAD_NORM), optax.adam(LR, eps=1e-5))
    best = 0.1 * (int(bricks) - 1)

    def rollout_step(carry, _):
        train_params, state, obs, key = carry
        key, sample_key = jax.random.split(key)
        logits, value = forward(train_params, obs)
        keys = jax.random.split(sample_key, len(branches))
        parts = zip(keys, _split(logits, branches), strict=True)
        action = jnp.stack([jax.random.categorical(k, p) for k, p in parts])
        state, ts = env.step(state, action, params)
        final_value = forward(train_params, ts.extras["final_observation"].features)[1]
        reward = ts.reward + GAMMA * final_value * ts.truncated
        t = Transition(obs, action, log_prob(logits, action, branches), value, reward, ts.done)
        return (train_params, state, ts.observation.features, key), t

    def advantages(traj: Transition, last_value: jax.Array) -> tuple[jax.Array, jax.Array]:
        def back(carry, t):
            gae, next_value = carry
            delta = t.reward + GAMMA * next_value * (1 - t.done) - t.value
            gae = delta + GAMMA * GAE_LAMBDA * (1 - t.done) * gae
            return (gae, t.value), gae

        _, adv = jax.lax.scan(back, (jnp.float32(0.0), last_value), traj, reverse=True)
        return adv, adv + traj.value

    def loss(train_params, batch: Transition, adv: jax.Array, returns: jax.Array):
        logits, value = forward(train_params, batch.obs)
        ratio = jnp.exp(log_prob(logits, batch.action, branches) - batch.log_prob)
        adv = (adv - adv.mean()) / (adv.std(ddof=1) + 1e-8)
        policy = -jnp.minimum(ratio * adv, jnp.clip(ratio, 1 - CLIP, 1 + CLIP) * adv).mean()
        return policy + VF_COEF * jnp.mean((returns - value) ** 2)

    def update(carry, _):
        train_params, opt_state, state, obs, key = carry
        (train_params, state, obs, key), traj = jax.lax.scan(
            rollout_step, (train_params, state, obs, key), None, n_steps
        )
        adv, returns = advantages(traj, forward(train_params, obs)[1])

        def epoch(carry, _):
            train_params, opt_state, key = carry
            key, perm_key = jax.random.split(key)
            order = jax.random.permutation(perm_key, n_steps).reshape(-1, MINIBATCH)

            def minibatch(carry, idx):
                train_params, opt_state = carry
                pick = lambda a: a[idx]  # noqa: E731
                grads = jax.grad(loss)(train_params, jax.tree.map(pick, traj), adv[idx],
                                       returns[idx])  # fmt: skip
                change, opt_state = optimizer.update(grads, opt_state)
                return (optax.apply_updates(train_params, change), opt_state), None

            (train_params, opt_state), _ = jax.lax.scan(minibatch, (train_params, opt_state),
                                                        order)  # fmt: skip
            return (train_params, opt_state, key), None

        (train_params, opt_state, key), _ = jax.lax.scan(
            epoch, (train_params, opt_state, key), None, EPOCHS
        )
        return (train_params, opt_state, state, obs, key), None

    def train(key: jax.Array):
        init_key, env_key, key = jax.random.split(key, 3)
        state, ts = env.reset(env_key, params)
        obs = ts.observation.features
        train_params = network.init(init_key, obs)
        carry = (train_params, optimizer.init(train_params), state, obs, key)
        carry, _ = jax.lax.scan(update, carry, None, updates)
        return carry[0]

    def evaluate(key: jax.Array, train_params) -> jax.Array:
        def episode(episode_key):
            state, ts = core.reset(episode_key, params)

            def body(carry, _):
                state, obs, total, done = carry
                logits, _ = forward(train_params, obs)
                action = jnp.stack([p.argmax() for p in _split(logits, branches)])
                state, ts = core.step(state, action, params)
                total = total + jnp.where(done, 0.0, ts.reward)
                return (state, ts.observation.features, total, done | ts.done), None

            carry = (state, ts.observation.features, jnp.float32(0.0), jnp.bool_(False))
            return jax.lax.scan(body, carry, None, int(params.max_steps))[0][2] / best

        return jax.vmap(episode)(jax.random.split(key, EVAL_EPISODES))

    return train, evaluate, updates


def run(bricks: str, steps: int, seeds: list[int], n_steps: int = 2048) -> dict[str, Any]:
    """Every seed in one vmapped program: the seconds to set up, compile and run apart,
    and each seed's final evaluation (as ``sb3_compare.run_ours`` reports them)."""
    start = time.perf_counter()
    train, evaluate, updates = make_train(bricks, steps, n_steps)
    keys = jnp.stack([jax.random.key(s) for s in seeds])
    program = jax.jit(jax.vmap(lambda k: evaluate(k, train(k))))
    compiling = time.perf_counter()
    compiled = program.lower(keys).compile()
    running = time.perf_counter()
    returns = jax.block_until_ready(compiled(keys))
    done = time.perf_counter()
    returns = np.asarray(returns)
    return {
        "seeds": len(seeds),
        "env_steps_per_seed": updates * n_steps,
        "wall_seconds": done - start,
        "setup_seconds": compiling - start,
        "compile_seconds": running - compiling,
        "run_seconds": done - running,
        "per_seed": [
            {"seed": s, "return_normalized": returns[i].tolist()} for i, s in enumerate(seeds)
        ],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bricks", default="5", choices=["5", "10"])
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--seeds", type=int, default=8)
    parser.add_argument("--n-steps", type=int, default=2048, help="steps per rollout")
    args = parser.parse_args(argv)
    if args.steps < 1 or args.seeds < 1 or args.n_steps < MINIBATCH or args.n_steps % MINIBATCH:
        parser.error(f"--steps and --seeds must be positive, --n-steps a multiple of {MINIBATCH}")
    result = run(args.bricks, args.steps, [100 * (i + 1) for i in range(args.seeds)],
                 args.n_steps)  # fmt: skip
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
