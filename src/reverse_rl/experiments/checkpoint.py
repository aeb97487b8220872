"""Checkpoints and policy files: msgpack for the arrays, a JSON sidecar for people, atomic.

A checkpoint (``checkpoints/latest.msgpack``) holds everything a run needs to
continue: every seed's runner (parameters, optimizer states, environment
states, PRNG keys, counters) and the best policies so far, with the update
count and the config hash it belongs to. A policy file
(``models/{last,best}/<direction>.msgpack``) holds one direction's parameters
of every seed (leading axis ``[S]``); its ``.json`` names the
:class:`~reverse_rl.agents.policy.PolicySpec` that rebuilds the network, the
task and the seeds. Every file is written by an atomic rename, the msgpack
first and its sidecar after it with the msgpack's sha256
(:mod:`reverse_rl.experiments.integrity`); every load checks the checksums and
each leaf's shape and dtype, so a damaged, incomplete or foreign file is
refused in one line naming it. A checkpoint keeps the one before it as
``previous.msgpack`` (+ ``previous.json``), so a resume has a complete one to
start from whatever moment a write was stopped at.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np

from reverse_rl.agents.policy import PolicySpec
from reverse_rl.errors import UsageError
from reverse_rl.experiments.codec import option_name
from reverse_rl.experiments.config import TrainConfig, computed
from reverse_rl.experiments.driver import Best, initial_best, policies_of
from reverse_rl.experiments.integrity import (
    DamagedFile,
    check_described,
    read_sealed,
    seal,
    sha256,
)
from reverse_rl.experiments.provenance import versions
from reverse_rl.io import atomic_copy, atomic_write_bytes, atomic_write_text
from reverse_rl.structures import Structure

FORMAT = 2
"""Version of the checkpoint and model file layout (2: sidecars carry checksums)."""


def hashed_json(cfg: TrainConfig, structure: Structure) -> str:
    """What a run computes, as JSON: the resolved config (run-control fields left out) and
    the structure's connections, so an edited structure file counts."""
    data = computed(cfg)
    data["structure_goal"] = structure.to_dict()["goal"]
    return json.dumps(data, sort_keys=True)


def config_hash(cfg: TrainConfig, structure: Structure) -> str:
    """A fingerprint of :func:`hashed_json`."""
    return hashlib.sha256(hashed_json(cfg, structure).encode()).hexdigest()[:16]


def _reason(exc: BaseException) -> str:
    text = str(exc).splitlines()[0] if str(exc) else ""
    return text or type(exc).__name__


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


def _read_msgpack(path: Path, what: str) -> tuple[Any, dict[str, Any]]:
    """The content of ``path`` and its sidecar, both checked against their checksums."""
    if not path.is_file():
        raise UsageError(f"{what} not found: {path}")
    sidecar = path.with_suffix(".json")
    data = path.read_bytes()
    info = read_sealed(sidecar, f"the description of {what} {path}")
    check_described(data, path, info, sidecar)
    try:
        return flax.serialization.msgpack_restore(data), info
    except Exception as exc:  # msgpack raises many unrelated types for a damaged file
        raise UsageError(f"cannot read {what} {path}: {_reason(exc)}") from None


def write_json(path: Path, data: Any) -> None:
    """``data`` as indented JSON, atomically."""
    atomic_write_text(path, json.dumps(data, indent=1) + "\n")


def write_pair(path: Path, data: bytes, info: Mapping[str, Any]) -> None:
    """``data`` to ``path`` and then ``info`` to its sidecar, sealed with ``data``'s sha256."""
    atomic_write_bytes(path, data)
    write_json(path.with_suffix(".json"), seal(info, described=data))


@dataclasses.dataclass(frozen=True)
class Found:
    """A complete checkpoint on disk: its file, content and sidecar."""

    path: Path
    """``latest.msgpack`` or ``previous.msgpack``."""
    state: Any
    """The msgpack's content."""
    info: dict[str, Any]
    """The sidecar (``update``, ``metrics``, ...)."""
    skipped: tuple[str, ...] = ()
    """Why each newer checkpoint was passed over, one line each."""

    @property
    def update(self) -> int:
        """The updates it holds."""
        return int(self.state["meta"]["update"])


@dataclasses.dataclass(frozen=True)
class Checkpoint:
    """Where a run's latest checkpoint lives and what it must match."""

    path: Path
    """``checkpoints/latest.msgpack``; the sidecar is ``latest.json`` beside it."""
    config_hash: str
    """:func:`config_hash` of the run."""
    hashed: str
    """The JSON the hash was made from, to name what differs from a checkpoint."""
    metrics: Path | None = None
    """The run's ``metrics.csv``, whose bytes so far each save records (size and sha256)."""

    @classmethod
    def of(
        cls, path: Path, cfg: TrainConfig, structure: Structure, metrics: Path | None = None
    ) -> Checkpoint:
        """The checkpoint at ``path`` of the run ``cfg`` (resolved) on ``structure``."""
        return cls(path, config_hash(cfg, structure), hashed_json(cfg, structure), metrics)

    @property
    def previous(self) -> Path:
        """``previous.msgpack``: the checkpoint before the latest, kept as a fallback."""
        return self.path.with_name("previous.msgpack")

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
        data = flax.serialization.msgpack_serialize(state)
        info = {
            "format": FORMAT,
            "update": updates,
            "seeds": list(seeds),
            "config_hash": self.config_hash,
            "versions": versions(),
        }
        if self.metrics is not None:
            info["metrics"] = metrics_record(self.metrics)
        # The latest complete checkpoint becomes the previous one before it is replaced,
        # so that one complete pair is on disk at every moment of the write.
        if _complete(self.path):  # not when none is yet, or a stopped write left it half
            atomic_copy(self.path, self.previous)
            atomic_copy(self.sidecar, self.previous.with_suffix(".json"))
        write_pair(self.path, data, info)

    def _verified(self, path: Path) -> Found:
        """The checkpoint in ``path``, its checksums and run information checked."""
        state, info = _read_msgpack(path, "checkpoint")
        try:
            meta = state["meta"]
            updates, saved_hash = int(meta["update"]), str(meta["config_hash"])
        except (TypeError, KeyError, ValueError):
            raise UsageError(f"cannot read checkpoint {path}: no run information") from None
        if "update" in info and int(info["update"]) != updates:
            raise DamagedFile(f"{path.with_suffix('.json')} is damaged: it names another update")
        if saved_hash != self.config_hash:
            raise UsageError(
                f"checkpoint {path} is from another config: "
                f"{_difference(str(meta.get('config', '{}')), self.hashed)}"
            )
        return Found(path, state, info)

    def find(self, fallback: bool = False) -> Found:
        """The checkpoint to continue from: ``path``, or with ``fallback``, where it is
        damaged or incomplete, ``previous.msgpack``; :class:`UsageError` naming the
        file (both files) when none is usable."""
        try:
            return self._verified(self.path)
        except DamagedFile as exc:
            if not fallback or not self.previous.is_file():
                raise
            problem = str(exc)
        except UsageError as exc:
            if not fallback or not self.previous.is_file() or "another config" in str(exc):
                raise
            problem = str(exc)
        try:
            found = self._verified(self.previous)
        except UsageError as exc:
            raise UsageError(f"{problem}; and {exc}") from None
        return dataclasses.replace(found, skipped=(problem,))

    def load(
        self, trainer: Any, keys: jax.Array, found: Found | None = None
    ) -> tuple[Any, Best, int]:
        """The runner, best policies and update count saved for ``trainer`` and seed ``keys``
        (from ``found``, else from ``path``); :class:`UsageError` if the checkpoint is
        missing, damaged or from another config."""
        num_updates = int(trainer.config.num_updates)
        found = found if found is not None else self.find()
        updates, path, state = found.update, found.path, found.state
        if not 0 <= updates <= num_updates:
            raise UsageError(f"checkpoint {path} has {updates} updates; the run has {num_updates}")
        # Templates by tracing alone: loading never pays for initializing parameters.
        template = jax.eval_shape(trainer.init, keys)
        best_template = jax.eval_shape(lambda r: initial_best(trainer, r), template)
        runner = _restore(template, state.get("runner"), f"checkpoint {path}")
        best = _restore(best_template, state.get("best"), f"checkpoint {path}")
        return runner, best, updates


def _complete(path: Path) -> bool:
    """Whether ``path`` and its sidecar are on disk and agree with their checksums."""
    try:
        sidecar = path.with_suffix(".json")
        check_described(path.read_bytes(), path, read_sealed(sidecar, "checkpoint"), sidecar)
    except (OSError, UsageError):
        return False
    return True


def metrics_record(path: Path) -> dict[str, Any]:
    """What a checkpoint records of ``metrics.csv`` as it stands: its size and sha256."""
    data = path.read_bytes() if path.is_file() else b""
    return {"bytes": len(data), "sha256": sha256(data)}


def _difference(saved: str, current: str) -> str:
    """Which options differ between two hashed configs, as ``--x A (now B)``."""
    try:
        a, b = json.loads(saved), json.loads(current)
    except ValueError:
        return "its config cannot be read"
    flat_a, flat_b = _flatten(a), _flatten(b)
    diffs = [
        f"{option_name(k) if k != 'structure_goal' else 'structure'} "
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


# --------------------------------------------------------------------------------------------
# Policy files
# --------------------------------------------------------------------------------------------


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
        data = flax.serialization.msgpack_serialize(_state_dict(p))
        write_pair(folder / f"{d}.msgpack", data, info)


def save_models(
    run: Path,
    trainer: Any,
    runner: Any,
    best: Best,
    specs: Mapping[str, PolicySpec],
    meta: Mapping[str, Any],
    done: int,
) -> None:
    """A run's ``models/last`` (the policies after ``done`` updates) and ``models/best``
    (each seed's best evaluated policies, with their scores and updates)."""
    last = policies_of(trainer, runner)
    save_policies(run / "models" / "last", last, specs, {**meta, "update": done})
    extra = {
        d: {
            "score": [float(x) for x in np.asarray(best.score[d])],
            "update": [int(x) for x in np.asarray(best.update[d])],
        }
        for d in best.params
    }
    save_policies(run / "models" / "best", best.params, specs, meta, extra)


def policy_info(path: str | Path) -> dict[str, Any]:
    """The sidecar of a saved policy ``<direction>.msgpack``: its spec, task and seeds."""
    path = Path(path)
    info = read_sealed(path.with_suffix(".json"), "policy description")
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
            network=str(spec.get("network", "mlp")),
            features=None if spec.get("features") is None else int(spec["features"]),
            action_size=int(spec.get("action_size", 3)),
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
    one = jax.eval_shape(lambda k: init_params(network, k, spec.feature_size), jax.random.key(0))
    seeds = len(info["seeds"])
    template = jax.tree.map(lambda s: jax.ShapeDtypeStruct((seeds, *s.shape), s.dtype), one)
    state, _ = _read_msgpack(path, "policy")
    params = _restore(template, state, f"policy {path}")
    return spec, params, info
