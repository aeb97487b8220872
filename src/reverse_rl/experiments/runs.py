"""Run folders: train in checkpointed chunks, resume exactly, save models, metrics and results.

A run is a :class:`TrainConfig`. :func:`resolve` fills in what the preset
decides and checks everything (the structure is loaded and validated before
JAX compiles anything); :func:`build_trainer` makes the trainer; :func:`train`
runs it in chunks of ``checkpoint_every`` updates, one jitted, vmapped
``lax.scan`` per chunk, and keeps the run folder current after every chunk::

    runs/ppo-assembly-5-paper/
      config.json                 resolved config, versions, machine (written first)
      metrics.csv                 one row per update and seed
      evaluation.csv              final deterministic evaluation, per seed and direction
      checkpoints/latest.msgpack  everything needed to continue (+ latest.json)
      models/last/<direction>.msgpack   policy parameters of every seed (+ .json)
      models/best/<direction>.msgpack   the best evaluated parameters of every seed (+ .json)
      tensorboard/seed_<seed>/    optional event files

Every update is a pure function of the runner, and every chunk runs through
the same compiled program (a shorter last chunk skips its extra steps with a
``lax.cond``), so where a run is cut into chunks, or interrupted and resumed,
never changes its result.

The trainer interface (:class:`~reverse_rl.agents.trainer.Trainer`):
``config.num_updates``, ``config.eval_episodes``, ``init(keys [S])``,
``update(runner) -> (runner, metrics)`` for one seed, ``final_evaluations``,
``policies`` and ``policy_specs``. The ``eval/*`` metrics of an update must
evaluate the policy that collected its rollout (the parameters before that
update): the best models are chosen by them.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import functools
import hashlib
import importlib.metadata
import importlib.util
import io
import json
import os
import platform
import shutil
import signal
import sys
import threading
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from reverse_rl import config as C
from reverse_rl.agents.config import ASSEMBLY_UPDATES, HEADS, REVERSALS, PPOConfig
from reverse_rl.agents.networks import PolicySpec
from reverse_rl.cli import UsageError
from reverse_rl.env.params import REWARD_MODES
from reverse_rl.env.rules import MASKS
from reverse_rl.evaluation import EpisodeStats
from reverse_rl.experiments import presets
from reverse_rl.io import atomic_write_bytes, atomic_write_text
from reverse_rl.structures import PRESETS as STRUCTURE_PRESETS
from reverse_rl.structures import RULES, Structure, default_max_steps, load, validate

ALGOS = ("ppo", "rrl")
"""Training algorithms: direct PPO on one direction, or Reverse RL."""
DIRECTIONS = ("assembly", "disassembly")
EXIT_NONFINITE = 3
"""Exit code of a run stopped by a non-finite loss."""
EXIT_INTERRUPTED = 130
"""Exit code of a run stopped by SIGINT or SIGTERM (after a checkpoint)."""
FORMAT = 1
"""Version of the checkpoint and model file layout."""

EVALUATION_COLUMNS = (
    "seed",
    "evaluated_on",
    "episodes",
    "return_normalized",
    "episode_length",
    "success_rate",
)
"""Columns of ``evaluation.csv`` (``rrl train`` and ``rrl evaluate``)."""

# --------------------------------------------------------------------------------------------
# Config
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """One training run: the task, the learner, the seeds and the run folder."""

    structure: str = dataclasses.field(default="5", metadata={"metavar": "STRUCTURE"})
    """Target structure: a preset name (5, 10, 25) or a .json/.toml file."""
    direction: str = dataclasses.field(default="assembly", metadata={"choices": DIRECTIONS})
    """Task PPO learns (algo ppo; Reverse RL always learns both)."""
    algo: str = dataclasses.field(default="ppo", metadata={"choices": ALGOS})
    """ppo: PPO on the direction; rrl: Reverse RL (disassembly, reversed into assembly)."""
    preset: str = dataclasses.field(default="paper", metadata={"choices": presets.PRESETS})
    """Hyper-parameters and environment settings: paper (the reference's) or fast."""
    rules: str | None = dataclasses.field(default=None, metadata={"choices": RULES})
    """Rule set of the environment; the preset's when not given."""
    mask: str | None = dataclasses.field(default=None, metadata={"choices": MASKS})
    """Action mask of the environment; the preset's when not given."""
    head: str | None = dataclasses.field(default=None, metadata={"choices": tuple(HEADS)})
    """Action head of the policy (same as --ppo.head); the preset's when not given."""
    total_timesteps: int | None = None
    """Environment steps per seed (same as --ppo.total-timesteps); the preset's when not given."""
    reversal: str = dataclasses.field(default="corrected", metadata={"choices": REVERSALS})
    """Reverse RL's reversal: corrected (per episode, sanitized) or reference (the published
    whole-buffer flip, an ablation); the heads and assembly update follow the preset."""
    assembly_update: str | None = dataclasses.field(
        default=None, metadata={"choices": ASSEMBLY_UPDATES}
    )
    """How Reverse RL trains assembly on reversed experience: ppo (the paper's), awr
    (advantage-weighted regression) or bc (cloning); the preset's when not given."""
    reward_mode: str = dataclasses.field(default="per_step", metadata={"choices": REWARD_MODES})
    """per_step (0.1 per successful step, the reference) or completion (the whole reward on
    the step that completes the task)."""
    seeds: int = 8
    """Number of seeds, trained side by side (vmapped)."""
    seed0: int = 100
    """Seed base: the seeds are seed0, 2 seed0, 3 seed0, ... (100, 200, ... like the reference)."""
    max_steps: int | None = None
    """Decisions per episode before truncation; the reference's limit (50 up to 5 bricks,
    else 1000) when not given."""
    out: str | None = dataclasses.field(default=None, metadata={"metavar": "FOLDER"})
    """Run folder; runs/<algo>-<direction>-<structure>-<preset> when not given."""
    checkpoint_every: int = 10
    """Updates per chunk: metrics, models and a checkpoint are written after each chunk."""
    tensorboard: bool = False
    """Also write TensorBoard event files (needs tensorboardX or torch)."""
    force: bool = False
    """Replace the outputs of an existing run in the folder."""
    resume: bool = False
    """Continue the run in the folder from its latest checkpoint."""
    progress: bool | None = None
    """Show a progress bar; by default only when stderr is a terminal."""
    ppo: PPOConfig | None = None
    """PPO hyper-parameters; the preset's when not given. The defaults shown are
    PPOConfig's (the paper preset's); every --ppo.* option given overrides one field
    of the chosen preset."""

    @property
    def seed_values(self) -> tuple[int, ...]:
        """The seeds: ``seed0 * (1, 2, ..., seeds)``."""
        return tuple(self.seed0 * (i + 1) for i in range(self.seeds))

    @property
    def run_dir(self) -> Path:
        """The run folder (``out``, or the default name)."""
        if self.out is not None:
            return Path(self.out)
        name = (
            Path(self.structure).stem if self.structure not in STRUCTURE_PRESETS else self.structure
        )
        task = self.algo if self.algo == "rrl" else f"{self.algo}-{self.direction}"
        return Path("runs") / f"{task}-{name}-{self.preset}"


RUN_CONTROL = ("out", "checkpoint_every", "tensorboard", "force", "resume", "progress")
"""Fields that change how a run is carried out, not what it computes."""


def _ppo_option(message: str) -> str:
    """``--ppo.<field>: message`` for a PPOConfig.validate message naming its field."""
    names = [f.name for f in dataclasses.fields(PPOConfig)]
    # The subject of the message first: "minibatch_size ... must divide num_envs * ...".
    named = [n for n in names if message.startswith(n)] or [
        n for n in names if f" {n} " in f" {message} "
    ]
    if named:
        return f"{C.option_name('ppo.' + named[0])}: {message}"
    return f"ppo options: {message}"


def resolve(cfg: TrainConfig, ppo_overrides: Mapping[str, Any] | None = None) -> TrainConfig:
    """``cfg`` with every preset-dependent field filled in, checked.

    The PPO config is ``cfg.ppo`` or, when None, the preset's for this
    structure, algo and direction; ``head`` and ``total_timesteps`` apply to
    it when given, then ``ppo_overrides`` (a :func:`~reverse_rl.config.to_dict`
    shaped mapping of PPOConfig fields, e.g. the ``--ppo.*`` options). Raises
    :class:`UsageError` (or ``StructureError``) in one line naming the option.
    Resolving a resolved config changes nothing.
    """
    for name, allowed in (("direction", DIRECTIONS), ("algo", ALGOS), ("preset", presets.PRESETS)):
        if getattr(cfg, name) not in allowed:
            raise UsageError(
                f"{C.option_name(name)}: invalid choice {getattr(cfg, name)!r} "
                f"(choose from {', '.join(allowed)})"
            )
    env_defaults = presets.env_settings(cfg.preset)
    rules = cfg.rules if cfg.rules is not None else env_defaults["rules"]
    mask = cfg.mask if cfg.mask is not None else env_defaults["mask"]
    if rules not in RULES:
        raise UsageError(f"--rules: invalid choice {rules!r} (choose from {', '.join(RULES)})")
    if mask not in MASKS:
        raise UsageError(f"--mask: invalid choice {mask!r} (choose from {', '.join(MASKS)})")
    structure = load(cfg.structure, rules=rules)
    for name in ("seeds", "seed0", "checkpoint_every", "max_steps", "total_timesteps"):
        value = getattr(cfg, name)
        if value is not None and value < 1:
            raise UsageError(f"{C.option_name(name)}: must be at least 1, got {value}")
    if cfg.head is not None and cfg.head not in HEADS:
        raise UsageError(f"--head: invalid choice {cfg.head!r} (choose from {', '.join(HEADS)})")
    if cfg.force and cfg.resume:
        raise UsageError("--force and --resume exclude each other")

    ppo = cfg.ppo
    if ppo is None:
        ppo = presets.ppo_config(cfg.preset, structure.n_bricks, cfg.algo, cfg.direction)
    shortcuts: dict[str, Any] = {"head": cfg.head, "total_timesteps": cfg.total_timesteps}
    ppo = dataclasses.replace(ppo, **{k: v for k, v in shortcuts.items() if v is not None})
    ppo = C.from_dict(PPOConfig, dict(ppo_overrides or {}), base=ppo, prefix="ppo.")
    try:
        ppo.validate()
    except ValueError as exc:
        raise UsageError(_ppo_option(str(exc))) from None
    return dataclasses.replace(
        cfg,
        rules=rules,
        mask=mask,
        head=ppo.head,
        total_timesteps=ppo.total_timesteps,
        max_steps=cfg.max_steps
        if cfg.max_steps is not None
        else default_max_steps(structure.n_bricks),
        out=str(cfg.run_dir),
        ppo=ppo,
    )


def load_structure(cfg: TrainConfig) -> Structure:
    """The run's structure, validated under its rules (``cfg`` resolved)."""
    return load(cfg.structure, rules=cfg.rules or "reference")


def config_hash(cfg: TrainConfig, structure: Structure) -> str:
    """A fingerprint of what a run computes: the resolved config (run-control fields
    left out) and the structure's connections, so an edited structure file counts."""
    return hashlib.sha256(_hashed_json(cfg, structure).encode()).hexdigest()[:16]


def _hashed_json(cfg: TrainConfig, structure: Structure) -> str:
    data = {k: v for k, v in C.to_dict(cfg).items() if k not in RUN_CONTROL}
    data["structure_goal"] = structure.to_dict()["goal"]
    return json.dumps(data, sort_keys=True)


def build_trainer(cfg: TrainConfig) -> Any:
    """The trainer of ``cfg`` (resolved here if it is not yet), before anything compiles."""
    cfg = resolve(cfg)
    assert cfg.ppo is not None and cfg.rules is not None and cfg.mask is not None  # resolved
    structure = load_structure(cfg)
    if cfg.algo == "rrl":
        try:
            from reverse_rl.agents.reverse import make_rrl_train
        except ImportError as exc:  # the module, or its entry point, missing
            if exc.name not in ("reverse_rl.agents.reverse", None):
                raise
            raise UsageError("algo rrl is not available") from None
        try:
            rrl = presets.rrl_config(cfg.preset, cfg.reversal, cfg.ppo, cfg.assembly_update)
            from reverse_rl.env import make

            env, env_params = make(
                "disassembly", structure, rules=cfg.rules, mask=cfg.mask,
                max_steps=cfg.max_steps, reward_mode=cfg.reward_mode,
            )  # fmt: skip
            return make_rrl_train(rrl, env, env_params)
        except ValueError as exc:
            raise UsageError(str(exc)) from None

    from reverse_rl.agents.ppo import make_train
    from reverse_rl.env import make

    env, env_params = make(
        cfg.direction, structure, rules=cfg.rules, mask=cfg.mask, max_steps=cfg.max_steps,
        reward_mode=cfg.reward_mode,
    )  # fmt: skip
    return make_train(cfg.ppo, env, env_params)


def saved_config(run_dir: str | Path) -> TrainConfig | None:
    """The config saved in a run folder's ``config.json``; None if there is none."""
    path = Path(run_dir) / "config.json"
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
        return C.from_dict(TrainConfig, data["config"])
    except (OSError, ValueError, KeyError, TypeError, UsageError) as exc:
        raise UsageError(f"cannot read {path}: {_reason(exc)}") from None


def _reason(exc: BaseException) -> str:
    text = str(exc).splitlines()[0] if str(exc) else ""
    return text or type(exc).__name__


# --------------------------------------------------------------------------------------------
# Versions
# --------------------------------------------------------------------------------------------


@functools.cache
def versions(extra: Sequence[str] = ()) -> dict[str, str]:
    """Versions of Python and of the packages that decide a run's numbers (and ``extra``)."""
    out = {"python": platform.python_version()}
    for package in ("jax", "jaxlib", "numpy", "flax", "optax", "reverse-rl", *extra):
        try:
            out[package.replace("-", "_")] = importlib.metadata.version(package)
        except importlib.metadata.PackageNotFoundError:
            out[package.replace("-", "_")] = "unknown"
    return out


def machine() -> dict[str, Any]:
    """Where the run ran."""
    return {
        "platform": platform.platform(),
        "machine": platform.machine(),
        "processor": platform.processor(),
        "cpus": os.cpu_count(),
        "jax_backend": jax.default_backend(),
        "devices": [d.device_kind for d in jax.devices()],
    }


# --------------------------------------------------------------------------------------------
# The jitted chunk
# --------------------------------------------------------------------------------------------


@struct.dataclass
class Best:
    """The best evaluated policy of one seed, by direction."""

    params: dict[str, Any]
    """Policy parameters."""
    score: dict[str, jax.Array]
    """float32 []: their ``eval/return_normalized`` (-inf before any evaluation)."""
    update: dict[str, jax.Array]
    """int32 []: updates they had had."""


def _eval_metric(direction: str, metrics: Mapping[str, Any], policies: int) -> str | None:
    """The metric that evaluates ``direction``'s policy: prefixed, or plain for a lone policy."""
    if f"{direction}/eval/return_normalized" in metrics:
        return f"{direction}/eval/return_normalized"
    if policies == 1 and "eval/return_normalized" in metrics:
        return "eval/return_normalized"
    return None


def _consider(
    best: Best, before: dict[str, Any], metrics: Mapping[str, jax.Array], updates: jax.Array
) -> Best:
    """Keep ``before`` (evaluated by this update's ``eval/*``) where it scores at least the best."""
    params, score, update = dict(best.params), dict(best.score), dict(best.update)
    for d, p in before.items():
        name = _eval_metric(d, metrics, len(before))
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
    """``count`` (at most ``length``) updates of every seed, from update ``start``.

    Steps past ``count`` are skipped by a ``lax.cond`` (their metrics are
    zeros), so one compiled program serves every chunk, the last included.
    """

    def one_seed(carry: tuple[Any, Best]) -> tuple[tuple[Any, Best], dict[str, jax.Array]]:
        def step(carry: tuple[Any, Best], i: jax.Array) -> tuple[Any, dict[str, jax.Array]]:
            runner, best = carry
            before = trainer.policies(runner)
            runner, metrics = trainer.update(runner)
            return (runner, _consider(best, before, metrics, start + i)), metrics

        def body(carry: tuple[Any, Best], i: jax.Array) -> tuple[Any, dict[str, jax.Array]]:
            shapes = jax.eval_shape(step, carry, i)[1]

            def skip(carry: tuple[Any, Best], i: jax.Array) -> tuple[Any, dict[str, jax.Array]]:
                return carry, jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)

            return jax.lax.cond(i < count, step, skip, carry, i)

        return jax.lax.scan(body, carry, jnp.arange(length, dtype=jnp.int32))

    return jax.vmap(one_seed)(carry)


_chunk_jitted = jax.jit(_chunk, static_argnames=("length",))
_final_evaluations = jax.jit(lambda trainer, runner: jax.vmap(trainer.final_evaluations)(runner))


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


# --------------------------------------------------------------------------------------------
# Serialization
# --------------------------------------------------------------------------------------------


def _is_key(x: Any) -> bool:
    return jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)


def _state_dict(tree: Any) -> Any:
    """Plain data for msgpack: typed PRNG keys become their ``uint32`` data."""
    tree = jax.tree.map(lambda x: jax.random.key_data(x) if _is_key(x) else x, tree)
    return flax.serialization.to_state_dict(jax.device_get(tree))


def _restore(template: Any, state: Any, what: str) -> Any:
    """``state`` (from msgpack) in the shape of ``template`` (arrays or ShapeDtypeStructs),
    every leaf's shape and dtype checked; :class:`UsageError` if it does not fit."""
    host = jax.eval_shape(
        lambda t: jax.tree.map(lambda x: jax.random.key_data(x) if _is_key(x) else x, t), template
    )
    try:
        restored = flax.serialization.from_state_dict(host, state)
        paths = jax.tree_util.tree_leaves_with_path(host)
        treedef: Any = jax.tree.structure(host)
        leaves = treedef.flatten_up_to(restored)
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        raise UsageError(f"{what} does not fit this run: {_reason(exc)}") from None
    for (path, want), got in zip(paths, leaves, strict=True):
        got = np.asarray(got)
        if got.shape != want.shape or got.dtype != want.dtype:
            raise UsageError(
                f"{what} does not fit this run: {jax.tree_util.keystr(path)} is "
                f"{got.dtype}{list(got.shape)}, expected {want.dtype}{list(want.shape)}"
            )
    arrays = treedef.unflatten(jnp.asarray(x) for x in leaves)
    return jax.tree.map(
        lambda t, x: jax.random.wrap_key_data(x) if _is_key(t) else x, template, arrays
    )


def _read_msgpack(path: Path, what: str) -> Any:
    if not path.is_file():
        raise UsageError(f"{what} not found: {path}")
    try:
        return flax.serialization.msgpack_restore(path.read_bytes())
    except Exception as exc:  # msgpack raises many unrelated types for a damaged file
        raise UsageError(f"cannot read {what} {path}: {_reason(exc)}") from None


def _read_json(path: Path, what: str) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise UsageError(f"{what} not found: {path}") from None
    except (OSError, ValueError) as exc:
        raise UsageError(f"cannot read {what} {path}: {_reason(exc)}") from None
    if not isinstance(data, dict):
        raise UsageError(f"cannot read {what} {path}: not a JSON object")
    return data


def _write_json(path: Path, data: Any) -> None:
    atomic_write_text(path, json.dumps(data, indent=1) + "\n")


@dataclasses.dataclass(frozen=True)
class Checkpoint:
    """Where a run's latest checkpoint lives and what it must match."""

    path: Path
    """``checkpoints/latest.msgpack``; the sidecar is ``latest.json`` beside it."""
    config_hash: str
    """:func:`config_hash` of the run."""
    hashed: str
    """The JSON the hash was made from, to name what differs from a checkpoint."""

    @property
    def sidecar(self) -> Path:
        """``latest.json``: a readable summary of the checkpoint."""
        return self.path.with_suffix(".json")

    def save(self, runner: Any, best: Best, updates: int, seeds: Sequence[int]) -> None:
        """Write the runner and the best policies after ``updates`` updates, atomically."""
        meta = {
            "format": FORMAT,
            "update": updates,
            "config_hash": self.config_hash,
            "config": self.hashed,
        }
        state = {"runner": _state_dict(runner), "best": _state_dict(best), "meta": meta}
        atomic_write_bytes(self.path, flax.serialization.msgpack_serialize(state))
        _write_json(
            self.sidecar,
            {
                "format": FORMAT,
                "update": updates,
                "seeds": list(seeds),
                "config_hash": self.config_hash,
                "versions": versions(),
            },
        )

    def load(self, trainer: Any, keys: jax.Array) -> tuple[Any, Best, int]:
        """The runner, best policies and update count saved for ``trainer`` and seed ``keys``;
        :class:`UsageError` if the checkpoint is missing, damaged or from another config."""
        num_updates = int(trainer.config.num_updates)
        state = _read_msgpack(self.path, "checkpoint")
        try:
            meta = state["meta"]
            updates, saved_hash = int(meta["update"]), str(meta["config_hash"])
        except (TypeError, KeyError, ValueError):
            raise UsageError(f"cannot read checkpoint {self.path}: no run information") from None
        if saved_hash != self.config_hash:
            raise UsageError(
                f"checkpoint {self.path} is from another config: "
                f"{_difference(str(meta.get('config', '{}')), self.hashed)}"
            )
        if not 0 <= updates <= num_updates:
            raise UsageError(
                f"checkpoint {self.path} has {updates} updates; the run has {num_updates}"
            )
        # Templates by tracing alone: loading never pays for initializing parameters.
        template = jax.eval_shape(trainer.init, keys)
        best_template = jax.eval_shape(lambda r: initial_best(trainer, r), template)
        runner = _restore(template, state.get("runner"), f"checkpoint {self.path}")
        best = _restore(best_template, state.get("best"), f"checkpoint {self.path}")
        return runner, best, updates


def _difference(saved: str, current: str) -> str:
    """Which options differ between two hashed configs, as ``--x A (now B)``."""
    try:
        a, b = json.loads(saved), json.loads(current)
    except ValueError:
        return "its config cannot be read"
    flat_a, flat_b = _flatten(a), _flatten(b)
    diffs = [
        f"{C.option_name(k) if k != 'structure_goal' else 'structure'} "
        f"{flat_a.get(k)!r} (now {flat_b.get(k)!r})"
        for k in sorted(set(flat_a) | set(flat_b))
        if flat_a.get(k) != flat_b.get(k)
    ]
    return "; ".join(diffs[:3]) if diffs else "its versions differ"


def _flatten(data: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in data.items():
        if isinstance(v, Mapping):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[prefix + k] = v
    return out


def save_policies(
    folder: Path,
    params: Mapping[str, Any],
    specs: Mapping[str, PolicySpec],
    meta: Mapping[str, Any],
    extra: Mapping[str, Mapping[str, Any]] | None = None,
) -> None:
    """Write ``<direction>.msgpack`` (parameters of every seed, leading axis ``[S]``) and
    ``<direction>.json`` (the :class:`PolicySpec`, task and seeds) for each direction."""
    for d, p in params.items():
        info = {
            "format": FORMAT,
            "direction": d,
            "spec": dataclasses.asdict(specs[d]),
            **meta,
            **(extra or {}).get(d, {}),
        }
        atomic_write_bytes(
            folder / f"{d}.msgpack", flax.serialization.msgpack_serialize(_state_dict(p))
        )
        _write_json(folder / f"{d}.json", info)


def policy_info(path: str | Path) -> dict[str, Any]:
    """The sidecar of a saved policy ``<direction>.msgpack``: its spec, task and seeds."""
    path = Path(path)
    info = _read_json(path.with_suffix(".json"), "policy description")
    for key in ("direction", "spec", "seeds", "structure", "rules", "mask"):
        if key not in info:
            raise UsageError(f"policy description {path.with_suffix('.json')} lacks {key!r}")
    return info


def policy_spec(info: Mapping[str, Any]) -> PolicySpec:
    """The :class:`PolicySpec` in a policy description."""
    spec = dict(info["spec"])
    try:
        return PolicySpec(
            head=str(spec["head"]),
            max_bricks=int(spec["max_bricks"]),
            hidden=tuple(int(h) for h in spec["hidden"]),
            activation=str(spec["activation"]),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise UsageError(f"bad policy spec {spec!r}: {_reason(exc)}") from None


def load_policy(path: str | Path) -> tuple[PolicySpec, Any, dict[str, Any]]:
    """A saved policy: its spec, the parameters of every seed (``[S]``) and its description."""
    from reverse_rl.agents.networks import init_params

    path = Path(path)
    info = policy_info(path)
    spec = policy_spec(info)
    network, _ = spec.build()
    one = jax.eval_shape(lambda k: init_params(network, k, 3 * spec.max_bricks), jax.random.key(0))
    seeds = len(info["seeds"])
    template = jax.tree.map(lambda s: jax.ShapeDtypeStruct((seeds, *s.shape), s.dtype), one)
    params = _restore(template, _read_msgpack(path, "policy"), f"policy {path}")
    return spec, params, info


# --------------------------------------------------------------------------------------------
# metrics.csv, evaluation.csv, TensorBoard
# --------------------------------------------------------------------------------------------


def _text(value: Any) -> str:
    """A CSV cell: integers as integers, float32 by its shortest exact text."""
    value = np.asarray(value)
    if value.dtype.kind in "iub":
        return str(int(value))
    return str(np.float32(value)) if value.dtype == np.float32 else repr(float(value))


class MetricsLog:
    """``metrics.csv``: ``seed, update, <metric names sorted>``, appended chunk by chunk."""

    def __init__(self, path: Path, names: Sequence[str]):
        self.path = path
        self.header = ["seed", "update", *sorted(names)]

    def truncate(self, updates: int) -> None:
        """Drop rows past ``updates`` (written after the checkpoint that a resume starts from)."""
        if not self.path.exists():
            return
        with self.path.open(newline="") as f:
            rows = list(csv.reader(f))
        if rows and rows[0] != self.header:
            raise UsageError(f"{self.path} has other columns than this run's metrics")
        kept = [r for r in rows[1:] if r and int(r[1]) <= updates]
        self._rewrite(kept)

    def _rewrite(self, rows: list[list[str]]) -> None:
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow(self.header)
        writer.writerows(rows)
        atomic_write_text(self.path, buf.getvalue())

    def append(
        self, seeds: Sequence[int], first: int, metrics: Mapping[str, np.ndarray], count: int
    ) -> None:
        """Add rows for updates ``first .. first + count - 1`` of every seed (metrics [S, L])."""
        if not self.path.exists():
            self._rewrite([])
        names = self.header[2:]
        with self.path.open("a", newline="") as f:
            writer = csv.writer(f, lineterminator="\n")
            for i in range(count):
                for s, seed in enumerate(seeds):
                    writer.writerow([seed, first + i, *(_text(metrics[n][s, i]) for n in names)])
            f.flush()


def evaluation_rows(seeds: Sequence[int], stats: Mapping[str, EpisodeStats]) -> list[list[Any]]:
    """Rows of ``evaluation.csv`` from evaluations by direction (fields ``[S, episodes]``)."""
    rows = []
    for s, seed in enumerate(seeds):
        for d, st in stats.items():
            ret = np.asarray(st.return_normalized)[s]
            rows.append(
                [
                    seed,
                    d,
                    ret.shape[0],
                    float(ret.mean()),
                    float(np.asarray(st.length)[s].mean()),
                    float(np.asarray(st.success)[s].mean()),
                ]
            )
    return rows


def write_evaluation_csv(path: Path, rows: Sequence[Sequence[Any]]) -> None:
    """Write ``evaluation.csv`` (:data:`EVALUATION_COLUMNS`) atomically."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(EVALUATION_COLUMNS)
    writer.writerows([r[:3] + [f"{x:.6g}" for x in r[3:]] for r in map(list, rows)])
    atomic_write_text(path, buf.getvalue())


def tensorboard_writer_class() -> Any:
    """``SummaryWriter`` from tensorboardX or torch; :class:`UsageError` if neither exists."""
    try:
        from tensorboardX import SummaryWriter

        return SummaryWriter
    except ImportError:
        pass
    # torch's writer needs the tensorboard package: look for it before paying for torch.
    if importlib.util.find_spec("tensorboard") is not None:
        try:
            from torch.utils.tensorboard import SummaryWriter

            return SummaryWriter
        except ImportError:
            pass
    raise UsageError(
        "--tensorboard: TensorBoard output is unavailable: install tensorboardX "
        "(pip install 'reverse-rl[tensorboard]')"
    )


class _TensorBoard:
    """One event folder per seed; a no-op when TensorBoard output is off."""

    def __init__(self, folder: Path | None, seeds: Sequence[int]):
        self.writers = []
        if folder is not None:
            cls = tensorboard_writer_class()
            self.writers = [cls(str(folder / f"seed_{seed}")) for seed in seeds]

    def add(self, first: int, metrics: Mapping[str, np.ndarray], count: int) -> None:
        for s, writer in enumerate(self.writers):
            for i in range(count):
                step = (
                    int(metrics["charts/global_step"][s, i])
                    if "charts/global_step" in metrics
                    else first + i
                )
                for name, values in metrics.items():
                    writer.add_scalar(name, float(values[s, i]), step)
            writer.flush()

    def close(self) -> None:
        for writer in self.writers:
            writer.close()


# --------------------------------------------------------------------------------------------
# Signals
# --------------------------------------------------------------------------------------------


@contextlib.contextmanager
def _stop_on_signals() -> Iterator[threading.Event]:
    """An event set by the first SIGINT or SIGTERM; a second one stops at once.

    Outside the main thread (where handlers cannot be installed) the event
    simply never fires.
    """
    stop = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}

    def handler(signum: int, frame: Any) -> None:
        if stop.is_set():
            raise KeyboardInterrupt
        stop.set()
        print(
            f"rrl train: {signal.Signals(signum).name}: stopping after this chunk "
            "(again to stop now)",
            file=sys.stderr,
            flush=True,
        )

    for sig in previous:
        signal.signal(sig, handler)
    try:
        yield stop
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


# --------------------------------------------------------------------------------------------
# Training
# --------------------------------------------------------------------------------------------

RUN_OUTPUTS = (
    "config.json",
    "metrics.csv",
    "evaluation.csv",
    "checkpoints",
    "models",
    "tensorboard",
)
"""What a run writes in its folder (and ``--force`` removes)."""


def _prepare_folder(run: Path, cfg: TrainConfig) -> None:
    if run.exists() and not run.is_dir():
        raise UsageError(f"--out: {run} is a file, not a folder")
    if cfg.resume:
        if not (run / "checkpoints" / "latest.msgpack").is_file():
            raise UsageError(f"nothing to resume in {run}: no checkpoints/latest.msgpack")
        return
    if run.is_dir() and any(run.iterdir()):
        if not cfg.force:
            raise UsageError(
                f"run folder {run} exists and is not empty; "
                "use --force to replace it or --resume to continue it"
            )
        for name in RUN_OUTPUTS:
            target = run / name
            if target.is_dir():
                shutil.rmtree(target)
            elif target.exists():
                target.unlink()
    run.mkdir(parents=True, exist_ok=True)


def _first_nonfinite(metrics: Mapping[str, np.ndarray], count: int) -> tuple[int, int, str] | None:
    """``(step, seed index, name)`` of the first non-finite loss in a chunk, else None.

    Losses are the ``losses/*`` metrics (prefixed ones too); explained variance
    is a diagnostic that is NaN by definition when the value targets are constant.
    """
    names = [
        n
        for n in sorted(metrics)
        if (n.startswith("losses/") or "/losses/" in n) and not n.endswith("explained_variance")
    ]
    for i in range(count):
        for name in names:
            bad = ~np.isfinite(metrics[name][:, i])
            if bad.any():
                return i, int(np.argmax(bad)), name
    return None


def _seed_keys(seeds: Sequence[int]) -> jax.Array:
    return jnp.stack([jax.random.key(s) for s in seeds])


def train(cfg: TrainConfig) -> int:
    """Run (or resume) the training of ``cfg`` into its run folder; returns the exit code.

    0 when done; :data:`EXIT_INTERRUPTED` after SIGINT or SIGTERM (the current
    chunk finished and checkpointed); :data:`EXIT_NONFINITE` when a loss turns
    non-finite (nothing of that chunk checkpointed). Bad input raises
    :class:`UsageError` before anything is written or compiled.
    """
    started = time.perf_counter()
    cfg = resolve(cfg)
    structure = load_structure(cfg)
    for warning in validate(structure.parent, structure.position, rules=cfg.rules or "reference"):
        print(f"rrl train: warning: {warning}", file=sys.stderr)
    run = cfg.run_dir
    if cfg.tensorboard:
        tensorboard_writer_class()  # refuse now, not after compiling
    trainer = build_trainer(cfg)  # cheap (nothing compiles) and may refuse: before --force deletes
    _prepare_folder(run, cfg)
    seeds = cfg.seed_values
    checkpoint = Checkpoint(
        run / "checkpoints" / "latest.msgpack",
        config_hash(cfg, structure),
        _hashed_json(cfg, structure),
    )
    num_updates = int(trainer.config.num_updates)
    keys = _seed_keys(seeds)

    with _stop_on_signals() as stop:
        if cfg.resume:
            runner, best, done = checkpoint.load(trainer, keys)
        else:
            _write_json(
                run / "config.json",
                {
                    "config": C.to_dict(cfg),
                    "config_hash": checkpoint.config_hash,
                    "structure": structure.to_dict(),
                    "versions": versions(),
                    "machine": machine(),
                },
            )
            runner = trainer.init(keys)
            best, done = initial_best(trainer, runner), 0
            checkpoint.save(runner, best, done, seeds)

        specs = trainer.policy_specs()
        model_meta = {
            "seeds": list(seeds),
            "structure": structure.to_dict(),
            "rules": cfg.rules,
            "mask": cfg.mask,
            "max_steps": cfg.max_steps,
            "algo": cfg.algo,
            "preset": cfg.preset,
            "config_hash": checkpoint.config_hash,
        }
        every = cfg.checkpoint_every
        log: MetricsLog | None = None
        board = _TensorBoard(run / "tensorboard" if cfg.tensorboard else None, seeds)
        bar = _progress_bar(cfg, num_updates, done)
        try:
            while done < num_updates:
                count = min(every, num_updates - done)
                (new_runner, new_best), metrics = _chunk_jitted(
                    trainer, (runner, best), jnp.int32(done), jnp.int32(count), length=every
                )
                metrics = {k: np.asarray(v) for k, v in jax.device_get(metrics).items()}
                if log is None:
                    log = MetricsLog(run / "metrics.csv", list(metrics))
                    if cfg.resume:
                        log.truncate(done)
                bad = _first_nonfinite(metrics, count)
                if bad is not None:
                    step, s, name = bad
                    log.append(seeds, done + 1, metrics, step + 1)
                    print(
                        f"rrl train: error: non-finite {name} at update {done + step + 1} of "
                        f"seed {seeds[s]}; stopped, the last good checkpoint (update {done}) "
                        f"is {checkpoint.path}",
                        file=sys.stderr,
                    )
                    return EXIT_NONFINITE
                log.append(seeds, done + 1, metrics, count)
                board.add(done + 1, metrics, count)
                runner, best, done = new_runner, new_best, done + count
                _save_models(run, trainer, runner, best, specs, model_meta, done)
                checkpoint.save(runner, best, done, seeds)
                bar.update(count)
                if stop.is_set() and done < num_updates:
                    bar.close()
                    print(
                        f"rrl train: interrupted at update {done} of {num_updates}; continue "
                        f"with: rrl train --resume --out {run}",
                        file=sys.stderr,
                    )
                    return EXIT_INTERRUPTED
        finally:
            bar.close()
            board.close()

        finals = jax.device_get(_final_evaluations(trainer, runner))
        best = _best_with_final(trainer, runner, best, finals, num_updates)
        _save_models(run, trainer, runner, best, specs, model_meta, done)
        write_evaluation_csv(run / "evaluation.csv", evaluation_rows(seeds, finals))
    print(_summary(cfg, finals, done, time.perf_counter() - started))
    return 0


def load_checkpoint(
    cfg: TrainConfig, trainer: Any, path: str | Path | None = None
) -> tuple[Any, Best, int]:
    """The runner (batched over seeds), best policies and update count of a run's checkpoint
    (``checkpoints/latest.msgpack`` in its folder unless ``path`` is given)."""
    cfg = resolve(cfg)
    structure = load_structure(cfg)
    where = Path(path) if path is not None else cfg.run_dir / "checkpoints" / "latest.msgpack"
    checkpoint = Checkpoint(where, config_hash(cfg, structure), _hashed_json(cfg, structure))
    return checkpoint.load(trainer, _seed_keys(cfg.seed_values))


def evaluate_policies(
    spec: PolicySpec,
    params: Any,
    seeds: Sequence[int],
    direction: str,
    structure: Structure,
    rules: str,
    mask: str,
    max_steps: int | None,
    episodes: int,
) -> EpisodeStats:
    """Greedy evaluation of each seed's policy (``params`` [S]) on a task; fields
    ``[S, episodes]``. The structure may have fewer bricks than the policy was built for."""
    from reverse_rl.agents.ppo import greedy_policy
    from reverse_rl.env import make
    from reverse_rl.evaluation import evaluate

    if structure.n_bricks > spec.max_bricks:
        raise UsageError(
            f"the policy was trained for {spec.max_bricks} bricks; the structure has "
            f"{structure.n_bricks}"
        )
    try:
        env, env_params = make(
            direction,
            structure,
            rules=rules,
            mask=mask,
            max_bricks=spec.max_bricks,
            max_steps=max_steps,
        )
    except ValueError as exc:  # an unknown mask or rule set
        raise UsageError(str(exc)) from None
    network, head = spec.build()

    def one(p: Any, key: jax.Array) -> EpisodeStats:
        return evaluate(env, env_params, greedy_policy(network, head, p), key, episodes)

    return jax.device_get(jax.jit(jax.vmap(one))(params, _seed_keys(seeds)))


def _progress_bar(cfg: TrainConfig, total: int, done: int) -> Any:
    from tqdm import tqdm

    show = cfg.progress if cfg.progress is not None else sys.stderr.isatty()
    return tqdm(
        total=total,
        initial=done,
        unit="update",
        disable=not show,
        leave=False,
        desc=f"{cfg.algo} {cfg.structure}",
    )


def _best_with_final(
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


def _save_models(
    run: Path,
    trainer: Any,
    runner: Any,
    best: Best,
    specs: Mapping[str, PolicySpec],
    meta: Mapping[str, Any],
    done: int,
) -> None:
    save_policies(
        run / "models" / "last", policies_of(trainer, runner), specs, {**meta, "update": done}
    )
    extra = {
        d: {
            "score": [float(x) for x in np.asarray(best.score[d])],
            "update": [int(x) for x in np.asarray(best.update[d])],
        }
        for d in best.params
    }
    save_policies(run / "models" / "best", best.params, specs, meta, extra)


def _summary(
    cfg: TrainConfig, finals: Mapping[str, EpisodeStats], updates: int, seconds: float
) -> str:
    parts = []
    for d, stats in finals.items():
        per_seed = np.asarray(stats.return_normalized).mean(axis=-1)
        solved = int((np.asarray(stats.success).mean(axis=-1) == 1.0).sum())
        parts.append(
            f"{d} return {per_seed.mean():.2f} ± {per_seed.std():.2f} "
            f"(solved {solved}/{len(per_seed)} seeds)"
        )
    return f"{cfg.run_dir}: {updates} updates x {cfg.seeds} seeds in {seconds:.1f} s; " + "; ".join(
        parts
    )


def evaluation_table(rows: Sequence[Sequence[Any]]) -> str:
    """Rows of :data:`EVALUATION_COLUMNS` as an aligned text table."""
    text = [list(EVALUATION_COLUMNS)]
    text += [[str(r[0]), str(r[1]), str(r[2]), *(f"{x:.3f}" for x in r[3:])] for r in rows]
    widths = [max(len(r[i]) for r in text) for i in range(len(EVALUATION_COLUMNS))]
    return "\n".join(
        "  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in text
    )
