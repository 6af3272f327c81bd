"""Sanity identities of DESIGN §3 that must hold exactly (in expectation for RE)."""

from __future__ import annotations

from math import comb

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fapl_jax import metrics, policies
from fapl_jax.spec import EpisodeSpec
from tasks.classification import task
from tests.conftest import run_batch, table_samples

RE, SP = policies.random_exploration(), policies.sorting_policy()


@pytest.mark.parametrize("a,p", [(12, 1), (12, 3), (8, 2)])
def test_re_pass_rate_matches_hypergeometric(a, p):
    t, n = 5, 20000
    spec = EpisodeSpec(num_actions=a, max_trials=t, memory="binary")
    samples = table_samples(jax.random.PRNGKey(a * 10 + p), n, a, p)
    final, rec = run_batch(spec, RE, None, samples, jax.random.PRNGKey(p))
    expected = 1.0 - comb(a - p, t) / comb(a, t)
    tsr = float(np.asarray(final.passed).mean())
    stderr = np.sqrt(expected * (1 - expected) / n)
    assert abs(tsr - expected) < 4 * stderr, (tsr, expected, stderr)
    np.testing.assert_allclose(metrics.re_pass_probability(np.full(3, p), a, t), expected)
    # RE never repeats a failed action, so a pass within T is certain once p > A - T.
    if p == 1:
        np.testing.assert_allclose(expected, t / a)


def test_re_pass_rate_with_mixed_passing_counts():
    """Per-sample p varies: the mean of the analytic probabilities is the expected tsr."""
    a, t, n = 10, 5, 20000
    spec = EpisodeSpec(num_actions=a, max_trials=t, memory="binary")
    key = jax.random.PRNGKey(7)
    p = np.asarray(jax.random.randint(key, (n,), 1, 4))  # 1..3 passing actions
    ranks = np.argsort(np.argsort(np.asarray(jax.random.uniform(key, (n, a))), axis=1), axis=1)
    passed = jnp.asarray(ranks < p[:, None])
    samples = {"obs": {"prior": jnp.zeros((n, a)), "features": jnp.full((n, a), 1 / a)},
               "assess": {"passed": passed, "cost": jnp.where(passed, 1.0, jnp.inf)}}
    final, _ = run_batch(spec, RE, None, samples, jax.random.PRNGKey(8))
    expected = metrics.re_pass_probability(p, a, t).mean()
    stderr = np.sqrt(expected * (1 - expected) / n)
    assert abs(float(np.asarray(final.passed).mean()) - expected) < 4 * stderr


def test_re_pass_probability_known_values():
    np.testing.assert_allclose(metrics.re_pass_probability(np.array([1]), 1000, 5), [0.005])
    np.testing.assert_allclose(metrics.re_pass_probability(np.array([1, 1]), 25, 5), [0.2, 0.2])
    out = metrics.re_pass_probability(np.array([0, 1, 2, 3, 4]), 4, 2)
    np.testing.assert_allclose(out, [0.0, 0.5, 5 / 6, 1.0, 1.0])
    # p > A - T: cannot miss
    np.testing.assert_allclose(metrics.re_pass_probability(np.array([6]), 10, 5), [1.0])
    chex.assert_shape(metrics.re_pass_probability(np.arange(1, 8), 10, 5), (7,))


@pytest.mark.parametrize("scale", [1.0, 4.0])
def test_sp_tsr_equals_top_t_accuracy_when_one_action_passes(scale):
    a, t, n = 20, 5, 4000
    spec = task.episode_spec(a)
    samples = table_samples(jax.random.PRNGKey(11), n, a, 1, scale)
    final, rec = run_batch(spec, SP, None, samples, jax.random.PRNGKey(0))
    prior = np.asarray(samples["obs"]["prior"])
    label = np.asarray(samples["assess"]["passed"]).argmax(1)
    rank = (prior > prior[np.arange(n), label][:, None]).sum(1)  # 0 = pi0's top-1
    top_t = rank < t
    assert 0.1 < top_t.mean() < 0.9  # a non-trivial case
    # exactly, per sample: passes iff the label is in pi0's top T, at trial rank + 1
    np.testing.assert_array_equal(final.passed, top_t)
    np.testing.assert_array_equal(np.asarray(final.t)[top_t], rank[top_t] + 1)
    assert float(np.asarray(final.passed).mean()) == float(top_t.mean())


@pytest.mark.parametrize("scale", [1.0, 4.0, 12.0])
def test_fmp1_makes_exactly_sps_decisions(scale):
    a, n = 20, 4000
    spec = task.episode_spec(a)
    samples = table_samples(jax.random.PRNGKey(12), n, a, 1, scale)
    greedy1 = policies.greedy_policy(task.fmp1(a))
    f_sp, r_sp = run_batch(spec, SP, None, samples, jax.random.PRNGKey(0))
    f_fm, r_fm = run_batch(spec, greedy1, {}, samples, jax.random.PRNGKey(1))
    np.testing.assert_array_equal(r_fm.live, r_sp.live)
    live = np.asarray(r_sp.live)
    np.testing.assert_array_equal(np.asarray(r_fm.action)[live], np.asarray(r_sp.action)[live])
    np.testing.assert_array_equal(f_fm.passed, f_sp.passed)
    np.testing.assert_array_equal(f_fm.t, f_sp.t)


@pytest.mark.parametrize("scale", [3.0, 60.0])
def test_fmp1_equals_sp_with_no_passing_action(scale):
    """All T decisions compared (nothing passes, so no episode ends early). At scale 60 most
    of softmax(pi0) underflows to 0 in float32: the tie-break by pi0 must keep FMP-1 == SP."""
    a, n = 20, 2000
    spec = task.episode_spec(a)
    samples = table_samples(jax.random.PRNGKey(13), n, a, 0, scale)
    greedy1 = policies.greedy_policy(task.fmp1(a))
    _, r_sp = run_batch(spec, SP, None, samples, jax.random.PRNGKey(0))
    _, r_fm = run_batch(spec, greedy1, {}, samples, jax.random.PRNGKey(0))
    assert np.asarray(r_sp.live).all()
    np.testing.assert_array_equal(r_fm.action, r_sp.action)


def test_fmp1_equals_sp_when_softmax_underflows():
    """FMP-1's Q = softmax(pi0) * m_t is exactly 0 in float32 for every untried action here
    (logits ~120 below the top-1): Q-policies must break such ties by pi0, as SP ranks.
    The label (5) has the 2nd-highest logit, so SP passes at trial 2."""
    logits = np.array([[0.0, -123.0, -122.0, -121.0, -120.0, -119.0]], np.float32)
    samples = task.make_samples(logits, np.array([5]))
    spec = task.episode_spec(6)
    f_sp, r_sp = run_batch(spec, SP, None, samples, jax.random.PRNGKey(0))
    f_fm, r_fm = run_batch(spec, policies.greedy_policy(task.fmp1(6)), {}, samples,
                           jax.random.PRNGKey(0))
    assert bool(f_sp.passed[0]) and int(f_sp.t[0]) == 2
    np.testing.assert_array_equal(r_fm.action[0, :2], r_sp.action[0, :2])
    assert bool(f_fm.passed[0])
