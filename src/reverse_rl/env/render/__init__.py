"""Pictures of structures and episodes: terminal text, images, GIFs and LDraw models.

Everything here draws a *state*: per-brick ``parent``/``position`` arrays in
which ``-1`` marks a loose brick (and the base, brick 0, which never has a
parent). A target :class:`~reverse_rl.structures.Structure` is the state in
which every brick is connected. Bricks whose chain of parents reaches the base
are drawn where they sit; the reference rules also allow a brick to be attached
to a brick that is itself still loose, and such a "floating" brick has no place
yet, so it is listed rather than drawn.

One module per output kind: :mod:`.text` (terminal pictures), :mod:`.image`
(figures, RGB arrays, PNG, PDF, SVG), :mod:`.episode` (replayed episodes as
frames, GIFs and strips) and :mod:`.ldraw` (LDraw models); :mod:`.layout`
places the bricks for all of them. Images are drawn with matplotlib on an Agg
canvas (imported lazily, never ``pyplot``); episodes are replayed in the JAX
environments (also imported lazily), so importing this package costs only
numpy.
"""

from __future__ import annotations

from reverse_rl.env.render.episode import (
    EPISODE_SUFFIXES,
    FRAME_SUFFIXES,
    EpisodeStep,
    episode_frames,
    episode_step,
    placement_order,
    play_steps,
    replay,
    save_episode,
    save_frames,
)
from reverse_rl.env.render.image import (
    IMAGE_SUFFIXES,
    save_structure_image,
    structure_figure,
    structure_rgb,
)
from reverse_rl.env.render.layout import (
    BASE_COLOR,
    LAYER_COLORS,
    Placement,
    layer_color,
    place_bricks,
)
from reverse_rl.env.render.ldraw import (
    LDRAW_PART,
    LDU_PER_BRICK,
    LDU_PER_STUD,
    save_ldraw,
    to_ldraw,
)
from reverse_rl.env.render.text import render_text

__all__ = [
    "BASE_COLOR", "EPISODE_SUFFIXES", "FRAME_SUFFIXES", "IMAGE_SUFFIXES", "LAYER_COLORS",
    "LDRAW_PART", "LDU_PER_BRICK", "LDU_PER_STUD", "EpisodeStep", "Placement", "episode_frames",
    "episode_step", "layer_color", "place_bricks", "placement_order", "play_steps",
    "render_text", "replay", "save_episode", "save_frames", "save_ldraw", "save_structure_image",
    "structure_figure", "structure_rgb", "to_ldraw",
]  # fmt: skip
