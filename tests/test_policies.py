"""Baselines and Q policies: one signature, shapes, and masking (no tried action repeats)."""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fapl_jax import policies
from fapl_jax.spec import EpisodeSpec
from tasks.classification import task
from tests.conftest import one_sample, run_batch, table_samples

A, T, N = 6, 5, 2000
SPEC = EpisodeSpec(num_actions=A, max_trials=T, memory="normalized")
FMP1 = task.fmp1(A)
FMP2 = task.fmp2(A)
GREEDY1 = policies.greedy_policy(FMP1)
GREEDY2 = policies.greedy_policy(FMP2)
EPS2 = policies.epsilon_greedy_policy(FMP2)
RE, LPRE, SP = (policies.random_exploration(), policies.learned_then_random(),
                policies.sorting_policy())
ELIM = policies.eliminating_policy()


@pytest.fixture(scope="module")
def no_pass_samples():
    """N samples with no passing action: every episode uses all T trials."""
    return table_samples(jax.random.PRNGKey(0), N, A, 0, 2.0)


@pytest.fixture(scope="module")
def fmp2_params(no_pass_samples):
    return FMP2.init(jax.random.PRNGKey(1), one_sample(no_pass_samples)["obs"])


def _cases(fmp2_params):
    return {
        "RE": (RE, None), "LPRE": (LPRE, None), "SP": (SP, None), "eliminating": (ELIM, None),
        "FMP-1 greedy": (GREEDY1, {}), "FMP-2 greedy": (GREEDY2, fmp2_params),
        "eps-greedy 1.0": (EPS2, (fmp2_params, 1.0)),
        "eps-greedy 0.5": (EPS2, (fmp2_params, 0.5)),
    }


NAMES = ["RE", "LPRE", "SP", "eliminating", "FMP-1 greedy", "FMP-2 greedy", "eps-greedy 1.0",
         "eps-greedy 0.5"]


@pytest.mark.parametrize("name", NAMES)
def test_no_policy_repeats_a_tried_action(name, no_pass_samples, fmp2_params):
    policy, params = _cases(fmp2_params)[name]
    final, rec = run_batch(SPEC, policy, params, no_pass_samples, jax.random.PRNGKey(2))
    chex.assert_shape(rec.action, (N, T))
    chex.assert_type(rec.action, jnp.int32)
    actions = np.asarray(rec.action)
    assert actions.min() >= 0 and actions.max() < A
    assert np.asarray(rec.live).all() and not np.asarray(final.passed).any()
    np.testing.assert_array_equal(final.t, np.full(N, T))
    # All T actions of every episode are distinct (A = 6 > T = 5, nothing passes).
    srt = np.sort(actions, axis=1)
    assert (np.diff(srt, axis=1) > 0).all(), f"{name} repeated a tried action"
    np.testing.assert_array_equal(np.asarray(final.tried).sum(1), np.full(N, T))
    chex.assert_tree_all_finite(final.memory)


def test_random_policies_explore_every_action(no_pass_samples, fmp2_params):
    """RE and eps-greedy(1) are not degenerate: every action shows up at every trial."""
    for name in ("RE", "eps-greedy 1.0"):
        policy, params = _cases(fmp2_params)[name]
        _, rec = run_batch(SPEC, policy, params, no_pass_samples, jax.random.PRNGKey(3))
        counts = np.stack([np.bincount(np.asarray(rec.action)[:, t], minlength=A)
                           for t in range(T)])
        # uniform: N / A = 333 per cell; 4 std errors ~ 70
        assert np.abs(counts - N / A).max() < 80, (name, counts)


def test_sp_and_lpre_follow_pi0(no_pass_samples):
    prior = np.asarray(no_pass_samples["obs"]["prior"])
    order = np.argsort(-prior, axis=1)[:, :T]
    _, rec = run_batch(SPEC, SP, None, no_pass_samples, jax.random.PRNGKey(4))
    np.testing.assert_array_equal(rec.action, order)
    _, rec = run_batch(SPEC, ELIM, None, no_pass_samples, jax.random.PRNGKey(4))
    np.testing.assert_array_equal(rec.action, order)
    _, rec = run_batch(SPEC, LPRE, None, no_pass_samples, jax.random.PRNGKey(4))
    np.testing.assert_array_equal(np.asarray(rec.action)[:, 0], order[:, 0])
    # after the first trial LPRE is random, not SP
    assert (np.asarray(rec.action)[:, 1] != order[:, 1]).mean() > 0.5


def test_eps_greedy_zero_is_greedy(no_pass_samples, fmp2_params):
    _, greedy = run_batch(SPEC, GREEDY2, fmp2_params, no_pass_samples, jax.random.PRNGKey(5))
    _, eps0 = run_batch(SPEC, EPS2, (fmp2_params, 0.0), no_pass_samples, jax.random.PRNGKey(6))
    np.testing.assert_array_equal(greedy.action, eps0.action)


def test_masked_argmax_and_random_untried():
    scores = jnp.array([5.0, 1.0, 4.0, 3.0])
    tried = jnp.array([True, False, False, False])
    a = policies.masked_argmax(scores, tried)
    chex.assert_shape(a, ())
    chex.assert_type(a, jnp.int32)
    assert int(a) == 2
    draw = jax.jit(jax.vmap(policies.random_untried, in_axes=(0, None)))
    draws = draw(jax.random.split(jax.random.PRNGKey(0), 3000), tried)
    chex.assert_type(draws, jnp.int32)
    counts = np.bincount(np.asarray(draws), minlength=4)
    assert counts[0] == 0
    assert np.abs(counts[1:] - 1000).max() < 110  # ~4 std errors of 1000 (std ~26)
    only = jnp.array([True, True, False, True])
    assert (np.asarray(draw(jax.random.split(jax.random.PRNGKey(1), 3000), only)) == 2).all()


def test_masked_argmax_tiebreak():
    q = jnp.array([0.0, 0.0, 0.0, 0.0, 1e-30])
    prior = jnp.array([9.0, 1.0, 3.0, 2.0, -50.0])
    tried = jnp.array([True, False, False, False, False])
    tb = jax.jit(policies.masked_argmax_tiebreak)
    chex.assert_type(tb(q, prior, tried), jnp.int32)
    assert int(tb(q, prior, tried)) == 4  # a strict maximum of q wins whatever pi0 says
    q = q.at[4].set(0.0)
    assert int(tb(q, prior, tried)) == 2  # exact tie among untried: pi0's best untried
    assert int(tb(q, prior, tried.at[2].set(True))) == 3
    # tried actions never win, even with the highest q and prior
    assert int(tb(jnp.array([5.0, 0.0, 0.0, 0.0, 0.0]), prior, tried)) == 2


def test_eliminating_policy_skips_actions_the_memory_ruled_out():
    obs = {"prior": jnp.array([4.0, 3.0, 2.0, 1.0]), "features": jnp.zeros(4)}
    memory = jnp.array([1.0, 0.0, 1.0, 1.0])  # action 1 ruled out by a neighbour's failure
    tried = jnp.array([True, False, False, False])
    a, carry = ELIM.select(None, obs, memory, tried, (), jax.random.PRNGKey(0))
    assert int(a) == 2 and carry == ()
    a, _ = SP.select(None, obs, memory, tried, (), jax.random.PRNGKey(0))
    assert int(a) == 1
    # nothing left in the memory: falls back to SP over untried actions
    a, _ = ELIM.select(None, obs, jnp.zeros(4), tried, (), jax.random.PRNGKey(0))
    assert int(a) == 1


def test_policy_signature_shapes(fmp2_params, no_pass_samples):
    obs = one_sample(no_pass_samples)["obs"]
    memory, tried = jnp.full((A,), 1.0 / A), jnp.zeros((A,), bool)
    for name, (policy, params) in _cases(fmp2_params).items():
        carry = policy.init_carry()
        action, new_carry = policy.select(params, obs, memory, tried, carry,
                                          jax.random.PRNGKey(0))
        chex.assert_shape(action, ())
        chex.assert_type(action, jnp.int32)
        chex.assert_trees_all_equal_shapes_and_dtypes(new_carry, carry)
    q, carry = FMP2.apply(fmp2_params, obs, memory, jnp.array(True), FMP2.init_carry())
    chex.assert_shape([q, carry], (A,))
    chex.assert_type(q, jnp.float32)
    chex.assert_tree_all_finite((q, carry))


def test_stochastic_flags_and_deterministic_policies_ignore_the_key(no_pass_samples,
                                                                    fmp2_params):
    assert RE.stochastic and LPRE.stochastic and EPS2.stochastic
    assert not (SP.stochastic or ELIM.stochastic or GREEDY1.stochastic or GREEDY2.stochastic)
    for policy, params in ((SP, None), (GREEDY2, fmp2_params)):
        _, r1 = run_batch(SPEC, policy, params, no_pass_samples, jax.random.PRNGKey(10))
        _, r2 = run_batch(SPEC, policy, params, no_pass_samples, jax.random.PRNGKey(11))
        np.testing.assert_array_equal(r1.action, r2.action)


def test_nan_scores_never_pick_a_tried_action():
    """With a NaN anywhere in Q or pi0, the argmax still takes an untried action."""
    nan = jnp.nan
    tb = jax.jit(policies.masked_argmax_tiebreak)
    tried = jnp.array([True, False, False, False])
    assert int(tb(jnp.array([nan, 1.0, 3.0, 2.0]), jnp.zeros(4), tried)) == 2
    assert int(tb(jnp.array([1.0, nan, 0.0, 0.5]), jnp.zeros(4), tried)) == 3
    for q in (jnp.full(4, nan), jnp.array([9.0, nan, nan, nan])):
        a = int(tb(q, jnp.array([5.0, 1.0, nan, 2.0]), tried))
        assert a == 3, a  # Q says nothing: pi0's best untried, NaN ranked last
        assert int(tb(q, jnp.full(4, nan), tried)) == 1  # nothing at all: first untried
    am = jax.jit(policies.masked_argmax)
    assert int(am(jnp.array([nan, nan, 1.0, nan]), tried)) == 2
    assert int(am(jnp.full(4, nan), tried)) == 1
    assert int(am(jnp.array([5.0, -jnp.inf, -jnp.inf, -jnp.inf]), tried)) == 1
    assert int(am(jnp.full(4, nan), jnp.ones(4, bool))) in range(4)


def test_a_nan_q_network_does_not_repeat_actions(no_pass_samples):
    """A Q-network that returns NaN everywhere (a diverged head) still tries T distinct
    actions: pi0's order, as SP."""
    nan_qf = policies.QFunction(apply=lambda p, obs, m, first, c: (jnp.full((A,), jnp.nan), c),
                                init_carry=lambda: (), init=lambda k, obs: {})
    _, rec = run_batch(SPEC, policies.greedy_policy(nan_qf), {}, no_pass_samples,
                       jax.random.PRNGKey(0))
    _, rec_sp = run_batch(SPEC, SP, None, no_pass_samples, jax.random.PRNGKey(0))
    np.testing.assert_array_equal(rec.action, rec_sp.action)


def test_lpre_after_the_first_trial_is_uniform(no_pass_samples):
    """LPRE's second action is uniform over the A - 1 actions pi0 did not rank first."""
    _, rec = run_batch(SPEC, LPRE, None, no_pass_samples, jax.random.PRNGKey(12))
    actions = np.asarray(rec.action)
    second_rel = (actions[:, 1] - actions[:, 0]) % A  # 1..A-1, uniform
    counts = np.bincount(second_rel, minlength=A)
    assert counts[0] == 0
    assert np.abs(counts[1:] - N / (A - 1)).max() < 4 * np.sqrt(N / (A - 1)), counts


def test_nth_not_in_matches_brute_force():
    rng = np.random.default_rng(0)
    fn = jax.jit(lambda c, r: policies._nth_not_in(list(c), r))
    for size in range(1, 7):
        for _ in range(20):
            chosen = rng.choice(12, size, replace=False).astype(np.int32)
            free = np.setdiff1d(np.arange(12), chosen)
            for rank in range(len(free)):
                assert int(fn(jnp.asarray(chosen), jnp.int32(rank))) == free[rank]
    tried = jnp.zeros(12, bool).at[jnp.array([0, 3, 4])].set(True)
    assert [int(policies.nth_untried(tried, jnp.int32(r))) for r in range(3)] == [1, 2, 5]


def _np_rounds(x: np.ndarray, num: int) -> np.ndarray:
    """Reference: NaN/-inf -> lowest finite, then num rounds of argmax-then-remove, per row."""
    x = np.where(np.isnan(x) | (x == -np.inf), np.finfo(x.dtype).min, x)
    out = []
    for _ in range(num):
        a = x.argmax(1)
        out.append(a)
        x[np.arange(len(x)), a] = -np.inf
    return np.stack(out, 1)


@pytest.mark.parametrize("n", [3, 65, 1000, 16384])
@pytest.mark.parametrize("num", [1, 5, 9])
def test_top_indices_is_exactly_argmax_rounds(n, num):
    """SP's plan = num argmax-then-remove rounds: ties in index order, NaN / -inf lowest,
    all-NaN rows."""
    if num > n:
        pytest.skip("num <= n")
    rows = max(8, 2 ** 16 // n)
    x = np.round(np.random.default_rng(n * 10 + num).normal(size=(rows, n)), 1).astype(np.float32)
    x[0] = np.nan                                   # all NaN: indices 0.. in order
    x[1] = 7.0                                      # all tied
    x[2, ::5] = np.nan
    x[3, -3:] = 9.0                                 # the winners last
    x[4, :] = -np.inf
    x[4, n // 2] = 0.0
    x[5] = -0.0
    x[6] = np.repeat(np.arange(-(-n // 16)), 16)[:n] * 0.5   # runs of 16 equal values
    got = jax.jit(jax.vmap(lambda r: policies.top_indices(r, num)))(x)
    chex.assert_type(got, jnp.int32)
    np.testing.assert_array_equal(np.asarray(got), _np_rounds(x, num))


def test_trial_ranks_do_not_depend_on_how_many_are_drawn():
    """RE/LPRE's select draws A ranks and reads rank t, the plan draws T: the same numbers
    (jax's counter-based threefry); rank t lies in [0, A - t)."""
    keys = jax.random.split(jax.random.PRNGKey(5), 64)
    for a, t in ((25, 5), (1000, 9)):
        full = jax.vmap(lambda k: policies.trial_ranks(k, a, a))(keys)
        head = jax.vmap(lambda k: policies.trial_ranks(k, t, a))(keys)
        chex.assert_type(head, jnp.int32)
        np.testing.assert_array_equal(np.asarray(full)[:, :t], np.asarray(head))
        assert (np.asarray(full) >= 0).all() and (np.asarray(full) < a - np.arange(a)).all()


def test_first_from_prior_starts_with_pi0_and_retries_with_the_head(no_pass_samples, fmp2_params):
    """first_from_prior: a_0 = argmax prior on every sample; after it the head's choices, and
    the head's carry evolves as without the wrapper (same actions as the plain head from t = 1
    where the plain head also opened with pi0's pick)."""
    wrapped = policies.greedy_policy(policies.first_from_prior(FMP2))
    _, rec = run_batch(SPEC, wrapped, fmp2_params, no_pass_samples, jax.random.PRNGKey(3))
    _, plain = run_batch(SPEC, GREEDY2, fmp2_params, no_pass_samples, jax.random.PRNGKey(3))
    prior = np.asarray(no_pass_samples["obs"]["prior"])
    a = np.asarray(rec.action)
    np.testing.assert_array_equal(a[:, 0], prior.argmax(1))
    same_start = np.asarray(plain.action)[:, 0] == a[:, 0]
    assert 0 < same_start.sum() < N  # the plain head opens differently on some samples
    np.testing.assert_array_equal(a[same_start], np.asarray(plain.action)[same_start])
    q, _ = policies.first_from_prior(FMP2).apply(
        fmp2_params, one_sample(no_pass_samples)["obs"], jnp.ones(A), jnp.array(False),
        FMP2.init_carry())
    q_plain, _ = FMP2.apply(fmp2_params, one_sample(no_pass_samples)["obs"], jnp.ones(A),
                            jnp.array(False), FMP2.init_carry())
    np.testing.assert_array_equal(q, q_plain)
