"""Masked action heads over ``(brick, target, position)`` triples.

A head turns a flat logit vector and the environment's joint action mask
(bool ``[N, N, P]``) into a distribution over int32 triples ``(b, w, p)``. Every
function here handles ONE example without a batch axis; callers ``vmap``. All
heads are frozen dataclasses, so they are hashable and can be closed over or
passed as static arguments to ``jax.jit``.

Every head is built from the single masked categorical of :mod:`reverse_rl.agents.masked`
(:func:`~reverse_rl.agents.masked.masked_log_softmax`, ``masked_entropy``,
``masked_sample``, ``masked_argmax``), so the masking rule lives in one place: a masked
logit becomes ``jnp.finfo(dtype).min`` and a masked option contributes exactly zero to
the entropy.
"""

from __future__ import annotations

import abc
import dataclasses

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from reverse_rl.agents.masked import (
    branch_masks,
    masked_argmax,
    masked_entropy,
    masked_log_softmax,
    masked_sample,
    safe_rows,
    sum_log_probs,
)
from reverse_rl.env.types import NUM_POSITIONS

__all__ = [
    "HEAD_KINDS",
    "ActionHead",
    "AutoregressiveHead",
    "BrickConditionedHead",
    "BrickHead",
    "FactorizedHead",
    "JointHead",
    "make_head",
]


def _triple(b: jax.Array, w: jax.Array, p: jax.Array) -> jax.Array:
    return jnp.stack([b, w, p]).astype(jnp.int32)


@dataclasses.dataclass(frozen=True)
class ActionHead(abc.ABC):
    """A masked distribution over action triples ``(b, w, p)`` for one example.

    ``logits`` is a flat float vector of length :attr:`num_logits`; ``mask`` is
    the environment's joint bool mask ``[N, N, P]``, never all False. Actions
    are int32 ``[3]``. Methods are pure and jit/vmap/grad compatible.
    """

    n_bricks: int
    n_positions: int = NUM_POSITIONS

    @property
    @abc.abstractmethod
    def num_logits(self) -> int:
        """Length of the flat logit vector this head reads."""

    @abc.abstractmethod
    def sample(self, key: jax.Array, logits: ArrayLike, mask: ArrayLike) -> jax.Array:
        """Draw an action, int32 ``[3]``."""

    @abc.abstractmethod
    def mode(self, logits: ArrayLike, mask: ArrayLike) -> jax.Array:
        """The deterministic (greedy) action, int32 ``[3]``."""

    @abc.abstractmethod
    def log_prob(self, logits: ArrayLike, mask: ArrayLike, action: ArrayLike) -> jax.Array:
        """Log-probability of ``action``, a float scalar.

        A masked action gets about ``finfo(dtype).min``: finite, never ``-inf``.
        """

    @abc.abstractmethod
    def entropy(self, logits: ArrayLike, mask: ArrayLike) -> jax.Array:
        """Entropy of the masked distribution, a float scalar."""

    @property
    def free_logits(self) -> int:
        """How many of the last logits do not depend on the state: the network holds them
        as free parameters (a Gaussian's log standard deviations); none here."""
        return 0

    @property
    def mask_shape(self) -> tuple[int, ...]:
        """Shape of the compact mask this head reads (see :meth:`compress`)."""
        return (self.n_bricks, self.n_bricks, self.n_positions)

    def compress(self, mask: ArrayLike) -> jax.Array:
        """The part of a joint mask ``[N, N, P]`` this head needs.

        Rollouts store this instead of the joint mask, so every later pass over
        the data (each epoch's minibatches) reads and reduces less. Every method
        accepts either form.
        """
        return jnp.asarray(mask, bool)

    def _check(self, logits: ArrayLike, mask: ArrayLike) -> tuple[jax.Array, jax.Array]:
        # Shapes are static under jit, so a mismatch fails at trace time with a
        # readable message instead of as a silent mis-slice.
        logits = jnp.asarray(logits)
        mask = jnp.asarray(mask, bool)
        n, p = self.n_bricks, self.n_positions
        if logits.shape != (self.num_logits,):
            raise ValueError(
                f"{type(self).__name__} expects logits of shape ({self.num_logits},), "
                f"got {logits.shape}; vmap over batch axes"
            )
        if mask.shape == (n, n, p):
            mask = self.compress(mask)
        if mask.shape != self.mask_shape:
            raise ValueError(
                f"expected a mask of shape {(n, n, p)} or {self.mask_shape}, got {mask.shape}"
            )
        return logits, mask


@dataclasses.dataclass(frozen=True)
class FactorizedHead(ActionHead):
    """Three independent categoricals over b, w and p (SB3 ``MultiDiscrete``).

    Logits are ``[b (N), w (N), p (P)]`` concatenated; each branch is masked by
    its marginal (:func:`branch_masks`). As in SB3, a sampled triple is allowed
    branch by branch but need not be allowed jointly.
    """

    @property
    def num_logits(self) -> int:
        """``N + N + P``."""
        return 2 * self.n_bricks + self.n_positions

    def _branches(self, logits: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        n = self.n_bricks
        return logits[:n], logits[n : 2 * n], logits[2 * n :]

    @property
    def mask_shape(self) -> tuple[int, ...]:
        """The three branch masks concatenated: ``(N + N + P,)``."""
        return (self.num_logits,)

    def compress(self, mask: ArrayLike) -> jax.Array:
        """The branch marginals of the joint mask, concatenated like the logits."""
        return jnp.concatenate(branch_masks(mask))

    def sample(self, key: jax.Array, logits: ArrayLike, mask: ArrayLike) -> jax.Array:
        """Sample each branch independently."""
        logits, mask = self._check(logits, mask)
        (l_b, l_w, l_p), (m_b, m_w, m_p) = self._branches(logits), self._branches(mask)
        k_b, k_w, k_p = jax.random.split(key, 3)
        return _triple(
            masked_sample(k_b, l_b, m_b), masked_sample(k_w, l_w, m_w), masked_sample(k_p, l_p, m_p)
        )

    def mode(self, logits: ArrayLike, mask: ArrayLike) -> jax.Array:
        """Argmax of each branch."""
        logits, mask = self._check(logits, mask)
        (l_b, l_w, l_p), (m_b, m_w, m_p) = self._branches(logits), self._branches(mask)
        return _triple(masked_argmax(l_b, m_b), masked_argmax(l_w, m_w), masked_argmax(l_p, m_p))

    def log_prob(self, logits: ArrayLike, mask: ArrayLike, action: ArrayLike) -> jax.Array:
        """Sum of the three branch log-probabilities."""
        logits, mask = self._check(logits, mask)
        action = jnp.asarray(action)
        (l_b, l_w, l_p), (m_b, m_w, m_p) = self._branches(logits), self._branches(mask)
        return sum_log_probs(
            masked_log_softmax(l_b, m_b)[action[0]],
            masked_log_softmax(l_w, m_w)[action[1]],
            masked_log_softmax(l_p, m_p)[action[2]],
        )

    def entropy(self, logits: ArrayLike, mask: ArrayLike) -> jax.Array:
        """Sum of the three branch entropies (exact: the branches are independent)."""
        logits, mask = self._check(logits, mask)
        (l_b, l_w, l_p), (m_b, m_w, m_p) = self._branches(logits), self._branches(mask)
        return masked_entropy(l_b, m_b) + masked_entropy(l_w, m_w) + masked_entropy(l_p, m_p)


@dataclasses.dataclass(frozen=True)
class JointHead(ActionHead):
    """One categorical over all ``N * N * P`` triples, in C (row-major) order."""

    @property
    def num_logits(self) -> int:
        """``N * N * P``."""
        return self.n_bricks * self.n_bricks * self.n_positions

    def _unravel(self, index: jax.Array) -> jax.Array:
        shape = (self.n_bricks, self.n_bricks, self.n_positions)
        return _triple(*jnp.unravel_index(index, shape))

    def _flat_index(self, action: jax.Array) -> jax.Array:
        n, p = self.n_bricks, self.n_positions
        return (action[0] * n + action[1]) * p + action[2]

    def sample(self, key: jax.Array, logits: ArrayLike, mask: ArrayLike) -> jax.Array:
        """Sample a flat index and unravel it to a triple."""
        logits, mask = self._check(logits, mask)
        return self._unravel(masked_sample(key, logits, mask.reshape(-1)))

    def mode(self, logits: ArrayLike, mask: ArrayLike) -> jax.Array:
        """The allowed triple with the largest logit."""
        logits, mask = self._check(logits, mask)
        return self._unravel(masked_argmax(logits, mask.reshape(-1)))

    def log_prob(self, logits: ArrayLike, mask: ArrayLike, action: ArrayLike) -> jax.Array:
        """Log-probability of the triple under the softmax over allowed triples."""
        logits, mask = self._check(logits, mask)
        action = jnp.asarray(action)
        return masked_log_softmax(logits, mask.reshape(-1))[self._flat_index(action)]

    def entropy(self, logits: ArrayLike, mask: ArrayLike) -> jax.Array:
        """Entropy over allowed triples."""
        logits, mask = self._check(logits, mask)
        return masked_entropy(logits, mask.reshape(-1))


@dataclasses.dataclass(frozen=True)
class AutoregressiveHead(ActionHead):
    """``pi(b, w, p) = pi(b) pi(w | b) pi(p | b, w)``, every factor masked exactly.

    Logits are the brick logits ``[N]``, then a target table ``[N, N]`` (row
    ``b`` holds the logits of ``w`` given ``b``), then a position table
    ``[N, N, P]``, all flattened and concatenated. Each conditional is masked by
    the joint mask restricted to its prefix, so every sampled triple is allowed
    jointly.
    """

    @property
    def num_logits(self) -> int:
        """``N + N * N + N * N * P``."""
        n, p = self.n_bricks, self.n_positions
        return n + n * n + n * n * p

    def _tables(self, logits: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        n, p = self.n_bricks, self.n_positions
        brick = logits[:n]
        target = logits[n : n + n * n].reshape(n, n)
        position = logits[n + n * n :].reshape(n, n, p)
        return brick, target, position

    @staticmethod
    def _masks(mask: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        # Conditional masks for every prefix at once: [N], [N, N], [N, N, P].
        return jnp.any(mask, axis=(1, 2)), safe_rows(jnp.any(mask, axis=2)), safe_rows(mask)

    def sample(self, key: jax.Array, logits: ArrayLike, mask: ArrayLike) -> jax.Array:
        """Sample b, then w given b, then p given (b, w)."""
        logits, mask = self._check(logits, mask)
        brick, target, position = self._tables(logits)
        m_b, m_w, m_p = self._masks(mask)
        k_b, k_w, k_p = jax.random.split(key, 3)
        b = masked_sample(k_b, brick, m_b)
        w = masked_sample(k_w, target[b], m_w[b])
        p = masked_sample(k_p, position[b, w], m_p[b, w])
        return _triple(b, w, p)

    def mode(self, logits: ArrayLike, mask: ArrayLike) -> jax.Array:
        """Greedy decoding: argmax b, then argmax w given b, then argmax p given (b, w).

        This is the step-by-step greedy action, not necessarily the most
        probable triple.
        """
        logits, mask = self._check(logits, mask)
        brick, target, position = self._tables(logits)
        m_b, m_w, m_p = self._masks(mask)
        b = masked_argmax(brick, m_b)
        w = masked_argmax(target[b], m_w[b])
        p = masked_argmax(position[b, w], m_p[b, w])
        return _triple(b, w, p)

    def log_prob(self, logits: ArrayLike, mask: ArrayLike, action: ArrayLike) -> jax.Array:
        """Sum of the three conditional log-probabilities along the action's prefix."""
        logits, mask = self._check(logits, mask)
        brick, target, position = self._tables(logits)
        m_b, m_w, m_p = self._masks(mask)
        action = jnp.asarray(action)
        b, w, p = action[0], action[1], action[2]
        return sum_log_probs(
            masked_log_softmax(brick, m_b)[b],
            masked_log_softmax(target[b], m_w[b])[w],
            masked_log_softmax(position[b, w], m_p[b, w])[p],
        )

    def along(
        self, logits: ArrayLike, mask: ArrayLike, action: ArrayLike
    ) -> tuple[jax.Array, jax.Array]:
        """``(log_prob, prefix entropy)`` of ``action`` from the logits along its prefix
        only, ``[N + N + P]``: the brick logits, the target logits of row ``b`` and the
        position logits of ``(b, w)`` (what :meth:`log_prob` reads of the full table).

        The log-probability equals :meth:`log_prob`'s; the entropy is that of each factor
        on the action's prefix, ``H(b) + H(w | b) + H(p | b, w)``, not the chain's (which
        needs every row). A network that can produce only these logits (the entity
        network's ``action`` argument) spares the ``N^2`` pair logits of a training batch.
        """
        logits = jnp.asarray(logits)
        mask = jnp.asarray(mask, bool)
        n, p = self.n_bricks, self.n_positions
        if logits.shape != (2 * n + p,):
            raise ValueError(f"expected logits along a prefix of shape ({2 * n + p},), "
                             f"got {logits.shape}")  # fmt: skip
        if mask.shape != (n, n, p):
            raise ValueError(f"expected a mask of shape {(n, n, p)}, got {mask.shape}")
        action = jnp.asarray(action)
        b, w, a_p = action[0], action[1], action[2]
        brick, target, position = logits[:n], logits[n : 2 * n], logits[2 * n :]
        m_b, m_w, m_p = self._masks(mask)
        log_prob = sum_log_probs(
            masked_log_softmax(brick, m_b)[b],
            masked_log_softmax(target, m_w[b])[w],
            masked_log_softmax(position, m_p[b, w])[a_p],
        )
        entropy = (
            masked_entropy(brick, m_b)
            + masked_entropy(target, m_w[b])
            + masked_entropy(position, m_p[b, w])
        )
        return log_prob, entropy

    def entropy(self, logits: ArrayLike, mask: ArrayLike) -> jax.Array:
        """Exact entropy ``H(b) + sum_b pi(b) [H(w|b) + sum_w pi(w|b) H(p|b,w)]``."""
        logits, mask = self._check(logits, mask)
        brick, target, position = self._tables(logits)
        m_b, m_w, m_p = self._masks(mask)
        prob_w = jnp.exp(masked_log_softmax(target, m_w))
        h_p = masked_entropy(position, m_p)
        # Rows under a disallowed prefix were made safe, not removed: the
        # ``where``s drop them exactly, values and gradients alike.
        h_wp = masked_entropy(target, m_w) + jnp.sum(jnp.where(m_w, prob_w * h_p, 0.0), axis=-1)
        prob_b = jnp.exp(masked_log_softmax(brick, m_b))
        return masked_entropy(brick, m_b) + jnp.sum(jnp.where(m_b, prob_b * h_wp, 0.0))


@dataclasses.dataclass(frozen=True)
class BrickConditionedHead(AutoregressiveHead):
    """The autoregressive chain ``pi(b) pi(w | b) pi(p | b, w)`` with position logits that
    depend on the brick alone: ``N + N * N + N * P`` logits instead of ``N + N * N + N * N * P``.

    The factor of ``p`` is still masked by the joint mask of ``(b, w, .)``, so every
    sampled triple is allowed and each conditional sums to one exactly. In assembly a
    brick has one goal parent and one goal position, so the position needs no table per
    target; the saving (7x fewer weights in the output layer at any ``N``) is what makes a
    100-brick structure affordable on a CPU.
    """

    @property
    def num_logits(self) -> int:
        """``N + N * N + N * P``."""
        n, p = self.n_bricks, self.n_positions
        return n + n * n + n * p

    def _tables(self, logits: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        n, p = self.n_bricks, self.n_positions
        brick = logits[:n]
        target = logits[n : n + n * n].reshape(n, n)
        # One position row per brick, shared by all its targets; the masks stay per target.
        position = jnp.broadcast_to(logits[n + n * n :].reshape(n, 1, p), (n, n, p))
        return brick, target, position


@dataclasses.dataclass(frozen=True)
class BrickHead(ActionHead):
    """A categorical over the brick only, for tasks (disassembly) that need no more.

    Sampled actions are ``(b, 0, 0)``; :meth:`log_prob` reads only ``action[0]``.
    The brick is masked by the joint mask's brick marginal.
    """

    @property
    def num_logits(self) -> int:
        """``N``."""
        return self.n_bricks

    @property
    def mask_shape(self) -> tuple[int, ...]:
        """The brick marginal: ``(N,)``."""
        return (self.n_bricks,)

    def compress(self, mask: ArrayLike) -> jax.Array:
        """The brick marginal of the joint mask."""
        return jnp.any(jnp.asarray(mask, bool), axis=(1, 2))

    def sample(self, key: jax.Array, logits: ArrayLike, mask: ArrayLike) -> jax.Array:
        """Sample a brick; target and position are 0."""
        logits, mask = self._check(logits, mask)
        b = masked_sample(key, logits, mask)
        return _triple(b, jnp.zeros_like(b), jnp.zeros_like(b))

    def mode(self, logits: ArrayLike, mask: ArrayLike) -> jax.Array:
        """The allowed brick with the largest logit; target and position are 0."""
        logits, mask = self._check(logits, mask)
        b = masked_argmax(logits, mask)
        return _triple(b, jnp.zeros_like(b), jnp.zeros_like(b))

    def log_prob(self, logits: ArrayLike, mask: ArrayLike, action: ArrayLike) -> jax.Array:
        """Log-probability of the brick ``action[0]``."""
        logits, mask = self._check(logits, mask)
        return masked_log_softmax(logits, mask)[jnp.asarray(action)[0]]

    def entropy(self, logits: ArrayLike, mask: ArrayLike) -> jax.Array:
        """Entropy of the brick distribution."""
        logits, mask = self._check(logits, mask)
        return masked_entropy(logits, mask)


HEAD_KINDS: dict[str, type[ActionHead]] = {  # keys: reverse_rl.agents.config.HEADS
    "factorized": FactorizedHead,
    "joint": JointHead,
    "autoregressive": AutoregressiveHead,
    "brick": BrickHead,
    "brick-conditioned": BrickConditionedHead,
}
"""Head class for each ``kind`` accepted by :func:`make_head`."""


def make_head(kind: str, n_bricks: int, n_positions: int = NUM_POSITIONS) -> ActionHead:
    """Build the head named ``kind``: one of :data:`HEAD_KINDS`."""
    try:
        cls = HEAD_KINDS[kind]
    except KeyError:
        raise ValueError(
            f"unknown head kind {kind!r}; expected one of {sorted(HEAD_KINDS)}"
        ) from None
    if n_bricks < 1 or n_positions < 1:
        raise ValueError(f"need n_bricks >= 1 and n_positions >= 1, got {n_bricks}, {n_positions}")
    return cls(n_bricks=n_bricks, n_positions=n_positions)
