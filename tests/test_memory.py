"""Memory representations m_t (DESIGN §3): binary and normalized init / record_failure."""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fapl_jax.memory import init_memory, record_failure


def test_binary_init_is_ones():
    m = init_memory("binary", jnp.array([3.0, -1.0, 0.5, 2.0]))
    chex.assert_shape(m, (4,))
    chex.assert_type(m, jnp.float32)
    np.testing.assert_array_equal(m, np.ones(4))


def test_binary_record_failure_zeroes_footprint_only():
    m = jnp.array([1.0, 1.0, 0.0, 1.0, 1.0])
    fp = jnp.array([False, True, False, False, True])
    out = record_failure("binary", m, fp)
    chex.assert_shape(out, (5,))
    chex.assert_type(out, jnp.float32)
    np.testing.assert_array_equal(out, [1.0, 0.0, 0.0, 1.0, 0.0])


def test_normalized_init_is_softmax_of_prior():
    prior = jnp.log(jnp.array([1.0, 2.0, 3.0, 4.0]))
    m = init_memory("normalized", prior)
    chex.assert_shape(m, (4,))
    chex.assert_type(m, jnp.float32)
    np.testing.assert_allclose(m, [0.1, 0.2, 0.3, 0.4], rtol=1e-6)
    np.testing.assert_allclose(m.sum(), 1.0, rtol=1e-6)


def test_normalized_init_casts_low_precision_prior():
    m = init_memory("normalized", jnp.zeros((3,), jnp.bfloat16))
    chex.assert_type(m, jnp.float32)
    np.testing.assert_allclose(m, np.full(3, 1 / 3), rtol=1e-6)


def test_normalized_record_failure_renormalizes_known_values():
    m = jnp.array([0.1, 0.2, 0.3, 0.4])
    out = record_failure("normalized", m, jnp.array([False, False, False, True]))
    np.testing.assert_allclose(out, [1 / 6, 2 / 6, 3 / 6, 0.0], rtol=1e-6)
    out2 = record_failure("normalized", out, jnp.array([False, False, True, False]))
    np.testing.assert_allclose(out2, [1 / 3, 2 / 3, 0.0, 0.0], rtol=1e-6)
    chex.assert_trees_all_close(out.sum(), 1.0, rtol=1e-6)
    chex.assert_trees_all_close(out2.sum(), 1.0, rtol=1e-6)


def test_normalized_sums_to_one_along_random_eliminations():
    key = jax.random.PRNGKey(0)
    prior = 3.0 * jax.random.normal(key, (12,))
    m = init_memory("normalized", prior)
    order = np.asarray(jax.random.permutation(jax.random.PRNGKey(1), 12))
    for a in order[:-1]:
        m = record_failure("normalized", m, jnp.arange(12) == a)
        chex.assert_tree_all_finite(m)
        np.testing.assert_allclose(m.sum(), 1.0, rtol=1e-5)
        assert m[a] == 0.0
    # One action left: it holds all the mass.
    np.testing.assert_allclose(m[order[-1]], 1.0, rtol=1e-5)


@pytest.mark.parametrize("kind", ["binary", "normalized"])
def test_all_eliminated_stays_finite_zeros(kind):
    m = init_memory(kind, jnp.array([0.0, 1.0, 2.0]))
    out = jax.jit(record_failure, static_argnums=0)(kind, m, jnp.ones((3,), bool))
    chex.assert_tree_all_finite(out)
    np.testing.assert_array_equal(out, np.zeros(3))


def test_normalized_neighbourhood_footprint():
    m = jnp.full((6,), 1 / 6)
    out = record_failure("normalized", m, jnp.array([True, True, True, False, False, False]))
    np.testing.assert_allclose(out, [0, 0, 0, 1 / 3, 1 / 3, 1 / 3], rtol=1e-6)


def test_record_failure_vmaps_over_samples():
    m = jax.vmap(lambda p: init_memory("normalized", p))(jnp.zeros((4, 5)))
    fp = jnp.eye(5, dtype=bool)[:4]
    out = jax.vmap(lambda mm, f: record_failure("normalized", mm, f))(m, fp)
    chex.assert_shape(out, (4, 5))
    np.testing.assert_allclose(out.sum(1), np.ones(4), rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(out)[np.arange(4), np.arange(4)], np.zeros(4))


def test_unknown_kind_raises():
    with pytest.raises(ValueError, match="unknown memory kind"):
        init_memory("ternary", jnp.zeros(3))


def test_normalized_without_a_failure_is_left_exactly_unchanged():
    """An all-False footprint (a passed or not-live trial) must not renormalize."""
    m = jnp.array([0.5, 0.25, 0.0, 0.125])  # sums to 0.875: renormalizing would change it
    out = record_failure("normalized", m, jnp.zeros((4,), bool))
    np.testing.assert_array_equal(out, m)
    m0 = init_memory("normalized", jax.random.normal(jax.random.PRNGKey(3), (9,)))
    np.testing.assert_array_equal(record_failure("normalized", m0, jnp.zeros((9,), bool)), m0)
