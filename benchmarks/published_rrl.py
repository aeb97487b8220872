"""The published Reverse RL, run as published: the authors' ``RPPO`` ported to SB3 2.x.

This is a port of the reference implementation's ``RPPO`` and ``CallbackActions``
(imb-hsu/reverse-rl, written for Stable-Baselines3 1.6.2, gym 0.21 and a Unity
environment) to current Stable-Baselines3 and Gymnasium, on our
``reverse_rl/BrickDisassembly-v0`` with the reference rules and no mask. It
follows ``main.py``'s mode 3 (``backwards_then_forwards``): PPO learns to
disassemble, a second policy learns to assemble from the flipped, augmented
disassembly rollouts, an ``EvalCallback`` evaluates the disassembly policy every
1000 steps, and at the end the disassembly policy is evaluated on disassembly
and the second policy, loaded into a fresh PPO, on ``BrickAssembly-v0`` (10
deterministic episodes each). It uses only the package's Gymnasium face.

Every detail that decides what the published method does is kept, and each is
a switch whose default is the published behaviour, so that a lead can be tested
by turning one off:

1. Time limits are terminal (``--timeouts terminal``). The reference's Unity
   wrapper ends a cut episode with ``done`` and no ``TimeLimit.truncated``, so
   SB3 never bootstraps it. Here a wrapper hands ``truncated`` to the learner as
   ``terminated``. ``--timeouts bootstrap`` passes ``truncated`` through, and the
   bootstrap branch that the reference kept in its rollout loop (detail 6) then
   adds ``gamma * V(terminal)`` of the *disassembly* policy to the reward that
   both buffers store.
2. The evaluation runs on the training env (``--eval-env training``): every
   1000 steps, 5 deterministic episodes on the very env object that training
   steps, which leaves it reset while PPO's last observation is the one from
   before the evaluation, and whose removals move the side channel.
   ``--eval-env separate`` evaluates on a second env instead.
3. The augmentation (a port of ``CallbackActions``) runs in the step callback,
   after ``env.step`` and before either buffer is written: it overwrites action
   branches 1 and 2 in place with the side channel's last ``(parent,
   position)``. The side channel (``StepInfoChannel`` in the reference) is
   emulated from ``info["augmented_action"]``, which the env gives only for a
   successful removal; it starts at ``(0, 0)``, keeps the previous removal's
   values after a failed removal, and is moved by evaluation episodes too.
   ``--no-augment-disassembly-buffer`` gives the disassembly buffer the action
   that policy sampled; ``--failed-removal sampled`` keeps the sampled
   branches on a failed removal instead of the stale side-channel values.
   The stale values are what the committed sources do (``RLAgent.cs`` sends
   only on a removal). The published runs did otherwise: in the assembly
   buffers saved in their ``last_model.zip`` files (16 runs), every successful
   removal carries its ``(parent, position)`` but a failed removal carries the
   stale values no more often than chance, i.e. the sampled branches (as if
   the Unity build also sent the action's own ``(target, position)`` every
   step, the call that ``RLAgent.cs`` has commented out). So
   ``--failed-removal sampled`` is the published runs' behaviour, and in the
   10-brick runs the failed step that ends an episode carries ``(0, 0)``
   every time (``benchmarks/published_buffers.py``): ``--failed-removal
   sampled-reset`` also has every reset of the env write ``(0, 0)`` into the
   side channel, which SB3's vector env does inside the step that ended the
   episode, before the callback stores it.
4. The assembly policy's stored values and log-probabilities come from
   ``policy_rev`` at the observation *before* the step, for an action it
   sampled itself and that is thrown away (``--assembly-logprobs pre-step``).
   ``--assembly-logprobs stored`` evaluates the stored augmented action at the
   stored observation instead.
5. The second buffer stores ``(new_obs, augmented action, reward, done)``;
   before each ``add`` the previous entry's episode start is overwritten with
   this step's ``done``, and the new entry gets ``done`` too. The whole buffer
   is flipped along time (``--reversal buffer``) and its returns and advantages
   come from ``compute_returns_and_advantage`` with the disassembly policy's last
   value and last ``done``. ``--reversal episode`` reverses each episode's piece
   of the buffer on its own, marks each reversed piece's first entry as an
   episode start, and treats the end of the buffer as terminal.
6. ``new_obs`` of a step that ended an episode is the next episode's first
   observation (SB3's vector env resets on ``done``), so the assembly buffer
   stores the fully built structure for the last step of every disassembly
   episode (``--assembly-last-obs reset``); ``--assembly-last-obs terminal``
   stores the episode's terminal observation.
7. What is reported as "assembly" is ``policy_rev``, saved and loaded into a
   fresh ``PPO("MlpPolicy", assembly env, seed=seed)``; what is reported as
   "disassembly" is the trained ``policy`` on the training env after a reset.
8. Both updates log to the same keys, ``train_bw`` after ``train``, so the
   reference's logged diagnostics (``approx_kl``, ...) are the assembly
   learner's. Here both learners' diagnostics are kept per iteration, with
   ``logged_at``, the step at which the reference's logger would have written
   them (the next evaluation's dump), and SB3's ``rollout/ep_len_mean`` and
   ``ep_rew_mean`` (the last 100 training episodes).

Hyper-parameters are SB3's PPO defaults, as in the paper. Episode limits are the
env's defaults: 50 decisions for 5 bricks, 1000 for 10. Seeds are 100, 200, ....
Each seed runs in its own process (``spawn``; ``torch`` on one thread), and its
result is written to the JSON as soon as it finishes, so an interrupted run
resumes where it stopped. Normalized return is return / (0.1 (N - 1)); a
successful episode is one that placed or removed every brick::

    python benchmarks/published_rrl.py --bricks 5 --seeds 8 --workers 2 \\
        --out benchmarks/results/published_rrl_5.json
    python benchmarks/published_rrl.py --bricks 10 --seeds 8 --workers 2 \\
        --out benchmarks/results/published_rrl_10.json
    python benchmarks/published_rrl.py --bricks 5 --no-augment-disassembly-buffer \\
        --out benchmarks/results/published_rrl_5_no_aug_dis.json

``benchmarks/published_rrl_sb3_162.py`` is the second referee: the authors'
unchanged files on SB3 1.6.2 and gym 0.21.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import math
import multiprocessing
import os
import sys
import tempfile
import time
import warnings
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback, EvalCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.utils import explained_variance, obs_as_tensor, safe_mean
from stable_baselines3.common.vec_env import VecEnv
from torch.nn import functional as F

import reverse_rl  # registers the Gymnasium ids (and sets the safe XLA flag before JAX)

SEEDS = [100 * (i + 1) for i in range(16)]
EVAL_FREQ = 1000
"""``EvalCallback``'s period in ``main.py`` (5 episodes each, SB3's default)."""
FINAL_EPISODES = 10
"""``evaluate_policy``'s default, which ``main.py`` uses for both final evaluations."""
DIAGNOSTICS = (
    "approx_kl",
    "clip_fraction",
    "entropy_loss",
    "value_loss",
    "policy_gradient_loss",
    "explained_variance",
    "loss",
)


@dataclasses.dataclass(frozen=True)
class Switches:
    """One per detail of the module docstring; the defaults are the published behaviour."""

    timeouts: str = "terminal"  # detail 1 (and 6): "terminal" | "bootstrap"
    eval_env: str = "training"  # detail 2: "training" | "separate"
    augment_disassembly_buffer: bool = True  # detail 3
    failed_removal: str = "stale"  # detail 3: "stale" | "sampled" | "sampled-reset"
    assembly_logprobs: str = "pre-step"  # detail 4: "pre-step" | "stored"
    reversal: str = "buffer"  # detail 5: "buffer" | "episode"
    assembly_last_obs: str = "reset"  # detail 6: "reset" | "terminal"

    def changed(self) -> dict[str, Any]:
        """The switches that differ from the published behaviour."""
        default = Switches()
        return {k: v for k, v in dataclasses.asdict(self).items() if getattr(default, k) != v}


CHOICES = {
    "timeouts": ("terminal", "bootstrap"),
    "eval_env": ("training", "separate"),
    "failed_removal": ("stale", "sampled", "sampled-reset"),
    "assembly_logprobs": ("pre-step", "stored"),
    "reversal": ("buffer", "episode"),
    "assembly_last_obs": ("reset", "terminal"),
}


# --------------------------------------------------------------------------------------------
# The environment side: the side channel and the time-limit semantics of the reference
# --------------------------------------------------------------------------------------------


class SideChannel(gymnasium.Wrapper):
    """The reference's ``StepInfoChannel``, emulated from the env's ``info``.

    ``values`` plays the role of ``main.py``'s ``fakeactions`` dict: it starts
    at ``{"blockNr": 0, "blockPos": 0}`` and every successful removal writes the
    removed brick's parent and position into it; with ``reset_zero`` every reset
    writes ``(0, 0)`` (``--failed-removal sampled-reset``); nothing else touches it.
    """

    def __init__(self, env: gymnasium.Env, values: dict[str, int], reset_zero: bool = False):
        super().__init__(env)
        self.values = values
        self.reset_zero = reset_zero

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        if self.reset_zero:
            self.values["blockNr"] = 0
            self.values["blockPos"] = 0
        return self.env.reset(**kwargs)

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        if "augmented_action" in info:
            _, parent, position = info["augmented_action"]
            self.values["blockNr"] = int(parent)
            self.values["blockPos"] = int(position)
        return obs, reward, terminated, truncated, info


class TimeoutsTerminal(gymnasium.Wrapper):
    """A cut episode ends as a terminal one, as the reference's ``done`` without
    ``TimeLimit.truncated`` did (detail 1)."""

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated or truncated, False, info


def make_env(
    direction: str, bricks: str, switches: Switches, side_channel: dict[str, int] | None = None
) -> gymnasium.Env:
    """A reference-rules, unmasked env as the reference's learner saw it (``Monitor`` on top)."""
    name = "BrickAssembly-v0" if direction == "assembly" else "BrickDisassembly-v0"
    env = gymnasium.make(f"reverse_rl/{name}", structure=bricks, rules="reference", mask="none")
    if side_channel is not None:
        env = SideChannel(env, side_channel, switches.failed_removal == "sampled-reset")
    if switches.timeouts == "terminal":
        env = TimeoutsTerminal(env)
    return Monitor(env)


# --------------------------------------------------------------------------------------------
# CallbackActions and RPPO, ported
# --------------------------------------------------------------------------------------------


class AugmentActions(BaseCallback):
    """``CallbackActions``: write the side channel's ``(parent, position)`` into the action
    array of the step that just happened, in place (detail 3)."""

    def __init__(self, side_channel: dict[str, int], failed_removal: str = "stale"):
        super().__init__(verbose=0)
        self.side_channel = side_channel
        self.failed_removal = failed_removal

    def _on_step(self) -> bool:
        removal = "augmented_action" in self.locals["infos"][0]
        # SB3's vector env has already reset after a step that ended an episode, so under
        # sampled-reset the channel holds the reset's (0, 0) there.
        reset = self.failed_removal == "sampled-reset" and bool(self.locals["dones"][0])
        if self.failed_removal != "stale" and not removal and not reset:
            return True
        actions = self.locals["actions"]
        actions[0][1] = self.side_channel["blockNr"]
        actions[0][2] = self.side_channel["blockPos"]
        return True


def reverse_per_episode(buffer: RolloutBuffer, dones: list[bool]) -> None:
    """``--reversal episode``: reverse each episode's piece of ``buffer`` on its own."""
    order: list[int] = []
    starts = np.zeros(len(dones), dtype=np.float32)
    begin = 0
    for t, done in enumerate(dones):
        if done or t == len(dones) - 1:
            starts[len(order)] = 1.0
            order.extend(range(t, begin - 1, -1))
            begin = t + 1
    for name in ("observations", "actions", "rewards", "values", "log_probs"):
        setattr(buffer, name, getattr(buffer, name)[order])
    buffer.episode_starts = starts[:, None].repeat(buffer.n_envs, axis=1)


class PublishedRPPO(PPO):
    """The reference's ``RPPO``: PPO on disassembly plus ``policy_rev``, a copy of the
    policy (same three-branch action space), trained on ``rollout_buffer_bw``."""

    def __init__(self, *args: Any, switches: Switches | None = None, **kwargs: Any):
        super().__init__(*args, **kwargs)
        self.switches = switches or Switches()
        self.policy_rev = copy.deepcopy(self.policy)
        self.rollout_buffer_bw = copy.deepcopy(self.rollout_buffer)
        self.diagnostics: list[dict[str, Any]] = []

    def collect_rollouts_fw_bw(
        self,
        env: VecEnv,
        callback: BaseCallback,
        rollout_buffer: RolloutBuffer,
        rollout_buffer_bw: RolloutBuffer,
        n_rollout_steps: int,
    ) -> bool:
        """SB3's ``collect_rollouts`` that also fills the second buffer and flips it."""
        assert self._last_obs is not None, "No previous observation was provided"
        sw = self.switches
        self.policy.set_training_mode(False)
        n_steps = 0
        rollout_buffer.reset()
        rollout_buffer_bw.reset()
        dones_seen: list[bool] = []
        callback.on_rollout_start()

        while n_steps < n_rollout_steps:
            with th.no_grad():
                obs_tensor = obs_as_tensor(self._last_obs, self.device)  # type: ignore[arg-type]
                actions, values, log_probs = self.policy(obs_tensor)
                # Detail 4: policy_rev's own sample at the pre-step observation, thrown away.
                _, values_bw, log_probs_bw = self.policy_rev(obs_tensor)
            actions = actions.cpu().numpy()
            clipped_actions = actions
            new_obs, rewards, dones, infos = env.step(clipped_actions)
            self.num_timesteps += env.num_envs
            sampled = actions.copy()

            # Detail 3: AugmentActions rewrites `actions` in place here (and the evaluation
            # callback may run, resetting the env under our feet: detail 2).
            callback.update_locals(locals())
            if not callback.on_step():
                return False
            self._update_info_buffer(infos, dones)
            n_steps += 1

            # Detail 6: inert unless --timeouts bootstrap; both buffers get these rewards.
            for idx, done in enumerate(dones):
                if (
                    done
                    and infos[idx].get("terminal_observation") is not None
                    and infos[idx].get("TimeLimit.truncated", False)
                ):
                    terminal_obs = self.policy.obs_to_tensor(infos[idx]["terminal_observation"])[0]
                    with th.no_grad():
                        terminal_value = self.policy.predict_values(terminal_obs)[0]  # type: ignore[arg-type]
                    rewards[idx] += self.gamma * terminal_value

            bw_obs = new_obs
            if sw.assembly_last_obs == "terminal" and dones[0]:
                bw_obs = infos[0]["terminal_observation"][None]
            if sw.assembly_logprobs == "stored":
                with th.no_grad():
                    values_bw, log_probs_bw, _ = self.policy_rev.evaluate_actions(
                        obs_as_tensor(bw_obs, self.device),  # type: ignore[arg-type]
                        th.as_tensor(actions, device=self.device),
                    )

            dis_actions = actions if sw.augment_disassembly_buffer else sampled
            rollout_buffer.add(
                self._last_obs,
                dis_actions,
                rewards,
                self._last_episode_starts,  # type: ignore[arg-type]
                values,
                log_probs,
            )
            # Detail 5: the previous entry's episode start becomes this step's done.
            if rollout_buffer_bw.pos > 0:
                rollout_buffer_bw.episode_starts[rollout_buffer_bw.pos - 1] = dones
            rollout_buffer_bw.add(bw_obs, actions, rewards, dones, values_bw, log_probs_bw)
            dones_seen.append(bool(dones[0]))
            self._last_obs = new_obs  # type: ignore[assignment]
            self._last_episode_starts = dones

        with th.no_grad():
            values = self.policy.predict_values(obs_as_tensor(new_obs, self.device))  # type: ignore[arg-type]
        rollout_buffer.compute_returns_and_advantage(last_values=values, dones=dones)

        if sw.reversal == "buffer":
            # The whole buffer, across episode boundaries, with the disassembly policy's value.
            for name in (
                "observations",
                "actions",
                "rewards",
                "episode_starts",
                "values",
                "log_probs",
            ):
                setattr(rollout_buffer_bw, name, np.flip(getattr(rollout_buffer_bw, name), 0))
            rollout_buffer_bw.compute_returns_and_advantage(last_values=values, dones=dones)
        else:
            reverse_per_episode(rollout_buffer_bw, dones_seen)
            rollout_buffer_bw.compute_returns_and_advantage(
                last_values=values, dones=np.ones_like(dones)
            )

        callback.update_locals(locals())
        callback.on_rollout_end()
        return True

    def train_bw(self) -> None:
        """The reference's ``train_bw``: its copy of SB3 1.6.2's ``PPO.train``, on
        ``policy_rev`` and ``rollout_buffer_bw``, logging to the same keys."""
        self.policy.set_training_mode(True)  # (the reference sets the other policy's mode)
        self._update_learning_rate(self.policy_rev.optimizer)
        clip_range = self.clip_range(self._current_progress_remaining)  # type: ignore[operator]
        if self.clip_range_vf is not None:
            clip_range_vf = self.clip_range_vf(self._current_progress_remaining)  # type: ignore[operator]

        entropy_losses, pg_losses, value_losses, clip_fractions = [], [], [], []
        continue_training = True
        for _epoch in range(self.n_epochs):
            approx_kl_divs = []
            for rollout_data in self.rollout_buffer_bw.get(self.batch_size):
                actions = rollout_data.actions
                values, log_prob, entropy = self.policy_rev.evaluate_actions(
                    rollout_data.observations, actions
                )
                values = values.flatten()
                advantages = rollout_data.advantages
                if self.normalize_advantage:
                    advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
                ratio = th.exp(log_prob - rollout_data.old_log_prob)
                policy_loss_1 = advantages * ratio
                policy_loss_2 = advantages * th.clamp(ratio, 1 - clip_range, 1 + clip_range)
                policy_loss = -th.min(policy_loss_1, policy_loss_2).mean()
                pg_losses.append(policy_loss.item())
                clip_fractions.append(th.mean((th.abs(ratio - 1) > clip_range).float()).item())
                if self.clip_range_vf is None:
                    values_pred = values
                else:
                    values_pred = rollout_data.old_values + th.clamp(
                        values - rollout_data.old_values, -clip_range_vf, clip_range_vf
                    )
                value_loss = F.mse_loss(rollout_data.returns, values_pred)
                value_losses.append(value_loss.item())
                entropy_loss = -th.mean(-log_prob) if entropy is None else -th.mean(entropy)
                entropy_losses.append(entropy_loss.item())
                loss = policy_loss + self.ent_coef * entropy_loss + self.vf_coef * value_loss
                with th.no_grad():
                    log_ratio = log_prob - rollout_data.old_log_prob
                    approx_kl_div = th.mean((th.exp(log_ratio) - 1) - log_ratio).cpu().numpy()
                    approx_kl_divs.append(approx_kl_div)
                if self.target_kl is not None and approx_kl_div > 1.5 * self.target_kl:
                    continue_training = False
                    break
                self.policy_rev.optimizer.zero_grad()
                loss.backward()
                th.nn.utils.clip_grad_norm_(self.policy_rev.parameters(), self.max_grad_norm)
                self.policy_rev.optimizer.step()
            if not continue_training:
                break

        self._n_updates += self.n_epochs
        explained_var = explained_variance(
            self.rollout_buffer_bw.values.flatten(), self.rollout_buffer_bw.returns.flatten()
        )
        self.logger.record("train/entropy_loss", np.mean(entropy_losses))
        self.logger.record("train/policy_gradient_loss", np.mean(pg_losses))
        self.logger.record("train/value_loss", np.mean(value_losses))
        self.logger.record("train/approx_kl", np.mean(approx_kl_divs))
        self.logger.record("train/clip_fraction", np.mean(clip_fractions))
        self.logger.record("train/loss", loss.item())
        self.logger.record("train/explained_variance", explained_var)
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/clip_range", clip_range)

    def _train_metrics(self) -> dict[str, float]:
        values = self.logger.name_to_value
        return {k: float(values[f"train/{k}"]) for k in DIAGNOSTICS if f"train/{k}" in values}

    def learn(  # type: ignore[override]
        self,
        total_timesteps: int,
        callback: Any = None,
        log_interval: int = 1,
        tb_log_name: str = "RPPO",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> PublishedRPPO:
        """The reference's ``learn``: collect both buffers, then ``train`` and ``train_bw``."""
        iteration = 0
        total_timesteps, callback = self._setup_learn(
            total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar
        )
        callback.on_training_start(locals(), globals())
        assert self.env is not None
        while self.num_timesteps < total_timesteps:
            if not self.collect_rollouts_fw_bw(
                self.env, callback, self.rollout_buffer, self.rollout_buffer_bw, self.n_steps
            ):
                break
            iteration += 1
            self._update_current_progress_remaining(self.num_timesteps, total_timesteps)
            if log_interval is not None and iteration % log_interval == 0:
                self.dump_logs(iteration)
            episodes = list(self.ep_info_buffer or [])  # the last 100 training episodes
            self.train()
            disassembly = self._train_metrics()
            self.train_bw()
            self.diagnostics.append(
                {
                    "iteration": iteration,
                    "timesteps": self.num_timesteps,
                    "logged_at": EVAL_FREQ * (self.num_timesteps // EVAL_FREQ + 1),
                    "rollout_ep_len_mean": safe_mean([e["l"] for e in episodes]),
                    "rollout_ep_rew_mean": safe_mean([e["r"] for e in episodes]),
                    "disassembly": disassembly,
                    "assembly": self._train_metrics(),
                }
            )
        callback.on_training_end()
        return self


# --------------------------------------------------------------------------------------------
# One seed, as main.py's backwards_then_forwards
# --------------------------------------------------------------------------------------------


def episodes(rewards: list[float], lengths: list[int], bricks: int) -> dict[str, Any]:
    """Per-episode normalized returns, lengths and bricks short of done."""
    best = 0.1 * (bricks - 1)
    norm = [float(r) / best for r in rewards]
    return {
        "return_normalized": norm,
        "length": [int(n) for n in lengths],
        "bricks_short": [round((1.0 - x) * (bricks - 1)) for x in norm],
    }


def outcome(per_episode: dict[str, Any]) -> tuple[float, float]:
    """(mean normalized return, fraction of episodes that finished)."""
    norm = per_episode["return_normalized"]
    return float(np.mean(norm)), float(np.mean([s == 0 for s in per_episode["bricks_short"]]))


def run_seed(
    bricks: str, steps: int, seed: int, switches: dict[str, Any], eval_freq: int = EVAL_FREQ
) -> dict[str, Any]:
    """One RRL run as ``main.py``'s mode 3, with its final evaluations."""
    th.set_num_threads(1)
    warnings.filterwarnings("ignore", module="stable_baselines3")
    sw = Switches(**switches)
    n = int(bricks)
    side_channel = {"blockNr": 0, "blockPos": 0}  # main.py's fakeactions
    start = time.perf_counter()
    env = make_env("disassembly", bricks, sw, side_channel)
    model = PublishedRPPO("MlpPolicy", env, seed=seed, device="cpu", verbose=0, switches=sw)
    eval_env = env if sw.eval_env == "training" else make_env("disassembly", bricks, sw)
    with tempfile.TemporaryDirectory() as tmp:
        evaluation = EvalCallback(
            eval_env, log_path=tmp, eval_freq=eval_freq, deterministic=True, render=False, verbose=0
        )
        callbacks = [AugmentActions(side_channel, sw.failed_removal), evaluation]
        model.learn(total_timesteps=steps, callback=callbacks)
        train_seconds = time.perf_counter() - start
        env.reset()
        dis = evaluate_policy(
            model,
            env,
            n_eval_episodes=FINAL_EPISODES,
            deterministic=True,
            return_episode_rewards=True,
        )
        path = os.path.join(tmp, "bw_policy")
        model.policy_rev.save(path)
        assembly_env = make_env("assembly", bricks, sw).unwrapped
        forward = PPO("MlpPolicy", assembly_env, seed=seed, device="cpu", verbose=0)
        forward.policy = forward.policy.load(path, device="cpu")
        asm = evaluate_policy(
            forward,
            assembly_env,
            n_eval_episodes=FINAL_EPISODES,
            deterministic=True,
            return_episode_rewards=True,
        )
        curve = [
            [int(t), float(np.mean(r)) / (0.1 * (n - 1))]
            for t, r in zip(
                evaluation.evaluations_timesteps, evaluation.evaluations_results, strict=True
            )
        ]
    dis_ep, asm_ep = episodes(*dis, n), episodes(*asm, n)  # type: ignore[misc]
    dis_ret, dis_ok = outcome(dis_ep)
    asm_ret, asm_ok = outcome(asm_ep)
    return {
        "seed": seed,
        "assembly_return": asm_ret,
        "disassembly_return": dis_ret,
        "assembly_success": asm_ok,
        "disassembly_success": dis_ok,
        "wall_seconds": time.perf_counter() - start,
        "train_seconds": train_seconds,
        "assembly_episodes": asm_ep,
        "disassembly_episodes": dis_ep,
        "disassembly_eval_curve": curve,
        "diagnostics": model.diagnostics,
    }


# --------------------------------------------------------------------------------------------
# Seeds, the JSON and the summary
# --------------------------------------------------------------------------------------------


def machine() -> dict[str, Any]:
    """Machine and versions, SB3's stack included."""
    from reverse_rl.experiments import runs

    extra = ("torch", "stable-baselines3", "gymnasium")
    return {**runs.versions(extra), **runs.machine()}


def published(bricks: int) -> dict[int, dict[str, float]]:
    """The published per-seed final returns of RRL (the package's copy of the CSV)."""
    import csv

    path = Path(reverse_rl.__file__).parent / "data" / "final_evaluations.csv"
    out: dict[int, dict[str, list[float]]] = {}
    with path.open() as f:
        for row in csv.DictReader(f):
            if row["method"] == "rrl" and int(row["bricks"]) == bricks:
                seed = out.setdefault(int(row["seed"]), {"assembly": [], "disassembly": []})
                seed[row["evaluated_on"]].append(float(row["eval_return_normalized"]))
    return {s: {k: float(np.mean(v)) for k, v in d.items()} for s, d in out.items()}


def summarize(per_seed: list[dict[str, Any]], bricks: int) -> dict[str, Any]:
    """Mean ± std over seeds, seeds solved, and how far the failed seeds stalled."""
    out: dict[str, Any] = {"seeds": len(per_seed)}
    for task in ("disassembly", "assembly"):
        returns = [r[f"{task}_return"] for r in per_seed]
        solved = [r for r in per_seed if r[f"{task}_success"] == 1.0]
        out[task] = {
            "return_mean": float(np.mean(returns)) if returns else None,
            "return_std": float(np.std(returns)) if returns else None,
            "seeds_solved": len(solved),
            "failed_bricks_short": {
                str(r["seed"]): sorted(set(r[f"{task}_episodes"]["bricks_short"]))
                for r in per_seed
                if r[f"{task}_success"] < 1.0
            },
        }
    out["wall_seconds_per_seed"] = float(np.mean([r["wall_seconds"] for r in per_seed]))
    kl = [d["assembly"]["approx_kl"] for r in per_seed for d in r["diagnostics"]]
    out["assembly_approx_kl_median"] = float(np.median(kl)) if kl else None
    out["assembly_approx_kl_max"] = float(np.max(kl)) if kl else None
    out["published"] = {str(s): v for s, v in sorted(published(bricks).items())}
    return out


def parse(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--bricks", default="5", choices=["5", "10"])
    parser.add_argument("--steps", type=int, default=50_000)
    parser.add_argument("--seeds", type=int, default=8)
    parser.add_argument(
        "--workers", type=int, default=2, help="processes, one seed each (1: in this process)"
    )
    parser.add_argument("--out", default=None, help="JSON path (default benchmarks/results/)")
    parser.add_argument("--eval-freq", type=int, default=EVAL_FREQ, help=argparse.SUPPRESS)
    parser.add_argument(
        "--timeouts",
        default="terminal",
        choices=CHOICES["timeouts"],
        help="detail 1: cut episodes terminal (published) or bootstrapped",
    )
    parser.add_argument(
        "--eval-env",
        default="training",
        choices=CHOICES["eval_env"],
        help="detail 2: evaluate on the training env (published) or another",
    )
    parser.add_argument(
        "--no-augment-disassembly-buffer",
        dest="augment_disassembly_buffer",
        action="store_false",
        help="detail 3: the disassembly buffer keeps the sampled action",
    )
    parser.add_argument(
        "--failed-removal",
        default="stale",
        choices=CHOICES["failed_removal"],
        help="detail 3: after a failed removal, stale side channel (published)"
        " or the sampled branches (sampled-reset: and (0, 0) where the step ends an episode)",
    )
    parser.add_argument(
        "--assembly-logprobs",
        default="pre-step",
        choices=CHOICES["assembly_logprobs"],
        help="detail 4: policy_rev's own sample at s_t (published) or the"
        " stored action at the stored observation",
    )
    parser.add_argument(
        "--reversal",
        default="buffer",
        choices=CHOICES["reversal"],
        help="detail 5: flip the whole buffer (published) or each episode",
    )
    parser.add_argument(
        "--assembly-last-obs",
        default="reset",
        choices=CHOICES["assembly_last_obs"],
        help="detail 6: a done step stores the reset obs (published) or the terminal one",
    )
    args = parser.parse_args(argv)
    if not 1 <= args.seeds <= len(SEEDS):
        parser.error(f"--seeds must be 1..{len(SEEDS)}")
    if args.steps < 1 or args.workers < 1:
        parser.error("--steps and --workers must be positive")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    switches = Switches(**{f.name: getattr(args, f.name) for f in dataclasses.fields(Switches)})
    suffix = "".join(f"_{k}-{v}" for k, v in switches.changed().items())
    out = Path(args.out or f"benchmarks/results/published_rrl_{args.bricks}{suffix}.json")
    seeds = SEEDS[: args.seeds]
    config = {
        "bricks": args.bricks,
        "steps": args.steps,
        "eval_freq": args.eval_freq,
        "switches": dataclasses.asdict(switches),
    }
    from reverse_rl.io import atomic_write_text

    data: dict[str, Any] = json.loads(out.read_text()) if out.is_file() else {}
    if data.get("config") != config:
        data = {"config": config, "per_seed": {}}
    data["changed_from_published"] = switches.changed()
    data["command"] = "python benchmarks/published_rrl.py " + " ".join(
        sys.argv[1:] if argv is None else argv
    )
    data["machine"] = machine()

    def write() -> None:
        done = [data["per_seed"][str(s)] for s in seeds if str(s) in data["per_seed"]]
        data["summary"] = summarize(done, int(args.bricks))
        atomic_write_text(out, json.dumps(data, indent=1))

    def record(result: dict[str, Any]) -> None:
        data["per_seed"][str(result["seed"])] = result
        write()
        print(
            f"seed {result['seed']}: disassembly {result['disassembly_return']:.2f}"
            f"  assembly {result['assembly_return']:.2f}  {result['wall_seconds']:.0f} s",
            flush=True,
        )

    todo = [s for s in seeds if str(s) not in data["per_seed"]]
    jobs = [
        (args.bricks, args.steps, s, dataclasses.asdict(switches), args.eval_freq) for s in todo
    ]
    if args.workers == 1:  # in this process, one seed after the other
        for job in jobs:
            record(run_seed(*job))
    elif jobs:
        context = multiprocessing.get_context("spawn")  # never fork a process that runs torch
        with ProcessPoolExecutor(max_workers=args.workers, mp_context=context) as pool:
            for fut in as_completed([pool.submit(run_seed, *job) for job in jobs]):
                record(fut.result())
    write()
    s = data["summary"]
    for task in ("disassembly", "assembly"):
        t = s[task]
        if t["return_mean"] is not None and not math.isnan(t["return_mean"]):
            print(
                f"{task}: {t['return_mean']:.2f} ± {t['return_std']:.2f}, "
                f"{t['seeds_solved']}/{s['seeds']} seeds solved, "
                f"failed: {t['failed_bricks_short']}"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
