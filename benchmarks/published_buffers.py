"""What the published RRL runs stored: the assembly buffers in their ``last_model.zip`` files.

SB3 pickles every attribute of a model that it does not exclude, and ``RPPO``'s second
rollout buffer (``rollout_buffer_bw``) is not excluded: each of the 16 published RRL runs
(imb-hsu/reverse-rl, ``BW_FW_Results/RPPO_{5,10}_50000_3_{100..800}``) carries the last
rollout it trained assembly on, 2048 steps, flipped in time. This script reads them
(``zipfile`` and ``pickle`` only, the classes of SB3 1.6.2 and gym 0.21 replaced by empty
stand-ins) and counts what decides how the side channel behaved:

- successful removals (reward 0.1) whose stored branches 1 and 2 are the removed brick's
  goal ``(parent, position)``;
- failed removals whose stored branches equal the previous step's: the committed
  ``RLAgent.cs`` (a removal's connection only) makes nearly all of them stale, a side
  channel that hears every action's own ``(target, position)`` makes them equal only by
  chance;
- the failed steps that end an episode, and how many of them carry ``(0, 0)``, beside the
  probability that the saved disassembly policy (``policy.pth``) samples ``(0, 0)`` there;
- the steps whose stored observation does not follow from the one before and the step's
  brick under the disassembly rules: the first steps after the evaluations on the training
  env, which leave the env reset while the rollout goes on.

The buffers are read back in time order: entry ``t`` holds the observation step ``t``
returned (at an episode's end, the next episode's first), the stored action and reward,
and as episode start the ``done`` of step ``t + 1`` (``done`` of the last step at the end).

Run: ``python benchmarks/published_buffers.py --repo CLONE`` with CLONE a clone of
imb-hsu/reverse-rl (a work tree or a bare git directory). Needs numpy and torch (the test
extra). Prints one line per run and the totals; exits 2 if CLONE holds no published run.
"""

from __future__ import annotations

import argparse
import base64
import io
import json
import pickle
import subprocess
import sys
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

GOALS = {
    5: [None, (0, 2), (0, 6), (1, 3), (2, 5)],
    10: [None, (0, 2), (0, 6), (1, 3), (2, 5), (3, 1), (3, 6), (4, 6), (6, 1), (7, 2)],
}
"""The reference presets' goal ``(parent, position)`` of each brick (brick 0 is the base)."""
SEEDS = tuple(range(100, 900, 100))
POSITIONS = 7
ROLLOUT = 2048
EVAL_FREQ = 1000


def run_path(bricks: int, seed: int, name: str) -> str:
    """A published RRL run's file, inside the repository."""
    run = f"RPPO_{bricks}_50000_3_{seed}"
    return f"BW_FW_Results/{run}/_data/RPPO_BW_Then_FW_{bricks}_{seed}/{name}"


def read_bytes(repo: Path, path: str) -> bytes:
    """One file of the repository: from its work tree, else from its git objects at HEAD."""
    if (repo / path).is_file():
        return (repo / path).read_bytes()
    return subprocess.run(
        ["git", "--git-dir", str(_git_dir(repo)), "show", f"HEAD:{path}"],
        capture_output=True,
        check=True,
    ).stdout


def _git_dir(repo: Path) -> Path:
    return repo / ".git" if (repo / ".git").exists() else repo


class _Stub:
    """Stands in for a class of SB3 1.6.2, gym 0.21 or torch inside the pickle."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        pass

    def __setstate__(self, state: Any) -> None:
        self.__dict__.update(state if isinstance(state, dict) else {"state": state})


class _Unpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> Any:
        if module == "numpy.core.numeric":  # numpy 2 renamed it
            module = "numpy._core.numeric"
        if module.split(".")[0] in ("numpy", "collections", "builtins", "copyreg", "_codecs"):
            return super().find_class(module, name)
        return type(name, (_Stub,), {})


@dataclass(frozen=True)
class Buffer:
    """One run's assembly buffer in time order (``T`` steps) and its model's data."""

    obs: np.ndarray  # [T, 3N] int: the observation each step returned
    action: np.ndarray  # [T, 3] int: the stored (augmented) action
    reward: np.ndarray  # [T] float
    done: np.ndarray  # [T] bool: the step ended an episode (step 0: unknown, False)
    start_timesteps: int  # the model's step count before this rollout
    policy: dict[str, np.ndarray]  # the saved disassembly policy's weights


def load(repo: Path, bricks: int, seed: int) -> Buffer:
    """Read one run's ``last_model.zip``."""
    archive = zipfile.ZipFile(
        io.BytesIO(read_bytes(repo, run_path(bricks, seed, "last_model.zip")))
    )
    data = json.loads(archive.read("data"))
    pickled = base64.b64decode(data["rollout_buffer_bw"][":serialized:"])
    state = _Unpickler(io.BytesIO(pickled)).load().__dict__
    # get() flattened the arrays SB3 lists in _tensor_names ([T, 1, ...] -> [T, ...]); rewards
    # and episode starts keep their env axis. All are in the flipped order.
    obs = np.asarray(state["observations"]).reshape(ROLLOUT, -1)[::-1].astype(int)
    action = np.asarray(state["actions"]).reshape(ROLLOUT, 3)[::-1].astype(int)
    reward = np.asarray(state["rewards"]).reshape(ROLLOUT)[::-1]
    starts = np.asarray(state["episode_starts"]).reshape(ROLLOUT)[::-1] > 0
    done = np.concatenate([[False], starts[:-1]])
    import torch

    weights = torch.load(io.BytesIO(archive.read("policy.pth")), map_location="cpu")
    policy = {k: v.numpy().astype(np.float64) for k, v in weights.items()}
    return Buffer(obs, action, reward, done, int(data["num_timesteps"]) - ROLLOUT, policy)


def target_probability(
    policy: dict[str, np.ndarray], obs: np.ndarray, target: tuple[int, int], bricks: int
) -> np.ndarray:
    """The saved disassembly policy's probability of branches 1 and 2 being ``target`` at each
    observation [K, 3N] (SB3's MlpPolicy: two tanh layers of 64, logits of the three
    branches side by side)."""
    h = obs.astype(np.float64)
    for layer in (0, 2):
        w, b = (
            policy[f"mlp_extractor.policy_net.{layer}.weight"],
            policy[f"mlp_extractor.policy_net.{layer}.bias"],
        )
        h = np.tanh(h @ w.T + b)
    logits = h @ policy["action_net.weight"].T + policy["action_net.bias"]
    prob = 1.0
    for offset, size, value in ((bricks, bricks, target[0]), (2 * bricks, POSITIONS, target[1])):
        branch = logits[:, offset : offset + size]
        branch = np.exp(branch - branch.max(axis=1, keepdims=True))
        prob = prob * branch[:, value] / branch.sum(axis=1)
    return np.asarray(prob)


def full_obs(bricks: int) -> np.ndarray:
    """The disassembly start: every goal connection made."""
    rows = [[0, -1, -1]] + [[1, p, q] for p, q in GOALS[bricks][1:]]  # type: ignore[misc]
    return np.asarray(rows, dtype=int).reshape(-1)


def removed(obs: np.ndarray, brick: int) -> np.ndarray:
    """The disassembly rule: ``brick`` comes off if it is connected and nothing sits on it."""
    table = obs.reshape(-1, 3)
    if table[brick, 0] != 1 or np.any((table[:, 0] == 1) & (table[:, 1] == brick)):
        return obs
    out = table.copy()
    out[brick] = (0, -1, -1)
    return out.reshape(-1)


@dataclass(frozen=True)
class Counts:
    """What one buffer shows."""

    removals: int
    removals_goal: int
    failed: int
    failed_stale: int
    ends: int
    ends_zero: int
    zero_probability: float  # the policy's mean probability of (0, 0) at those ends
    inconsistent: tuple[int, ...]  # steps whose stored observation does not follow
    after_eval: tuple[int, ...]  # the first steps after an evaluation


def count(buf: Buffer, bricks: int) -> Counts:
    """The counts of one run (what needs the step before from step 1: step 0's is in an
    earlier rollout)."""
    goals, t = GOALS[bricks], np.arange(1, ROLLOUT)
    ok = buf.reward > 0.05
    brick, pair = buf.action[:, 0], buf.action[:, 1:]
    goal = np.asarray([goals[b] if goals[b] is not None else (-9, -9) for b in brick])
    fail = t[~ok[1:]]
    stale = np.all(buf.action[fail, 1:] == buf.action[fail - 1, 1:], axis=1)
    ends = fail[buf.done[fail]]
    zero = np.all(buf.action[ends, 1:] == 0, axis=1)
    # The stored observation before step ends[i] is the last one of its episode.
    prob = target_probability(buf.policy, buf.obs[ends - 1], (0, 0), bricks)
    start, inconsistent = full_obs(bricks), []
    for i in t:
        expect = start if buf.done[i] else removed(buf.obs[i - 1], int(buf.action[i, 0]))
        if not np.array_equal(expect, buf.obs[i]):
            inconsistent.append(int(i))
    # EvalCallback runs when the step count reaches a multiple of 1000, after that step.
    after = [i + 1 for i in range(ROLLOUT - 1) if (buf.start_timesteps + i + 1) % EVAL_FREQ == 0]
    return Counts(
        removals=int(ok.sum()),
        removals_goal=int(np.all(pair[ok] == goal[ok], axis=1).sum()),
        failed=int(fail.size),
        failed_stale=int(stale.sum()),
        ends=int(ends.size),
        ends_zero=int(zero.sum()),
        zero_probability=float(prob.mean()) if prob.size else float("nan"),
        inconsistent=tuple(inconsistent),
        after_eval=tuple(after),
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--repo",
        type=Path,
        required=True,
        help="a clone of imb-hsu/reverse-rl (work tree or git directory)",
    )
    args = parser.parse_args(argv)
    try:
        read_bytes(args.repo, run_path(5, 100, "last_model.zip"))
    except (subprocess.CalledProcessError, FileNotFoundError, NotADirectoryError):
        print(
            f"error: {args.repo} holds no published RRL run ({run_path(5, 100, '')})",
            file=sys.stderr,
        )
        return 2
    total: dict[str, int] = {}
    for bricks in (5, 10):
        rows = []
        for seed in SEEDS:
            c = count(load(args.repo, bricks, seed), bricks)
            rows.append(c)
            elsewhere = [i for i in c.inconsistent if i not in c.after_eval]
            hit = [i for i in c.after_eval if i in c.inconsistent]
            print(
                f"{bricks:2d} bricks seed {seed}: removals with their goal {c.removals_goal}/"
                f"{c.removals}; failed removals equal to the previous entry {c.failed_stale}/"
                f"{c.failed} ({100 * c.failed_stale / c.failed:.1f}%); failed episode ends "
                f"carrying (0, 0) {c.ends_zero}/{c.ends} (policy's P(0, 0) there "
                f"{100 * c.zero_probability:.1f}%); inconsistent observations after the "
                f"evaluations {len(hit)}/{len(c.after_eval)} (steps {hit}), elsewhere "
                f"{len(elsewhere)}"
            )
        sums = {
            f: sum(getattr(c, f) for c in rows)
            for f in ("removals", "removals_goal", "failed", "failed_stale", "ends", "ends_zero")
        }
        after = sum(len(set(c.after_eval) & set(c.inconsistent)) for c in rows)
        odd = sum(len(set(c.inconsistent) - set(c.after_eval)) for c in rows)
        prob = np.mean([c.zero_probability for c in rows])
        print(
            f"{bricks:2d} bricks, 8 runs: removals with their goal {sums['removals_goal']}/"
            f"{sums['removals']}; failed removals equal to the previous entry "
            f"{sums['failed_stale']}/{sums['failed']} "
            f"({100 * sums['failed_stale'] / sums['failed']:.1f}%); failed episode ends "
            f"carrying (0, 0) {sums['ends_zero']}/{sums['ends']} (policy's mean P(0, 0) "
            f"{100 * prob:.1f}%); inconsistent observations after the evaluations {after}, "
            f"elsewhere {odd}"
        )
        for key, value in sums.items():
            total[key] = total.get(key, 0) + value
        total["after"] = total.get("after", 0) + after
    print(
        f"all 16 runs: removals with their goal {total['removals_goal']}/{total['removals']}; "
        f"inconsistent observations after the evaluations {total['after']}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
