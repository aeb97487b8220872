"""The port of the published RPPO (benchmarks/published_rrl.py), piece by piece, on tiny budgets."""

from __future__ import annotations

import importlib.util
import itertools
import json
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def rrl():
    spec = importlib.util.spec_from_file_location(
        "published_rrl", ROOT / "benchmarks" / "published_rrl.py"
    )
    module = importlib.util.module_from_spec(spec)
    sys.modules["published_rrl"] = module
    spec.loader.exec_module(module)
    yield module
    sys.modules.pop("published_rrl", None)


def model(rrl, switches=None, n_steps=64, side_channel=None):
    side_channel = {"blockNr": 0, "blockPos": 0} if side_channel is None else side_channel
    switches = switches or rrl.Switches()
    env = rrl.make_env("disassembly", "5", switches, side_channel)
    m = rrl.PublishedRPPO(
        "MlpPolicy",
        env,
        n_steps=n_steps,
        batch_size=n_steps,
        seed=3,
        device="cpu",
        switches=switches,
    )
    return m, env, side_channel


def test_augmentation_writes_stale_side_channel_after_a_failed_removal(rrl):
    switches = rrl.Switches()
    channel = {"blockNr": 0, "blockPos": 0}
    env = rrl.make_env("disassembly", "5", switches, channel)
    env.reset()
    _, reward, _, _, info = env.step(np.array([4, 0, 0]))  # brick 4 sits on brick 2, slot 5
    assert reward > 0 and info["augmented_action"] == (4, 2, 5)
    assert channel == {"blockNr": 2, "blockPos": 5}
    _, reward, _, _, info = env.step(np.array([1, 3, 3]))  # brick 3 still sits on brick 1
    assert reward == 0 and "augmented_action" not in info
    assert channel == {"blockNr": 2, "blockPos": 5}  # stale

    for failed_removal, expected in (("stale", [1, 2, 5]), ("sampled", [1, 3, 3])):
        callback = rrl.AugmentActions(channel, failed_removal)
        actions = np.array([[1, 3, 3]])
        callback.update_locals({"actions": actions, "infos": [info]})
        callback._on_step()
        assert actions.tolist() == [expected]


def test_sampled_reset_stores_zeros_where_a_step_ends_an_episode(rrl):
    # The 10-brick published buffers: the failed step that ends an episode carries (0, 0);
    # every other step is as under "sampled" (the same seed samples the same actions).
    stored = {}
    for failed_removal in ("sampled", "sampled-reset"):
        m, _, channel = model(rrl, rrl.Switches(failed_removal=failed_removal))
        _, callback = m._setup_learn(64, [rrl.AugmentActions(channel, failed_removal)])
        assert m.collect_rollouts_fw_bw(m.env, callback, m.rollout_buffer, m.rollout_buffer_bw, 64)
        stored[failed_removal] = m.rollout_buffer.actions[:, 0].astype(int)
        starts = m.rollout_buffer.episode_starts[:, 0] > 0
    done = np.r_[starts[1:], False]  # the last step's done is not in the buffer
    assert done.any(), "the rollout should cross an episode boundary"
    differs = np.any(stored["sampled"] != stored["sampled-reset"], axis=1)
    assert not differs[~done].any()
    np.testing.assert_array_equal(stored["sampled-reset"][done, 1:], 0)
    assert differs[done].any(), "the sampled branches should not all be (0, 0) already"


def test_second_buffer_is_the_flipped_augmented_rollout(rrl):
    m, _, channel = model(rrl)
    _, callback = m._setup_learn(64, [rrl.AugmentActions(channel)])
    assert m.collect_rollouts_fw_bw(m.env, callback, m.rollout_buffer, m.rollout_buffer_bw, 64)
    fw, bw = m.rollout_buffer, m.rollout_buffer_bw
    np.testing.assert_array_equal(bw.actions[::-1], fw.actions)  # detail 3: both augmented
    np.testing.assert_array_equal(bw.rewards[::-1], fw.rewards)
    # bw stores new_obs: s_{t+1}, which is the disassembly buffer's next observation
    np.testing.assert_array_equal(bw.observations[::-1][:-1], fw.observations[1:])
    # detail 5: in time order, entry t carries done_{t+1}; fw's episode_starts[t] is done_{t-1}
    np.testing.assert_array_equal(bw.episode_starts[::-1][:-2], fw.episode_starts[2:])
    assert fw.episode_starts[1:].any(), "the rollout should cross an episode boundary"
    # every successful removal carries (brick, parent, position) of the target structure
    goal = {1: (0, 2), 2: (0, 6), 3: (1, 3), 4: (2, 5)}
    for a, r in zip(fw.actions[:, 0].astype(int), fw.rewards[:, 0], strict=True):
        if r > 0:
            assert tuple(a[1:]) == goal[a[0]]


def test_disassembly_buffer_keeps_the_sampled_action_when_told(rrl):
    switches = rrl.Switches(augment_disassembly_buffer=False)
    m, _, channel = model(rrl, switches)
    _, callback = m._setup_learn(64, [rrl.AugmentActions(channel)])
    assert m.collect_rollouts_fw_bw(m.env, callback, m.rollout_buffer, m.rollout_buffer_bw, 64)
    assert (m.rollout_buffer_bw.actions[::-1] != m.rollout_buffer.actions).any()
    np.testing.assert_array_equal(
        m.rollout_buffer_bw.actions[::-1][:, :, 0], m.rollout_buffer.actions[:, :, 0]
    )


def test_an_evaluation_resets_the_training_env(rrl):
    from stable_baselines3.common.callbacks import BaseCallback, EvalCallback

    m, env, channel = model(rrl)
    face = env.unwrapped
    seen = []

    class Probe(BaseCallback):
        def _on_step(self):
            if self.n_calls % 10 == 0:
                seen.append(
                    (
                        bool(self.locals["dones"][0]),
                        int(face.state.step_count),
                        int((face.state.parent >= 0).sum()),
                        len(env.get_episode_lengths()),
                    )
                )
            return True

    evaluation = EvalCallback(env, eval_freq=10, n_eval_episodes=1, verbose=0)
    m.learn(64, callback=[rrl.AugmentActions(channel), evaluation, Probe()])
    assert len(seen) == 6
    for done, step_count, n_connected, _ in seen:
        if not done:  # not reset by training itself, so reset by the evaluation
            assert (step_count, n_connected) == (0, 4)
    episodes = [s[3] for s in seen]
    assert all(b - a >= 1 for a, b in itertools.pairwise(episodes))


def test_one_seed_writes_the_json(rrl, tmp_path):
    out = tmp_path / "published.json"
    argv = ["--bricks", "5", "--steps", "2048", "--seeds", "1", "--workers", "1", "--out", str(out)]
    assert rrl.main(argv) == 0
    data = json.loads(out.read_text())
    assert data["config"]["switches"] == {
        "timeouts": "terminal",
        "eval_env": "training",
        "augment_disassembly_buffer": True,
        "failed_removal": "stale",
        "assembly_logprobs": "pre-step",
        "reversal": "buffer",
        "assembly_last_obs": "reset",
    }
    for key in ("python", "stable_baselines3", "torch", "gymnasium", "numpy", "platform"):
        assert key in data["machine"]
    seed = data["per_seed"]["100"]
    for key in (
        "assembly_return",
        "disassembly_return",
        "assembly_success",
        "disassembly_success",
        "wall_seconds",
    ):
        assert isinstance(seed[key], float)
    for task in ("assembly", "disassembly"):
        episodes = seed[f"{task}_episodes"]
        assert len(episodes["return_normalized"]) == len(episodes["length"]) == 10
        assert 0.0 <= seed[f"{task}_return"] <= 1.0
    assert [p[0] for p in seed["disassembly_eval_curve"]] == [1000, 2000]
    assert seed["diagnostics"][0]["logged_at"] == 3000
    assert set(seed["diagnostics"][0]) >= {"assembly", "disassembly", "timesteps"}
    assert data["summary"]["seeds"] == 1
