"""Second referee: the authors' unchanged files on their own versions (SB3 1.6.2, gym 0.21).

``benchmarks/published_rrl.py`` ports the reference's ``RPPO`` to current SB3 and
Gymnasium. This script checks that port against the original: it imports the
authors' ``main.py``, ``RPPO.py``, ``CallbackActions.py``, ``StepInfoChannel.py``
and ``MaskInfoChannel.py`` unchanged from ``--reference-code DIR`` (their
``python/`` folder) and runs ``main.py``'s mode 3, ``backwards_then_forwards``,
itself, seed by seed, exactly as ``run_experiments.sh`` did
(``main.py RPPO <bricks> 50000 3 <seed>``).

What the authors' files import but this machine lacks is replaced by small
stand-ins put in ``sys.modules`` before the import:

- ``mlagents_envs``: ``UnityEnvironment`` only remembers its side channels; the
  side-channel base class and ``IncomingMessage`` carry integers; the engine
  and environment-parameter channels keep what ``create_unity_env`` sets.
- ``gym_unity``: ``UnityToGymWrapper`` returns :class:`BrickAgent`, a gym 0.21
  env that follows ``RLAgent.cs`` and ``Block.cs`` (connect, disconnect, reward
  0.1 by ``SetReward``, the episode end one step after the last removal, the
  side-channel message on every removal when ``virtualactions`` is set) and
  ``UnityToGymWrapper``'s API (``done`` with no ``TimeLimit.truncated`` at the
  decision limit: 50 for 5 bricks, 1000 for 10). It reads ``reverse`` and
  ``virtualactions`` from the parameter channel at every episode start, as
  ``OnEpisodeBegin`` does, and hands the removal message to the authors'
  ``StepInfoChannel``, which writes ``main.py``'s ``fakeactions``.
- ``sb3_contrib`` (``MaskablePPO``, ``TRPO``, ``ActionMasker``), unused by mode 3.

Four things are changed from outside, none of which touches training: the
logger drops its TensorBoard output (not installed), the two final
``evaluate_policy`` calls of ``main.py`` are recorded, each seed runs in its
own temporary working folder (``main.py`` writes its logs and models relative
to it), and ``TORCH_FORCE_NO_WEIGHTS_ONLY_LOAD=1`` lets SB3 1.6.2's
``policy.load`` read the saved assembly policy under torch >= 2.6. The
per-seed JSON has the same fields as ``published_rrl.py``'s; the assembly
learner's diagnostics are read from the run's own ``progress.csv``.

``--side-channel`` picks what the Unity side sends. ``source`` (the default)
is ``RLAgent.cs`` as committed: one message per successful removal, so after a
failed removal ``fakeactions`` keeps the previous removal's values.
``every-step`` also sends the action's own ``(target, position)`` at the start
of every ``OnActionReceived`` (the call that ``RLAgent.cs`` has commented out),
so a failed removal keeps the sampled branches. The assembly buffers saved in
the published runs' ``last_model.zip`` files show the second behaviour: every
successful removal there carries its ``(parent, position)``, but the failed
removals carry the stale values only as often as chance would have it.

Why this is a separate script with its own copy of the rules: the package needs
numpy 2 and JAX, SB3 1.6.2 needs gym 0.21 and numpy 1, so the two cannot share
one environment. This script imports nothing from the package. Its venv::

    python3.11 -m venv sb3-162 && . sb3-162/bin/activate
    pip install "setuptools<66" "wheel<0.40" "pip<24.1"
    pip install --no-build-isolation gym==0.21.0
    pip install torch==2.13.0 "numpy<2" stable-baselines3==1.6.2

and its runs (8 seeds each, resumable like ``published_rrl.py``)::

    python benchmarks/published_rrl_sb3_162.py --reference-code CODE/python --bricks 5 \\
        --seeds 8 --workers 2 --out benchmarks/results/published_rrl_sb3_162_5.json
    python benchmarks/published_rrl_sb3_162.py --reference-code CODE/python --bricks 10 \\
        --seeds 8 --workers 2 --out benchmarks/results/published_rrl_sb3_162_10.json
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import importlib.metadata
import importlib.util
import json
import multiprocessing
import os
import platform
import sys
import tempfile
import time
import types
import uuid
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import numpy as np

SEEDS = [100 * (i + 1) for i in range(16)]
GOALS = {
    5: [None, (0, 2), (0, 6), (1, 3), (2, 5)],
    10: [None, (0, 2), (0, 6), (1, 3), (2, 5), (3, 1), (3, 6), (4, 6), (6, 1), (7, 2)],
}
"""``RLAgent.Start``'s goal connections: ``goal[i] = (parent, position)``."""
DECISIONS = {5: 50, 10: 1000}
"""``MaxStep`` / ``DecisionPeriod`` of the Unity scenes (1000/20 and 1000/1)."""
STEP_INFO_CHANNEL = uuid.UUID("621f0a70-4f87-11ea-a6bf-784f4387d1f6")
DIAGNOSTICS = (
    "approx_kl",
    "clip_fraction",
    "entropy_loss",
    "value_loss",
    "policy_gradient_loss",
    "explained_variance",
    "loss",
)


# --------------------------------------------------------------------------------------------
# RLAgent.cs behind UnityToGymWrapper
# --------------------------------------------------------------------------------------------


def brick_agent_class() -> type:
    """:class:`BrickAgent`, made once gym is importable (only in the SB3 1.6.2 venv)."""
    import gym

    class BrickAgent(gym.Env):
        """``RLAgent.cs`` (with ``Block.cs``) as ``UnityToGymWrapper`` shows it."""

        def __init__(self, unity: UnityEnvironment, side_channel: str = "source"):
            self.unity = unity
            self.every_step = side_channel == "every-step"
            n = unity.n_bricks
            self.n = n
            self.goal = GOALS[n]
            self.max_decisions = DECISIONS[n]
            self.reward_value = float(np.float32(0.1))
            self.observation_space = gym.spaces.Box(-np.inf, np.inf, (3 * n,), np.float32)
            self.action_space = gym.spaces.MultiDiscrete([n, n, 7])
            self.reset()  # UnityToGymWrapper resets once when it is made

        # OnEpisodeBegin
        def _episode_begin(self) -> None:
            parameters = self.unity.parameters()
            self.reverse = bool(parameters.get("reverse", 0.0))
            self.virtual = bool(parameters.get("virtualactions", 0.0))
            self.end_next_step = False
            self.connected = [False] * self.n
            self.parent = [-1] * self.n
            self.position = [-1] * self.n
            if self.reverse:
                for i, goal in enumerate(self.goal):
                    if goal is not None:
                        self._connect_with_block(i, *goal)
            self.decisions = 0

        def _connect_with_block(self, b: int, w: int, p: int) -> None:  # Block.ConnectWithBlock
            self.connected[b], self.parent[b], self.position[b] = True, w, p

        def _get_connected_block(self, b: int) -> int:
            return next((i for i in range(self.n) if self.parent[i] == b), -1)

        def _connect_block(self, b: int, w: int, p: int) -> list[tuple[int, int]]:
            """``ConnectBlock``: the reward it sets and the side-channel messages it sends."""
            messages: list[tuple[int, int]] = []
            if not self.reverse:
                if b == w or self.connected[b] or self.goal[b] is None or self.goal[b] != (w, p):
                    return messages
                self._connect_with_block(b, w, p)
                self.reward = self.reward_value
            else:
                if not self.connected[b] or self._get_connected_block(b) != -1:
                    return messages
                self.reward = self.reward_value
                if self.virtual:
                    messages.append((self.parent[b], self.position[b]))
                self.connected[b], self.parent[b], self.position[b] = False, -1, -1
            return messages

        def _completed(self) -> bool:  # CheckIfCompleted's test
            if self.reverse:
                return not any(self.connected)
            for i, goal in enumerate(self.goal):
                if goal is None and self.connected[i]:
                    return False
                if goal is not None and (self.parent[i], self.position[i]) != goal:
                    return False
            return True

        def _obs(self) -> np.ndarray:
            out = np.zeros(3 * self.n, dtype=np.float32)
            for i in range(self.n):
                out[3 * i : 3 * i + 3] = (
                    float(self.connected[i]),
                    self.parent[i],
                    self.position[i],
                )
            return out

        def reset(self) -> np.ndarray:
            self._episode_begin()
            return self._obs()

        def step(self, action: Any) -> tuple[np.ndarray, float, bool, dict[str, Any]]:
            b, w, p = (int(x) for x in np.asarray(action).reshape(-1))
            self.reward = 0.0
            done = False
            messages = [(w, p)] if self.every_step and self.reverse and self.virtual else []
            messages += self._connect_block(b, w, p)  # OnActionReceived
            if self.end_next_step:
                done = True  # EndEpisode (the next episode begins at reset)
            elif self._completed():
                if self.reverse:
                    self.end_next_step = True
                else:
                    done = True
            self.decisions += 1
            if self.decisions >= self.max_decisions:
                done = True  # MaxStep: done, and gym_unity says nothing of a time limit
            obs = self._obs()
            self.unity.deliver(messages)
            return obs, self.reward, done, {}

        def seed(self, seed: int | None = None) -> list[int | None]:
            return [seed]

        def close(self) -> None:
            self.unity.close()

    return BrickAgent


# --------------------------------------------------------------------------------------------
# Stand-ins for mlagents_envs, gym_unity and sb3_contrib
# --------------------------------------------------------------------------------------------


class IncomingMessage:
    def __init__(self, values: list[int]):
        self.values = list(values)

    def read_int32(self, default_value: int = 0) -> int:
        return self.values.pop(0) if self.values else default_value

    def get_raw_bytes(self) -> bytes:
        return bytes(self.values)


class OutgoingMessage:
    def write_string(self, data: str) -> None:
        pass


class SideChannel:
    def __init__(self, channel_id: uuid.UUID):
        self._channel_id = channel_id

    @property
    def channel_id(self) -> uuid.UUID:
        return self._channel_id

    def queue_message_to_send(self, msg: OutgoingMessage) -> None:
        pass


class EngineConfigurationChannel(SideChannel):
    def __init__(self) -> None:
        super().__init__(uuid.UUID("e951342c-4f7e-11ea-b238-784f4387d1f7"))

    def set_configuration_parameters(self, **kwargs: Any) -> None:
        pass


class EnvironmentParametersChannel(SideChannel):
    def __init__(self) -> None:
        super().__init__(uuid.UUID("534c891e-810f-11ea-a9d0-822485860400"))
        self.values: dict[str, float] = {}

    def set_float_parameter(self, key: str, value: float) -> None:
        self.values[key] = float(value)


class UnityEnvironment:
    def __init__(
        self,
        file_name: str,
        no_graphics: bool = True,
        side_channels: list[SideChannel] | None = None,
        **kwargs: Any,
    ):
        tail = file_name.rsplit("_", 1)[-1]  # main.py's PATH_EVN_5, _10, _25
        self.n_bricks = int(tail) if tail.isdigit() else 5
        self.side_channels = list(side_channels or [])

    def parameters(self) -> dict[str, float]:
        for channel in self.side_channels:
            if isinstance(channel, EnvironmentParametersChannel):
                return channel.values
        return {}

    def deliver(self, messages: list[tuple[int, int]]) -> None:
        for channel in self.side_channels:
            if channel.channel_id == STEP_INFO_CHANNEL:
                for message in messages:
                    channel.on_message_received(IncomingMessage(list(message)))  # type: ignore[attr-defined]

    def close(self) -> None:
        pass


def _unavailable(name: str) -> type:
    def init(self: Any, *args: Any, **kwargs: Any) -> None:
        raise RuntimeError(f"{name} is a stand-in; mode 3 does not use it")

    return type(name, (), {"__init__": init})


def install_stand_ins(side_channel: str = "source") -> None:
    """Put the stand-ins into ``sys.modules`` under the names the authors' files import."""
    brick_agent = brick_agent_class()

    def unity_to_gym_wrapper(unity_env: UnityEnvironment, *args: Any, **kwargs: Any) -> Any:
        return brick_agent(unity_env, side_channel)

    def module(name: str, **attrs: Any) -> None:
        mod = types.ModuleType(name)
        mod.__dict__.update(attrs)
        mod.__path__ = []  # type: ignore[attr-defined]  (importable as a package)
        sys.modules[name] = mod

    module("mlagents_envs")
    module("mlagents_envs.environment", UnityEnvironment=UnityEnvironment)
    module("mlagents_envs.side_channel")
    module(
        "mlagents_envs.side_channel.side_channel",
        SideChannel=SideChannel,
        IncomingMessage=IncomingMessage,
        OutgoingMessage=OutgoingMessage,
    )
    module(
        "mlagents_envs.side_channel.engine_configuration_channel",
        EngineConfigurationChannel=EngineConfigurationChannel,
    )
    module(
        "mlagents_envs.side_channel.environment_parameters_channel",
        EnvironmentParametersChannel=EnvironmentParametersChannel,
    )
    module("gym_unity")
    module("gym_unity.envs", UnityToGymWrapper=unity_to_gym_wrapper)
    module("sb3_contrib", MaskablePPO=_unavailable("MaskablePPO"), TRPO=_unavailable("TRPO"))
    module("sb3_contrib.common")
    module("sb3_contrib.common.wrappers", ActionMasker=_unavailable("ActionMasker"))


def import_reference(code: Path, side_channel: str = "source") -> types.ModuleType:
    """The authors' ``main.py`` (and through it the other files), unchanged."""
    install_stand_ins(side_channel)
    sys.path.insert(0, str(code))
    spec = importlib.util.spec_from_file_location("reference_main", code / "main.py")
    assert spec is not None and spec.loader is not None
    main = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(main)
    return main


# --------------------------------------------------------------------------------------------
# One seed: main.backwards_then_forwards
# --------------------------------------------------------------------------------------------


def episodes(rewards: list[float], lengths: list[int], bricks: int) -> dict[str, Any]:
    best = 0.1 * (bricks - 1)
    norm = [float(r) / best for r in rewards]
    return {
        "return_normalized": norm,
        "length": [int(n) for n in lengths],
        "bricks_short": [round((1.0 - x) * (bricks - 1)) for x in norm],
    }


def outcome(per_episode: dict[str, Any]) -> tuple[float, float]:
    norm = per_episode["return_normalized"]
    return float(np.mean(norm)), float(np.mean([s == 0 for s in per_episode["bricks_short"]]))


def run_seed(
    code: str, bricks: str, steps: int, seed: int, side_channel: str = "source"
) -> dict[str, Any]:
    """``main.py RPPO <bricks> <steps> 3 <seed>`` in a temporary working folder."""
    # SB3 1.6.2's policy.load predates torch 2.6's weights-only default for torch.load.
    os.environ["TORCH_FORCE_NO_WEIGHTS_ONLY_LOAD"] = "1"
    import torch

    torch.set_num_threads(1)
    n = int(bricks)
    start = time.perf_counter()
    here = os.getcwd()
    with tempfile.TemporaryDirectory() as tmp:
        os.chdir(tmp)
        try:
            main = import_reference(Path(code).resolve(), side_channel)
            recorded: list[tuple[list[float], list[int]]] = []
            evaluate_policy, configure = main.evaluate_policy, main.configure

            def recording_evaluate_policy(*args: Any, **kwargs: Any) -> Any:
                result = evaluate_policy(*args, **kwargs)
                recorded.append(result)
                return result

            main.evaluate_policy = recording_evaluate_policy
            main.configure = lambda folder, formats: configure(
                folder, [f for f in formats if f != "tensorboard"]
            )
            main.LOG_PATH = "logs/"
            with open("stdout.log", "w") as log, contextlib.redirect_stdout(log):
                main.backwards_then_forwards(main.RPPO, n, steps, seed)
            run = Path("logs") / f"RPPO_BW_Then_FW_{n}_{seed}"
            with np.load(run / "evaluations.npz") as ev:
                curve = [
                    [int(t), float(np.mean(r)) / (0.1 * (n - 1))]
                    for t, r in zip(ev["timesteps"], ev["results"], strict=True)
                ]
            diagnostics, rollout = [], []
            with (run / "progress.csv").open() as f:
                for row in csv.DictReader(f):
                    if row.get("rollout/ep_len_mean"):
                        rollout.append(
                            {
                                "timesteps": int(float(row["time/total_timesteps"])),
                                "ep_len_mean": float(row["rollout/ep_len_mean"]),
                                "ep_rew_mean": float(row["rollout/ep_rew_mean"]),
                            }
                        )
                    if row.get("train/approx_kl"):
                        diagnostics.append(
                            {
                                "logged_at": int(float(row["time/total_timesteps"])),
                                "assembly": {
                                    k: float(row[f"train/{k}"])
                                    for k in DIAGNOSTICS
                                    if row.get(f"train/{k}")
                                },
                            }
                        )
        finally:
            os.chdir(here)
    (dis_r, dis_l), (asm_r, asm_l) = recorded
    dis_ep, asm_ep = episodes(dis_r, dis_l, n), episodes(asm_r, asm_l, n)
    dis_ret, dis_ok = outcome(dis_ep)
    asm_ret, asm_ok = outcome(asm_ep)
    return {
        "seed": seed,
        "assembly_return": asm_ret,
        "disassembly_return": dis_ret,
        "assembly_success": asm_ok,
        "disassembly_success": dis_ok,
        "wall_seconds": time.perf_counter() - start,
        "assembly_episodes": asm_ep,
        "disassembly_episodes": dis_ep,
        "disassembly_eval_curve": curve,
        "diagnostics": diagnostics,
        "rollout": rollout,
    }


# --------------------------------------------------------------------------------------------
# Seeds, the JSON and the summary
# --------------------------------------------------------------------------------------------


def machine() -> dict[str, Any]:
    out: dict[str, Any] = {"python": platform.python_version()}
    for package in ("stable-baselines3", "torch", "gym", "numpy"):
        try:
            out[package.replace("-", "_")] = importlib.metadata.version(package)
        except importlib.metadata.PackageNotFoundError:
            out[package.replace("-", "_")] = "unknown"
    out.update(platform=platform.platform(), machine=platform.machine(), cpus=os.cpu_count())
    return out


def published(bricks: int) -> dict[str, dict[str, float]]:
    """The published per-seed final returns of RRL (the package's copy of the CSV)."""
    path = Path(__file__).resolve().parents[1] / "src/reverse_rl/data/final_evaluations.csv"
    if not path.is_file():
        return {}
    out: dict[int, dict[str, list[float]]] = {}
    with path.open() as f:
        for row in csv.DictReader(f):
            if row["method"] == "rrl" and int(row["bricks"]) == bricks:
                seed = out.setdefault(int(row["seed"]), {"assembly": [], "disassembly": []})
                seed[row["evaluated_on"]].append(float(row["eval_return_normalized"]))
    return {str(s): {k: float(np.mean(v)) for k, v in d.items()} for s, d in sorted(out.items())}


def summarize(per_seed: list[dict[str, Any]], bricks: int) -> dict[str, Any]:
    out: dict[str, Any] = {"seeds": len(per_seed)}
    for task in ("disassembly", "assembly"):
        returns = [r[f"{task}_return"] for r in per_seed]
        out[task] = {
            "return_mean": float(np.mean(returns)) if returns else None,
            "return_std": float(np.std(returns)) if returns else None,
            "seeds_solved": sum(r[f"{task}_success"] == 1.0 for r in per_seed),
            "failed_bricks_short": {
                str(r["seed"]): sorted(set(r[f"{task}_episodes"]["bricks_short"]))
                for r in per_seed
                if r[f"{task}_success"] < 1.0
            },
        }
    if per_seed:
        out["wall_seconds_per_seed"] = float(np.mean([r["wall_seconds"] for r in per_seed]))
        kl = [d["assembly"]["approx_kl"] for r in per_seed for d in r["diagnostics"]]
        out["assembly_approx_kl_median"] = float(np.median(kl)) if kl else None
        out["assembly_approx_kl_max"] = float(np.max(kl)) if kl else None
    out["published"] = published(bricks)
    return out


def atomic_write_text(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument(
        "--reference-code",
        required=True,
        metavar="DIR",
        help="the authors' python/ folder (main.py, RPPO.py, ...)",
    )
    parser.add_argument("--bricks", default="5", choices=["5", "10"])
    parser.add_argument("--steps", type=int, default=50_000)
    parser.add_argument("--seeds", type=int, default=8)
    parser.add_argument("--workers", type=int, default=2, help="processes (one seed each)")
    parser.add_argument("--out", default=None, help="JSON path (default benchmarks/results/)")
    parser.add_argument(
        "--side-channel",
        default="source",
        choices=["source", "every-step"],
        help="what Unity sends: RLAgent.cs as committed, or also every action's"
        " (target, position), as the published runs' saved buffers show",
    )
    args = parser.parse_args(argv)
    if not 1 <= args.seeds <= len(SEEDS):
        parser.error(f"--seeds must be 1..{len(SEEDS)}")
    code = Path(args.reference_code)
    missing = [
        f
        for f in (
            "main.py",
            "RPPO.py",
            "CallbackActions.py",
            "StepInfoChannel.py",
            "MaskInfoChannel.py",
        )
        if not (code / f).is_file()
    ]
    if missing:
        parser.error(f"--reference-code {code} lacks {', '.join(missing)}")
    suffix = "" if args.side_channel == "source" else "_every_step"
    out = Path(args.out or f"benchmarks/results/published_rrl_sb3_162_{args.bricks}{suffix}.json")
    seeds = SEEDS[: args.seeds]
    config = {
        "bricks": args.bricks,
        "steps": args.steps,
        "eval_freq": 1000,
        "switches": "the authors' main.py mode 3, unchanged",
        "side_channel": args.side_channel,
    }

    data: dict[str, Any] = json.loads(out.read_text()) if out.is_file() else {}
    if data.get("config") != config:
        data = {"config": config, "per_seed": {}}
    shown = ["--reference-code", "CODE/python"]
    rest = sys.argv[1:] if argv is None else list(argv)
    for i, a in enumerate(rest):  # the command without this machine's path of the code folder
        if a.startswith("--reference-code") or (i and rest[i - 1] == "--reference-code"):
            continue
        shown.append(a)
    data["command"] = "python benchmarks/published_rrl_sb3_162.py " + " ".join(shown)
    data["machine"] = machine()

    def write() -> None:
        done = [data["per_seed"][str(s)] for s in seeds if str(s) in data["per_seed"]]
        data["summary"] = summarize(done, int(args.bricks))
        atomic_write_text(out, json.dumps(data, indent=1))

    todo = [s for s in seeds if str(s) not in data["per_seed"]]
    if todo:
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=args.workers, mp_context=context) as pool:
            futures = {
                pool.submit(run_seed, str(code), args.bricks, args.steps, s, args.side_channel): s
                for s in todo
            }
            for fut in as_completed(futures):
                result = fut.result()
                data["per_seed"][str(futures[fut])] = result
                write()
                print(
                    f"seed {result['seed']}: disassembly {result['disassembly_return']:.2f}"
                    f"  assembly {result['assembly_return']:.2f}"
                    f"  {result['wall_seconds']:.0f} s",
                    flush=True,
                )
    write()
    s = data["summary"]
    for task in ("disassembly", "assembly"):
        t = s[task]
        if t["return_mean"] is not None:
            print(
                f"{task}: {t['return_mean']:.2f} ± {t['return_std']:.2f}, "
                f"{t['seeds_solved']}/{s['seeds']} seeds solved, "
                f"failed: {t['failed_bricks_short']}"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
