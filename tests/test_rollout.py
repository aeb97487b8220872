"""Rollouts: the stored states, the observations and the episode statistics."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from reverse_rl.agents.heads import make_head
from reverse_rl.agents.networks import ActorCritic, init_params
from reverse_rl.agents.rollout import (
    WINDOW,
    EpisodeWindow,
    collect_rollout,
    reset_envs,
    rollout_metrics,
)
from reverse_rl.env import AutoReset, make
from reverse_rl.env import rules as R

ENVS, STEPS = 3, 40


def rollout(direction: str, rules: str = "reference", restart_every: int = 0, first_step: int = 0):  # type: ignore[no-untyped-def]
    env, params = make(direction, "5", rules=rules, mask="feasible", max_steps=7)
    head = make_head("joint", env.max_bricks)
    network = ActorCritic(head.num_logits, (16,))
    net_params = init_params(network, jax.random.key(0), env.feature_size)
    wrapped = AutoReset(env)

    @jax.jit
    def run(key):  # type: ignore[no-untyped-def]
        key, env_state, obs = reset_envs(wrapped, params, ENVS, key)
        return collect_rollout(net_params, env_state, obs, key, wrapped, params, network, head,
                               STEPS, restart_every, first_step)  # fmt: skip

    return env, params, run(jax.random.key(1))


def test_transitions_carry_the_states_on_both_sides_of_each_step() -> None:
    env, params, (_, _, traj) = rollout("disassembly")
    assert traj.reward.shape == (STEPS, ENVS)
    assert traj.state.parent.shape == traj.next_state.parent.shape == (STEPS, ENVS, 5)
    features = jax.vmap(jax.vmap(R.features))
    np.testing.assert_array_equal(features(traj.state), traj.features)
    np.testing.assert_array_equal(features(traj.next_state), traj.next_features)
    done = np.asarray(traj.terminated | traj.truncated)
    assert done.any() and not (traj.terminated & traj.truncated).any()
    initial = env.initial_state(params)
    for t in range(1, STEPS):
        for e in range(ENVS):
            state = jax.tree.map(lambda x, t=t, e=e: x[t, e], traj.state)
            # A step starts where the last one led, or at a fresh episode after an end.
            want = initial if done[t - 1, e] else jax.tree.map(
                lambda x, t=t, e=e: x[t - 1, e], traj.next_state
            )  # fmt: skip
            np.testing.assert_array_equal(state.parent, want.parent)
            np.testing.assert_array_equal(state.position, want.position)
    # Stepping each stored state with its action reproduces the stored next state.
    step = jax.jit(jax.vmap(jax.vmap(env.step, in_axes=(0, 0, None)), in_axes=(0, 0, None)))
    next_state, ts = step(traj.state, traj.action, params)
    np.testing.assert_array_equal(next_state.parent, traj.next_state.parent)
    np.testing.assert_array_equal(ts.reward, traj.reward)
    np.testing.assert_array_equal(ts.terminated, traj.terminated)
    np.testing.assert_array_equal(ts.extras["augmented_action"], traj.augmented_action)


def test_episode_statistics_only_on_last_steps() -> None:
    _, _, (_, _, traj) = rollout("assembly")
    done = np.asarray(traj.terminated | traj.truncated)
    assert (np.asarray(traj.episode_length)[~done] == 0).all()
    assert (np.asarray(traj.episode_length)[done] >= 1).all()
    assert (np.asarray(traj.episode_return)[~done] == 0).all()
    window = EpisodeWindow.empty().add_rollout(traj)
    metrics = rollout_metrics(traj, window)
    assert float(metrics["rollout/episodes"]) == done.sum() == int(window.count)
    lengths = np.asarray(traj.episode_length).reshape(-1)[done.reshape(-1)]
    np.testing.assert_allclose(metrics["rollout/ep_length_mean"], lengths.mean(), rtol=1e-6)


def test_episode_window_keeps_the_newest_episodes() -> None:
    ret, length = EpisodeWindow.empty().means()
    assert np.isnan(ret) and np.isnan(length)
    done = jnp.arange(250) % 2 == 1  # 125 episodes, more than the window holds
    window = EpisodeWindow.empty().add(done, jnp.arange(250.0), jnp.arange(250))
    assert int(window.count) == 125
    newest = np.arange(250)[np.asarray(done)][-WINDOW:]
    ret, length = window.means()
    np.testing.assert_allclose(ret, newest.mean(), rtol=1e-6)
    np.testing.assert_allclose(length, newest.mean(), rtol=1e-6)


def test_evaluations_on_the_training_env_restart_it_under_the_learner() -> None:
    """Every 9th step of each environment (counted from 5 steps before the rollout) is
    followed by a fresh episode, while the next step's stored observation is still
    the one the step led to, as the reference's evaluations left things."""
    env, params, (_, _, traj) = rollout("disassembly", restart_every=9, first_step=5)
    hits = np.flatnonzero((5 + np.arange(STEPS) + 1) % 9 == 0)
    np.testing.assert_array_equal(np.flatnonzero(np.asarray(traj.restarted[:, 0])), hits)
    assert np.asarray(traj.restarted).all(axis=1)[hits].all()
    initial = env.initial_state(params)
    for t in hits[hits < STEPS - 1]:
        for e in range(ENVS):
            # The learner acted on what step t led to, in the restarted environment.
            np.testing.assert_array_equal(traj.features[t + 1, e], traj.next_features[t, e])
            np.testing.assert_array_equal(traj.state.parent[t + 1, e], initial.parent)
    # The cut episodes are not reported as finished.
    done = np.asarray(traj.terminated | traj.truncated)
    assert not done[hits].all()
    _, _, (_, _, plain) = rollout("disassembly")
    assert not np.asarray(plain.restarted).any()
