"""The one masked categorical that every action head is built from.

A masked logit becomes ``jnp.finfo(dtype).min`` and a masked option contributes exactly
zero to the entropy; sampling and the greedy choice only ever land on allowed entries.
Every function works over the last axis (leading axes are rows) and is pure and
jit/vmap/grad compatible, so the masking rule lives here once.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

__all__ = [
    "branch_masks",
    "mask_logits",
    "masked_argmax",
    "masked_entropy",
    "masked_log_softmax",
    "masked_sample",
    "safe_rows",
    "sum_log_probs",
]


def mask_logits(logits: ArrayLike, mask: ArrayLike) -> jax.Array:
    """Replace masked logits by the dtype's most negative finite value.

    The finite floor (rather than ``-inf``) keeps ``logits - max`` and every
    product with a zero probability finite, so neither values nor gradients can
    become NaN; ``exp`` of it still underflows to exactly zero.
    """
    logits = jnp.asarray(logits)
    return jnp.where(jnp.asarray(mask, bool), logits, jnp.finfo(logits.dtype).min)


def masked_log_softmax(logits: ArrayLike, mask: ArrayLike) -> jax.Array:
    """Log-probabilities over the last axis, renormalized over allowed entries.

    Masked entries get a huge negative (finite) value and zero gradient. Each
    row must allow at least one entry.
    """
    return jax.nn.log_softmax(mask_logits(logits, mask), axis=-1)


def masked_entropy(logits: ArrayLike, mask: ArrayLike) -> jax.Array:
    """Entropy of each row's masked categorical (reduces the last axis)."""
    mask = jnp.asarray(mask, bool)
    log_p = masked_log_softmax(logits, mask)
    # Masked probabilities already underflow to 0; the ``where`` makes the zero
    # term (and its zero gradient) a rule instead of a numerical accident.
    terms = jnp.where(mask, jnp.exp(log_p) * log_p, 0.0)
    return -jnp.sum(terms, axis=-1)


def _scores(logits: ArrayLike, mask: ArrayLike) -> jax.Array:
    # Allowed entries are clamped to the finite floor and masked ones pushed to
    # -inf, so the argmax lands on an allowed entry even when allowed logits
    # are themselves extreme.
    logits = jnp.asarray(logits)
    floor = jnp.finfo(logits.dtype).min
    return jnp.where(jnp.asarray(mask, bool), jnp.maximum(logits, floor), -jnp.inf)


def masked_argmax(logits: ArrayLike, mask: ArrayLike) -> jax.Array:
    """Index (int32) of the largest allowed logit in each row (the first of equals, as
    ``jnp.argmax``)."""
    scores = _scores(logits, mask)
    # XLA's CPU argmax is a reduction over (value, index) pairs that does not vectorize:
    # on 128 rows of the joint head's 700 logits it took 0.39 ms where a max followed by
    # a min over the indices of the maximum takes 0.11 ms, with the same result.
    top = jnp.max(scores, axis=-1, keepdims=True)
    size = scores.shape[-1]
    index = jnp.arange(size, dtype=jnp.int32)
    first = jnp.min(jnp.where(scores == top, index, size), axis=-1)
    # A NaN score matches nothing; keep the index in range.
    return jnp.minimum(first, size - 1)


def masked_sample(key: jax.Array, logits: ArrayLike, mask: ArrayLike) -> jax.Array:
    """Sample an allowed index (int32) per row from the masked softmax.

    Gumbel-max: the argmax of ``logits + Gumbel noise`` is distributed as the
    softmax, and restricting the argmax to allowed entries renormalizes it.
    """
    logits = jnp.asarray(logits)
    noise = jax.random.gumbel(key, logits.shape, logits.dtype)
    return masked_argmax(logits + noise, mask)


def safe_rows(mask: jax.Array) -> jax.Array:
    """bool [..., K]: ``mask`` with every row that allows nothing made all True.

    For conditional masks, whose rows under a disallowed choice are empty: such a row
    carries zero weight, and an unrestricted one keeps its softmax finite without
    relying on the floor."""
    return jnp.where(jnp.any(mask, axis=-1, keepdims=True), mask, True)


def branch_masks(mask: ArrayLike) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Marginal masks ``(brick [N], target [N], position [P])`` of a joint mask.

    An option is allowed in a branch when some allowed triple uses it.
    """
    mask = jnp.asarray(mask, bool)
    return (
        jnp.any(mask, axis=(1, 2)),
        jnp.any(mask, axis=(0, 2)),
        jnp.any(mask, axis=(0, 1)),
    )


def sum_log_probs(*terms: jax.Array) -> jax.Array:
    """The sum of masked log-probabilities ``terms``, kept at or above the dtype's floor."""
    # Two floored terms would add up to -inf; keeping the floor keeps a masked
    # action's log-probability finite, so ratios of two of them stay defined.
    total = sum(terms[1:], start=terms[0])
    return jnp.maximum(total, jnp.finfo(total.dtype).min)
