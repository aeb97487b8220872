"""Geometry: studs, layers and overlaps, the same for Python numbers, numpy and JAX."""

from __future__ import annotations

import subprocess
import sys

import jax.numpy as jnp
import numpy as np
import pytest

from reverse_rl.geometry import (
    BRICK_WIDTH,
    NUM_POSITIONS,
    STUD_OFFSET,
    overlap,
    overlapping_pairs,
    stud_x,
    tree_geometry,
)


def test_constants_are_the_references():
    assert (NUM_POSITIONS, STUD_OFFSET, BRICK_WIDTH) == (7, 3, 4)


@pytest.mark.parametrize("p", range(NUM_POSITIONS))
def test_stud_x_is_p_minus_3_right_of_the_parent(p):
    assert stud_x(5, p) == 5 + p - 3
    np.testing.assert_array_equal(stud_x(np.array([0, 5]), p), [p - 3, p + 2])
    np.testing.assert_array_equal(stud_x(jnp.array([0, 5]), p), [p - 3, p + 2])


def test_overlap_is_the_same_on_every_kind_of_number():
    cases = [((1, 0), (1, 3), True), ((1, 0), (1, 4), False), ((1, 0), (1, -4), False),
             ((1, 0), (2, 0), False), ((2, -3), (2, 0), True)]  # fmt: skip
    for (la, xa), (lb, xb), expected in cases:
        assert bool(overlap(la, xa, lb, xb)) is expected
        assert bool(overlap(lb, xb, la, xa)) is expected
    layers, xs = zip(*[(c[0][0], c[0][1]) for c in cases], strict=True)
    other_layers, other_xs = zip(*[(c[1][0], c[1][1]) for c in cases], strict=True)
    expected = [c[2] for c in cases]
    for xp in (np, jnp):
        got = overlap(xp.array(layers), xp.array(xs), xp.array(other_layers), xp.array(other_xs))
        np.testing.assert_array_equal(np.asarray(got), expected)


def test_tree_geometry_of_a_structure():
    layer, x = tree_geometry([-1, 0, 0, 1], [-1, 0, 2, 6])
    assert layer.tolist() == [0, 1, 1, 2] and x.tolist() == [0, -3, -1, 0]
    assert layer.dtype == np.int64 and x.dtype == np.int64


def test_tree_geometry_leaves_what_the_base_does_not_carry_unplaced():
    # 1 loose, 2 on loose 1, 3 and 4 a cycle, 5 on a parent out of range, 6 on the base.
    layer, x = tree_geometry([-1, -1, 1, 4, 3, 9, 0], [-1, -1, 3, 3, 3, 3, 6])
    assert layer.tolist() == [0, -1, -1, -1, -1, -1, 1]
    assert x.tolist() == [0, 0, 0, 0, 0, 0, 3]


def test_overlapping_pairs_skip_unplaced_bricks():
    layer, x = np.array([0, 1, 1, -1, -1]), np.array([0, 0, 2, 0, 0])
    assert overlapping_pairs(layer, x) == [(1, 2)]


def test_geometry_and_rule_sets_import_nothing_heavy():
    code = (
        "import sys; import reverse_rl.geometry, reverse_rl.rulesets, reverse_rl.structures; "
        "bad = [m for m in sys.modules if m == 'jax' or m.startswith('reverse_rl.env')]; "
        "assert not bad, bad"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)
