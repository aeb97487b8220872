"""Masked action heads checked against an independent numpy reference."""

from __future__ import annotations

import functools
import itertools
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from reverse_rl.agents.heads import HEAD_KINDS, AutoregressiveHead, make_head
from reverse_rl.agents.masked import (
    branch_masks,
    mask_logits,
    masked_argmax,
    masked_entropy,
    masked_log_softmax,
)

P = 7
KINDS = tuple(HEAD_KINDS)
SETTINGS = settings(max_examples=10, deadline=None, database=None)
"""Ten examples a property: each (kind, N) compiles once per process, the examples after
the first cost little, and every kind meets several masks across the file's properties."""

pytestmark = pytest.mark.timeout(300)


# --------------------------------------------------------------------------- #
# Independent numpy reference.
# --------------------------------------------------------------------------- #


def np_softmax(logits: np.ndarray, allowed: np.ndarray) -> np.ndarray:
    """Softmax renormalized over allowed entries, exactly 0 elsewhere (float64)."""
    x = np.asarray(logits, np.float64)
    e = np.where(allowed, np.exp(x - x[allowed].max()), 0.0)
    return e / e.sum()


def np_marginals(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Brick, target and position marginals of a joint mask, computed in numpy."""
    return (
        np.asarray(mask.any(axis=(1, 2))),
        np.asarray(mask.any(axis=(0, 2))),
        np.asarray(mask.any(axis=(0, 1))),
    )


def ref_probs(kind: str, logits: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Probability of every triple ``[N, N, P]`` under the head ``kind``."""
    n = mask.shape[0]
    m_b, m_w, m_p = np_marginals(mask)
    probs = np.zeros(mask.shape)
    if kind == "factorized":
        p_b = np_softmax(logits[:n], m_b)
        p_w = np_softmax(logits[n : 2 * n], m_w)
        p_p = np_softmax(logits[2 * n :], m_p)
        probs = p_b[:, None, None] * p_w[None, :, None] * p_p[None, None, :]
    elif kind == "joint":
        probs = np_softmax(logits, mask.ravel()).reshape(mask.shape)
    elif kind == "autoregressive":
        p_b = np_softmax(logits[:n], m_b)
        target = logits[n : n + n * n].reshape(n, n)
        position = logits[n + n * n :].reshape(n, n, P)
        for b in np.flatnonzero(m_b):
            m_w_given_b = np.asarray(mask[b].any(axis=1))
            p_w = np_softmax(target[b], m_w_given_b)
            for w in np.flatnonzero(m_w_given_b):
                probs[b, w] = p_b[b] * p_w[w] * np_softmax(position[b, w], mask[b, w])
    elif kind == "brick-conditioned":
        p_b = np_softmax(logits[:n], m_b)
        target = logits[n : n + n * n].reshape(n, n)
        position = logits[n + n * n :].reshape(n, P)
        for b in np.flatnonzero(m_b):
            m_w_given_b = np.asarray(mask[b].any(axis=1))
            p_w = np_softmax(target[b], m_w_given_b)
            for w in np.flatnonzero(m_w_given_b):
                probs[b, w] = p_b[b] * p_w[w] * np_softmax(position[b], mask[b, w])
    elif kind == "brick":
        probs[:, 0, 0] = np_softmax(logits, m_b)
    else:
        raise AssertionError(kind)
    return probs


def logit_support(kind: str, mask: np.ndarray) -> np.ndarray:
    """Which logits belong to an allowed option (all others must get zero gradient)."""
    m_b, m_w, m_p = np_marginals(mask)
    return {
        "factorized": np.concatenate([m_b, m_w, m_p]),
        "joint": mask.ravel(),
        "autoregressive": np.concatenate([m_b, np.asarray(mask.any(axis=2)).ravel(), mask.ravel()]),
        "brick-conditioned": np.concatenate(
            [m_b, np.asarray(mask.any(axis=2)).ravel(), np.asarray(mask.any(axis=1)).ravel()]
        ),
        "brick": m_b,
    }[kind]


def all_triples(n: int) -> np.ndarray:
    return np.array(list(itertools.product(range(n), range(n), range(P))), np.int32)


def random_mask(rng: np.random.Generator, n: int, density: float) -> np.ndarray:
    """A random joint mask with at least one allowed triple."""
    mask = rng.random((n, n, P)) < density
    mask[tuple(rng.integers(0, (n, n, P)))] = True
    return mask


def single_mask(n: int, triple: tuple[int, int, int]) -> np.ndarray:
    mask = np.zeros((n, n, P), bool)
    mask[triple] = True
    return mask


@functools.cache
def compiled(kind: str, n: int) -> SimpleNamespace:
    """Jitted (and vmapped) head functions, built once per (kind, N) to bound compiles."""
    head = make_head(kind, n)
    per_key = jax.vmap(head.sample, in_axes=(0, None, None))
    return SimpleNamespace(
        head=head,
        # keys [M, S], logits [M, L], masks [M, N, N, P] -> actions [M, S, 3]
        sample=jax.jit(jax.vmap(per_key)),
        log_prob_all=jax.jit(jax.vmap(head.log_prob, in_axes=(None, None, 0))),
        entropy=jax.jit(head.entropy),
        mode=jax.jit(head.mode),
        grad_log_prob=jax.jit(jax.grad(head.log_prob)),
        grad_entropy=jax.jit(jax.grad(head.entropy)),
    )


@st.composite
def cases(draw: st.DrawFn, kinds: tuple[str, ...] = KINDS) -> tuple[str, np.ndarray, np.ndarray]:
    """(kind, logits, mask): hypothesis' bool arrays are often very sparse, as wanted."""
    kind = draw(st.sampled_from(kinds))
    n = draw(st.sampled_from([3, 4]))
    mask = draw(hnp.arrays(np.bool_, (n, n, P)))
    forced = draw(st.tuples(*(st.integers(0, s - 1) for s in (n, n, P))))
    mask[forced] = True
    num_logits = make_head(kind, n).num_logits
    # No subnormals: XLA on the CPU flushes them to zero, so -1e-45 ties with 0 in the
    # program while numpy, which keeps them, ranks it below.
    elements = st.floats(-8.0, 8.0, width=32, allow_subnormal=False)
    logits = draw(hnp.arrays(np.float32, (num_logits,), elements=elements))
    return kind, logits, mask


# --------------------------------------------------------------------------- #
# Tests.
# --------------------------------------------------------------------------- #


@pytest.mark.parametrize("n", [1, 3, 5])
def test_num_logits(n: int) -> None:
    assert make_head("factorized", n).num_logits == n + n + P
    assert make_head("joint", n).num_logits == n * n * P
    assert make_head("autoregressive", n).num_logits == n + n * n + n * n * P
    assert make_head("brick-conditioned", n).num_logits == n + n * n + n * P
    assert make_head("brick", n).num_logits == n


def test_make_head_rejects_bad_arguments() -> None:
    with pytest.raises(ValueError, match="unknown head kind"):
        make_head("gaussian", 3)
    with pytest.raises(ValueError):
        make_head("joint", 0)


def test_heads_are_hashable_static_values() -> None:
    assert make_head("joint", 4) == make_head("joint", 4)
    assert hash(make_head("autoregressive", 4)) == hash(AutoregressiveHead(4))
    with pytest.raises(AttributeError):
        make_head("joint", 4).n_bricks = 5  # type: ignore[misc]


def test_wrong_shapes_are_rejected() -> None:
    head = make_head("joint", 3)
    mask = np.ones((3, 3, P), bool)
    with pytest.raises(ValueError, match="logits"):
        head.entropy(jnp.zeros((head.num_logits + 1,)), mask)
    with pytest.raises(ValueError, match="mask"):
        head.entropy(jnp.zeros((head.num_logits,)), mask[:2])


def test_branch_masks_are_marginals() -> None:
    rng = np.random.default_rng(0)
    mask = random_mask(rng, 4, 0.1)
    m_b, m_w, m_p = branch_masks(mask)
    assert m_b.shape == (4,) and m_w.shape == (4,) and m_p.shape == (P,)
    for got, axes in zip((m_b, m_w, m_p), ((1, 2), (0, 2), (0, 1)), strict=True):
        np.testing.assert_array_equal(got, np.any(mask, axis=axes))


def test_masked_categorical_rule() -> None:
    logits = jnp.array([1.0, 2.0, 3.0, -1.0], jnp.float32)
    mask = jnp.array([True, False, True, False])
    floor = jnp.finfo(jnp.float32).min
    np.testing.assert_array_equal(mask_logits(logits, mask), [1.0, floor, 3.0, floor])
    log_p = masked_log_softmax(logits, mask)
    assert np.isfinite(np.asarray(log_p)).all()
    np.testing.assert_allclose(
        np.exp(log_p), np_softmax(np.asarray(logits), np.asarray(mask)), rtol=1e-6
    )
    p = np_softmax(np.asarray(logits), np.asarray(mask))[[0, 2]]
    expected = -np.sum(p * np.log(p))
    np.testing.assert_allclose(masked_entropy(logits, mask), expected, rtol=1e-6)
    # Rows are reduced independently.
    rows = jnp.stack([logits, logits[::-1]])
    row_masks = jnp.stack([mask, mask[::-1]])
    np.testing.assert_allclose(masked_entropy(rows, row_masks), [expected, expected], rtol=1e-6)


@given(
    hnp.arrays(np.float32, (6, 9), elements=st.sampled_from([-3.0, 0.0, 1.5, 2.0, -np.inf])),
    hnp.arrays(bool, (6, 9)),
)
@SETTINGS
def test_masked_argmax_is_the_first_allowed_maximum(logits: np.ndarray, mask: np.ndarray) -> None:
    # Few distinct values, so ties are common: the first of equal maxima wins, as in numpy,
    # and a row with nothing allowed (or only -inf) gives index 0.
    scores = np.where(mask, np.maximum(logits, np.finfo(np.float32).min), -np.inf)
    expected = np.argmax(scores, axis=-1)
    got = masked_argmax(jnp.asarray(logits), jnp.asarray(mask))
    assert got.dtype == jnp.int32
    np.testing.assert_array_equal(got, expected)
    np.testing.assert_array_equal(jax.jit(jax.vmap(masked_argmax))(logits, mask), expected)


@pytest.mark.parametrize("kind", KINDS)
# N = 5 compiles every head's sampler again for the same rule (N = 4 is met in the others).
@pytest.mark.parametrize("n", [3, pytest.param(5, marks=pytest.mark.slow)])
def test_samples_are_never_masked(kind: str, n: int) -> None:
    rng = np.random.default_rng(10 * KINDS.index(kind) + n)
    densities = [0.0, 0.02, 0.05, 0.1, 0.3, 0.6, 1.0]
    masks = np.stack([random_mask(rng, n, densities[i % len(densities)]) for i in range(48)])
    fns = compiled(kind, n)
    logits = rng.normal(0.0, 3.0, (len(masks), fns.head.num_logits)).astype(np.float32)
    keys = jax.random.split(jax.random.key(n), len(masks) * 64).reshape(len(masks), 64)
    actions = np.asarray(fns.sample(keys, logits, masks))
    assert actions.shape == (len(masks), 64, 3) and actions.dtype == np.int32
    for mask, lg, acts in zip(masks, logits, actions, strict=True):
        b, w, p = acts.T
        m_b, m_w, m_p = np_marginals(mask)
        assert m_b[b].all()
        if kind == "brick":
            assert (w == 0).all() and (p == 0).all()
        elif kind == "factorized":
            assert m_w[w].all() and m_p[p].all()
        else:
            assert mask[b, w, p].all()
        assert (ref_probs(kind, lg, mask)[b, w, p] > 0).all()


@pytest.mark.parametrize("kind", KINDS)
def test_sample_frequencies_match_probabilities(kind: str) -> None:
    n, draws = 3, 20_000
    rng = np.random.default_rng(7)
    mask = random_mask(rng, n, 0.3)
    fns = compiled(kind, n)
    logits = rng.normal(0.0, 1.5, fns.head.num_logits).astype(np.float32)
    keys = jax.random.split(jax.random.key(1), draws)[None]
    actions = np.asarray(fns.sample(keys, logits[None], mask[None]))[0]
    counts = np.zeros(mask.shape)
    np.add.at(counts, tuple(actions.T), 1.0)
    total_variation = 0.5 * np.abs(counts / draws - ref_probs(kind, logits, mask)).sum()
    assert total_variation < 0.05


@SETTINGS
@given(cases())
def test_log_prob_matches_numpy(case: tuple[str, np.ndarray, np.ndarray]) -> None:
    kind, logits, mask = case
    n = mask.shape[0]
    fns = compiled(kind, n)
    probs = ref_probs(kind, logits, mask)
    triples = all_triples(n)
    log_prob = np.asarray(fns.log_prob_all(logits, mask, triples)).reshape(mask.shape)
    if kind == "brick":
        # Only action[0] is read, so every (b, w, p) gets the probability of b.
        probs = np.broadcast_to(probs[:, :1, :1], probs.shape)
    support = probs > 0
    assert np.isfinite(log_prob).all()
    np.testing.assert_allclose(log_prob[support], np.log(probs[support]), rtol=1e-4, atol=1e-4)
    assert (log_prob[~support] < -1e30).all()


@SETTINGS
@given(cases(kinds=("joint", "autoregressive", "brick-conditioned")))
def test_probability_mass_is_exactly_on_the_joint_mask(
    case: tuple[str, np.ndarray, np.ndarray],
) -> None:
    kind, logits, mask = case
    n = mask.shape[0]
    log_prob = np.asarray(compiled(kind, n).log_prob_all(logits, mask, all_triples(n)))
    probs = np.exp(log_prob.astype(np.float64)).reshape(mask.shape)
    np.testing.assert_allclose(probs[mask].sum(), 1.0, rtol=1e-5)


@SETTINGS
@given(cases())
def test_entropy_matches_brute_force(case: tuple[str, np.ndarray, np.ndarray]) -> None:
    kind, logits, mask = case
    probs = ref_probs(kind, logits, mask)
    p = probs[probs > 0]
    expected = -np.sum(p * np.log(p))
    entropy = float(compiled(kind, mask.shape[0]).entropy(logits, mask))
    np.testing.assert_allclose(entropy, expected, rtol=1e-4, atol=1e-5)


def test_autoregressive_entropy_with_uneven_rows() -> None:
    # Rows of very different sizes make any shortcut (e.g. averaging conditional
    # entropies uniformly instead of weighting them by pi) visibly wrong.
    n = 3
    mask = np.zeros((n, n, P), bool)
    mask[0, 1, :] = True
    mask[2, 0, 3] = True
    mask[2, 2, :2] = True
    logits = np.linspace(-2.0, 2.0, make_head("autoregressive", n).num_logits, dtype=np.float32)
    probs = ref_probs("autoregressive", logits, mask)
    p = probs[probs > 0]
    entropy = float(compiled("autoregressive", n).entropy(logits, mask))
    np.testing.assert_allclose(entropy, -np.sum(p * np.log(p)), rtol=1e-5)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("triple", [(0, 0, 0), (2, 1, 6), (3, 3, 4)])
def test_single_allowed_action_is_certain(kind: str, triple: tuple[int, int, int]) -> None:
    n = 4
    mask = single_mask(n, triple)
    fns = compiled(kind, n)
    logits = np.random.default_rng(3).normal(0.0, 5.0, fns.head.num_logits).astype(np.float32)
    expected = triple if kind != "brick" else (triple[0], 0, 0)
    assert float(fns.entropy(logits, mask)) == 0.0
    np.testing.assert_array_equal(fns.mode(logits, mask), expected)
    keys = jax.random.split(jax.random.key(0), 32)[None]
    actions = np.asarray(fns.sample(keys, logits[None], mask[None]))[0]
    np.testing.assert_array_equal(actions, np.broadcast_to(expected, actions.shape))
    log_prob = fns.log_prob_all(logits, mask, np.array([expected], np.int32))
    np.testing.assert_allclose(log_prob, [0.0], atol=1e-6)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("scale", [1.0, 1e3])
@pytest.mark.parametrize("density", [0.0, 0.1, 0.5])
def test_gradients_are_finite_and_vanish_on_masked_logits(
    kind: str, scale: float, density: float
) -> None:
    n = 4
    rng = np.random.default_rng(int(scale) + int(100 * density))
    mask = random_mask(rng, n, density)
    fns = compiled(kind, n)
    logits = (scale * rng.normal(size=fns.head.num_logits)).astype(np.float32)
    action = fns.sample(jax.random.split(jax.random.key(2), 1)[None], logits[None], mask[None])
    masked_out = ~logit_support(kind, mask)
    for grad in (
        fns.grad_log_prob(logits, mask, action[0, 0]),
        fns.grad_entropy(logits, mask),
    ):
        grad = np.asarray(grad)
        assert grad.shape == logits.shape
        assert np.isfinite(grad).all()
        assert (grad[masked_out] == 0.0).all()
    assert np.isfinite(float(fns.entropy(logits, mask)))


def test_entropy_gradient_is_nonzero_on_allowed_logits() -> None:
    # A gradient that is finite because it is identically zero would pass the
    # test above; make sure the entropy actually trains the allowed logits.
    n = 3
    mask = random_mask(np.random.default_rng(5), n, 0.5)
    for kind in KINDS:
        fns = compiled(kind, n)
        logits = np.random.default_rng(6).normal(size=fns.head.num_logits).astype(np.float32)
        grad = np.asarray(fns.grad_entropy(logits, mask))
        assert np.abs(grad).max() > 1e-3


@SETTINGS
@given(cases(kinds=("autoregressive", "brick-conditioned")), st.integers(0, 2**31 - 1))
def test_autoregressive_samples_respect_joint_mask(
    case: tuple[str, np.ndarray, np.ndarray], seed: int
) -> None:
    kind, logits, mask = case
    fns = compiled(kind, mask.shape[0])
    keys = jax.random.split(jax.random.key(seed), 256)[None]
    b, w, p = np.asarray(fns.sample(keys, logits[None], mask[None]))[0].T
    assert mask[b, w, p].all()
    b, w, p = np.asarray(fns.mode(logits, mask))
    assert mask[b, w, p]


@SETTINGS
@given(cases())
def test_mode_is_allowed_with_maximal_logit(case: tuple[str, np.ndarray, np.ndarray]) -> None:
    kind, logits, mask = case
    n = mask.shape[0]
    b, w, p = np.asarray(compiled(kind, n).mode(logits, mask))
    m_b, m_w, m_p = np_marginals(mask)
    if kind == "factorized":
        l_b, l_w, l_p = logits[:n], logits[n : 2 * n], logits[2 * n :]
        assert m_b[b] and m_w[w] and m_p[p]
        assert l_b[b] == l_b[m_b].max()
        assert l_w[w] == l_w[m_w].max()
        assert l_p[p] == l_p[m_p].max()
    elif kind == "joint":
        assert mask[b, w, p]
        assert logits.reshape(mask.shape)[b, w, p] == logits[mask.ravel()].max()
    elif kind == "autoregressive":
        assert mask[b, w, p]
        l_b = logits[:n]
        l_w = logits[n : n + n * n].reshape(n, n)[b]
        l_p = logits[n + n * n :].reshape(n, n, P)[b, w]
        assert l_b[b] == l_b[m_b].max()
        assert l_w[w] == l_w[np.asarray(mask[b].any(axis=1))].max()
        assert l_p[p] == l_p[mask[b, w]].max()
    elif kind == "brick-conditioned":
        assert mask[b, w, p]
        l_b = logits[:n]
        l_w = logits[n : n + n * n].reshape(n, n)[b]
        l_p = logits[n + n * n :].reshape(n, P)[b]
        assert l_b[b] == l_b[m_b].max()
        assert l_w[w] == l_w[np.asarray(mask[b].any(axis=1))].max()
        assert l_p[p] == l_p[mask[b, w]].max()
    else:
        assert m_b[b] and w == 0 and p == 0
        assert logits[b] == logits[m_b].max()


def test_brick_log_prob_reads_only_the_brick() -> None:
    n = 4
    mask = random_mask(np.random.default_rng(8), n, 0.4)
    fns = compiled("brick", n)
    logits = np.random.default_rng(9).normal(size=n).astype(np.float32)
    b = int(np.flatnonzero(np_marginals(mask)[0])[0])
    actions = np.array([[b, 0, 0], [b, 3, 5], [b, 1, 2]], np.int32)
    log_prob = np.asarray(fns.log_prob_all(logits, mask, actions))
    assert log_prob[0] == log_prob[1] == log_prob[2]


@pytest.mark.parametrize("kind", KINDS)
def test_vmapped_calls_match_single_calls(kind: str) -> None:
    n, batch = 3, 5
    rng = np.random.default_rng(10)
    head = make_head(kind, n)
    masks = np.stack([random_mask(rng, n, 0.2) for _ in range(batch)])
    logits = rng.normal(size=(batch, head.num_logits)).astype(np.float32)
    actions = jax.vmap(head.mode)(logits, masks)
    log_probs = jax.jit(jax.vmap(head.log_prob))(logits, masks, actions)
    entropies = jax.jit(jax.vmap(head.entropy))(logits, masks)
    # The single calls jitted too (one compilation each, not one per operation and shape).
    mode, log_prob, entropy = jax.jit(head.mode), jax.jit(head.log_prob), jax.jit(head.entropy)
    for i in range(batch):
        np.testing.assert_array_equal(actions[i], mode(logits[i], masks[i]))
        np.testing.assert_allclose(log_probs[i], log_prob(logits[i], masks[i], actions[i]),
                                   rtol=1e-6)  # fmt: skip
        np.testing.assert_allclose(entropies[i], entropy(logits[i], masks[i]), rtol=1e-6)
