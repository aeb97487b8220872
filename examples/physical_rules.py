"""Draw the picture of the physical rules and the slip in docs/environment.md.

Run from the repository root: ``python examples/physical_rules.py`` writes
``docs/images/physical_rules.png``. Three states of one small wall, each checked
against the rules before it is drawn, so the picture cannot tell a story the
environment does not.
"""

from __future__ import annotations

import io
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from reverse_rl.env import make
from reverse_rl.env.render import structure_rgb
from reverse_rl.structures import load

OUT = Path("docs/images/physical_rules.png")
WALL = load([None, (0, 1), (0, 5), (1, 5)], rules="physical")
"""Bricks 1 and 2 on the base, brick 3 on brick 1, covering studs of brick 2 too."""


def state_of(parent: list[int], position: list[int]):
    env, params = make("assembly", WALL, rules="physical", mask="feasible", slip=0.2)
    state, _ = env.reset(jax.random.key(0), params)
    return env, params, state.replace(parent=jnp.array(parent), position=jnp.array(position))


def main() -> None:
    panels = []
    # 1. Built: brick 3 rests on 1 and on 2, so neither may come off (2 is not its parent).
    env, params, built = state_of([-1, 0, 0, 1], [-1, 1, 5, 5])
    disassembly, dparams = make("disassembly", WALL, rules="physical", mask="feasible")
    assert not bool(disassembly.can_act(built, jnp.array([2, 0, 5]), dparams))
    panels.append(("brick 3 rests on 1 and 2: neither comes off", built))
    # 2. Bricks 1 and 3 in place: brick 2 would have to slide in under brick 3.
    env, params, early = state_of([-1, 0, -1, 1], [-1, 1, -1, 5])
    assert not bool(env.can_act(early, jnp.array([2, 0, 5]), params))
    panels.append(("2 cannot slide in under 3", early))
    # 3. A slip: brick 2 landed at position 6, one stud right of its goal (5).
    env, params, slipped = state_of([-1, 0, 0, -1], [-1, 1, 6, -1])
    assert bool(env.observe(slipped, params).action_mask[2, 2, 0]), "it may be taken off"
    panels.append(("2 slipped to position 6 (goal 5)", slipped))
    images = [
        structure_rgb(np.asarray(s.parent), np.asarray(s.position), title=title, width=400,
                      extent=WALL, show_loose=True)
        for title, s in panels
    ]  # fmt: skip
    height = max(image.shape[0] for image in images)
    padded = [np.pad(i, ((0, height - i.shape[0]), (0, 8), (0, 0)), constant_values=255)
              for i in images]  # fmt: skip
    from matplotlib.figure import Figure

    picture = np.concatenate(padded, axis=1)
    fig = Figure(figsize=(picture.shape[1] / 100, picture.shape[0] / 100), dpi=100)
    fig.figimage(picture)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, metadata={"Software": None})
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_bytes(buf.getvalue())
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
