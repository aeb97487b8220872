"""Episodes: a sequence of actions replayed in the core environment, as frames,
GIFs, strips of PNG frames, text, or an LDraw model built in the episode's order."""

from __future__ import annotations

import dataclasses
import io
import os
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from reverse_rl.env.render.image import _Canvas, _draw, _new_figure, _to_rgb
from reverse_rl.env.render.layout import (
    _as_structure,
    _Bounds,
    _check_suffix,
    _footer,
    place_bricks,
)
from reverse_rl.env.render.ldraw import to_ldraw
from reverse_rl.env.render.text import _text_picture
from reverse_rl.io import atomic_write_bytes, atomic_write_text
from reverse_rl.rulesets import RuleSet

EPISODE_SUFFIXES = (".gif", ".png", ".txt", ".ldr")
"""File types of :func:`save_episode`."""

T = TypeVar("T")


@dataclasses.dataclass(frozen=True)
class EpisodeStep:
    """One state of a replayed episode: the state after ``action``."""

    step: int
    """Decisions taken so far (0 for the initial state)."""
    action: tuple[int, int, int] | None
    """``(brick, target, position)`` that led here; None for the initial state."""
    parent: np.ndarray
    """int [N]: the state's parents (-1 loose), padding included."""
    position: np.ndarray
    """int [N]: the state's positions (-1 loose)."""
    reward: float
    effective: bool
    """Whether the action changed the structure."""
    terminated: bool
    truncated: bool
    augmented_action: tuple[int, int, int]
    """``(brick, parent, position)`` of the connection made or removed; -1s if none."""


def _normalize_actions(actions: Iterable[Any]) -> list[tuple[int, int, int]]:
    out = []
    for k, a in enumerate(actions):
        row = np.asarray(a).reshape(-1)
        if row.size == 1:  # a bare brick id: enough for a removal
            row = np.array([int(row[0]), 0, 0])
        if row.size != 3 or not np.issubdtype(row.dtype, np.integer):
            raise ValueError(f"action {k}: expected (brick, target, position) integers, got {a!r}")
        out.append((int(row[0]), int(row[1]), int(row[2])))
    return out


def episode_step(k: int, action: tuple[int, int, int] | None, state: Any, ts: Any) -> EpisodeStep:
    """The :class:`EpisodeStep` of a brick-world ``state`` reached after ``k`` decisions,
    the last ``action``, with its time step ``ts``."""
    return EpisodeStep(
        step=k, action=action,
        parent=np.asarray(state.parent), position=np.asarray(state.position),
        reward=float(ts.reward), effective=bool(ts.extras["effective"]),
        terminated=bool(ts.terminated), truncated=bool(ts.truncated),
        augmented_action=tuple(int(v) for v in np.asarray(ts.extras["augmented_action"])),  # type: ignore[arg-type]
    )  # fmt: skip


def play_steps(
    env: Any, params: Any, choose: Callable[[int, Any, Any], Any], record: Callable[..., T],
    key: Any = None,
) -> list[T]:  # fmt: skip
    """Play one episode in a JAX environment of either world and record every state.

    ``choose(k, state, ts)`` gives the action of decision ``k`` (from 1), or None to
    stop early; ``record(k, action, state, ts)`` makes the entry of each state, the
    initial one (``k = 0``, ``action = None``) first. The episode ends at termination
    or truncation. ``key`` (default ``key(0)``) is the reset's.
    """
    import jax

    step = jax.jit(env.step)
    state, ts = env.reset(jax.random.key(0) if key is None else key, params)
    out = [record(0, None, state, ts)]
    k = 0
    while not (bool(ts.terminated) or bool(ts.truncated)):
        action = choose(k + 1, state, ts)
        if action is None:
            break
        k += 1
        state, ts = step(state, action, params)
        out.append(record(k, action, state, ts))
    return out


def replay(
    structure: Any, actions: Iterable[Any], direction: str = "assembly",
    rules: str | RuleSet = "reference", max_steps: int | None = None,
) -> list[EpisodeStep]:  # fmt: skip
    """Play ``actions`` in the JAX core environment; the initial state and one entry per step.

    Actions are ``(brick, target, position)`` triples (a bare brick id is
    accepted for disassembly). Replay stops at the end of the episode
    (termination or truncation); later actions are ignored.
    """
    from reverse_rl.env import make

    acts = _normalize_actions(actions)
    env, params = make(direction, structure, rules=rules, max_steps=max_steps)

    def choose(k: int, state: Any, ts: Any) -> np.ndarray | None:
        return np.asarray(acts[k - 1], dtype=np.int32) if k <= len(acts) else None

    def record(k: int, action: Any, state: Any, ts: Any) -> EpisodeStep:
        return episode_step(k, None if action is None else acts[k - 1], state, ts)

    return play_steps(env, params, choose, record)


def _step_title(s: EpisodeStep, direction: str) -> str:
    if s.action is None:
        return "step 0: start, " + ("all bricks loose" if direction == "assembly" else "built")
    b, w, p = s.action
    verb = f"place {b} on {w} at {p}" if direction == "assembly" else f"remove {b}"
    outcome = f"+{s.reward:g}" if s.effective else "no effect"
    end = ", done" if s.terminated else ", time limit" if s.truncated else ""
    return f"step {s.step}: {verb} ({outcome}{end})"


def episode_frames(
    structure: Any, actions: Iterable[Any], direction: str = "assembly", *,
    rules: str | RuleSet = "reference", kind: str = "rgb", width: int = 480, names: bool = True,
    steps: Sequence[EpisodeStep] | None = None,
) -> list[Any]:  # fmt: skip
    """Pictures of an episode: the initial state, then one per step, each titled
    with its step index and action.

    ``kind="rgb"`` gives uint8 arrays of one size (laid out for the whole
    target), ``kind="text"`` strings. ``steps`` (from :func:`replay`) skips the
    replay.
    """
    if kind not in ("rgb", "text"):
        raise ValueError(f"unknown frame kind {kind!r}; choose rgb or text")
    target = _as_structure(structure, rules)
    if steps is None:
        steps = replay(target, actions, direction, rules=rules)
    n = target.n_bricks
    target_place = place_bricks(target.parent, target.position)
    bounds = _Bounds.of(target_place)
    frames: list[Any] = []
    if kind == "text":
        for s in steps:
            placement = place_bricks(s.parent, s.position, n_bricks=n)
            picture = _text_picture(placement, bounds.union(_Bounds.of(placement)), names, True)
            frames.append(_step_title(s, direction) + "\n" + picture)
        return frames
    placements = [place_bricks(s.parent, s.position, n_bricks=n) for s in steps]
    # The caption lists loose bricks and, if any step has them, floating ones;
    # reserving the same lines in every frame keeps the frames one size.
    lines = 2 if any(p.floating for p in placements) else 1
    canvas = _Canvas(bounds, int(width), True, lines)
    fig = _new_figure()  # one figure for every frame: creating figures dominates the cost
    for s, placement in zip(steps, placements, strict=True):
        _draw(fig, placement, canvas, _step_title(s, direction), _footer(placement, True), names)
        frames.append(_to_rgb(fig, canvas))
    return frames


def placement_order(steps: Sequence[EpisodeStep], direction: str) -> list[int]:
    """Bricks in the order an episode's effective steps put them in place.

    For disassembly this is the reverse of the removals: the assembly that
    undoes the episode."""
    moved = [s.augmented_action[0] for s in steps if s.action is not None and s.effective]
    return moved if direction == "assembly" else moved[::-1]


FRAME_SUFFIXES = (".gif", ".png")
"""File types of :func:`save_frames`."""


def save_frames(
    frames: Sequence[np.ndarray], path: str | os.PathLike[str], frame_ms: int = 800,
    last_ms: int | None = None,
) -> None:  # fmt: skip
    """Write RGB frames (uint8 ``H x W x 3``, one size), by suffix: ``.gif`` (animated,
    ``frame_ms`` per frame, ``last_ms`` on the last, three frames' time by default, so the
    result lingers) or ``.png`` (the frames side by side, 6 white pixels apart); atomically.

    Every picture of an episode, of either world, is written here."""
    from PIL import Image

    path = Path(path)
    suffix = _check_suffix(path, FRAME_SUFFIXES, "frames")
    if not frames:
        raise ValueError("no frames to write")
    buf = io.BytesIO()
    if suffix == ".png":
        gap = np.full((frames[0].shape[0], 6, 3), 255, dtype=np.uint8)
        strip = np.concatenate([part for f in frames for part in (f, gap)][:-1], axis=1)
        Image.fromarray(strip).save(buf, format="PNG", optimize=True)
    else:
        images = [
            Image.fromarray(f).quantize(colors=255, method=Image.Quantize.MEDIANCUT,
                                        dither=Image.Dither.NONE)
            for f in frames
        ]  # fmt: skip
        last = frame_ms * 3 if last_ms is None else last_ms
        durations = [frame_ms] * (len(images) - 1) + [last]
        images[0].save(buf, format="GIF", save_all=True, append_images=images[1:],
                       duration=durations, loop=0, disposal=1)  # fmt: skip
    atomic_write_bytes(path, buf.getvalue())


def save_episode(
    structure: Any, actions: Iterable[Any], direction: str, path: str | os.PathLike[str], *,
    rules: str | RuleSet = "reference", width: int | None = None, frame_ms: int = 800,
    names: bool = True, steps: Sequence[EpisodeStep] | None = None,
) -> list[EpisodeStep]:  # fmt: skip
    """Replay ``actions`` and write the episode, by suffix: ``.gif`` (animated),
    ``.png`` (the frames side by side), ``.txt`` (text frames) or ``.ldr``
    (an LDraw model with one step per brick put in place). Returns the steps.
    ``steps`` (from :func:`replay` or :func:`play_steps`) skips the replay.
    """
    path = Path(path)
    suffix = _check_suffix(path, EPISODE_SUFFIXES, "an episode")
    target = _as_structure(structure, rules)
    if steps is None:
        steps = replay(target, actions, direction, rules=rules)
    steps = list(steps)
    if suffix == ".ldr":
        atomic_write_text(path, to_ldraw(target, placement_order(steps, direction), name=path.name))
        return steps
    if suffix == ".txt":
        frames = episode_frames(
            target, (), direction, rules=rules, kind="text", names=names, steps=steps
        )
        atomic_write_text(path, "\n\n".join(frames) + "\n")
        return steps
    frame_width = width or (480 if suffix == ".gif" else 320)
    rgb = episode_frames(
        target, (), direction, rules=rules, width=frame_width, names=names, steps=steps
    )
    save_frames(rgb, path, frame_ms)
    return steps
