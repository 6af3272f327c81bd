"""Functional episodes: reset/step/rollout/replay_memory (DESIGN §3)."""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fapl_jax import policies
from fapl_jax.episode import (EpisodeState, Policy, StepRecord, batch_rollout, replay_memory,
                              reset, rollout, step)
from fapl_jax.spec import EpisodeSpec
from tests.conftest import table_samples

A = 6


def _sample(passing=(4,), prior=None):
    passed = jnp.zeros((A,), bool).at[jnp.array(passing, jnp.int32)].set(True) \
        if passing else jnp.zeros((A,), bool)
    prior = jnp.arange(A, dtype=jnp.float32)[::-1] if prior is None else prior
    return {"obs": {"prior": prior, "features": jax.nn.softmax(prior)},
            "assess": {"passed": passed, "cost": jnp.where(passed, 2.0, jnp.inf)}}


def _assert_state_types(state: EpisodeState, a: int):
    chex.assert_shape(state.memory, (a,))
    chex.assert_type(state.memory, jnp.float32)
    chex.assert_shape(state.tried, (a,))
    chex.assert_type(state.tried, bool)
    chex.assert_shape([state.t, state.done, state.passed, state.cost], ())
    chex.assert_type([state.t, state.done, state.passed, state.cost],
                     [jnp.int32, bool, bool, jnp.float32])


@pytest.mark.parametrize("memory", ["binary", "normalized"])
def test_reset_shapes_and_values(memory):
    spec = EpisodeSpec(num_actions=A, memory=memory)
    s = _sample()
    state = reset(spec, s["obs"], ())
    _assert_state_types(state, A)
    assert int(state.t) == 0 and not state.done and not state.passed
    assert np.isinf(state.cost)
    assert not state.tried.any()
    expected = np.ones(A) if memory == "binary" else jax.nn.softmax(s["obs"]["prior"])
    np.testing.assert_allclose(state.memory, expected, rtol=1e-6)


def test_step_fail_then_pass_and_records():
    spec = EpisodeSpec(num_actions=A, memory="binary")
    s = _sample(passing=(4,))
    state = reset(spec, s["obs"], ())
    state, rec = jax.jit(step, static_argnums=0)(spec, s["assess"], state, jnp.int32(1), ())
    _assert_state_types(state, A)
    chex.assert_shape(list(rec), ())
    chex.assert_type(list(rec), [jnp.int32, bool, bool, jnp.float32, jnp.float32])
    assert bool(rec.live) and not bool(rec.passed) and float(rec.reward) == 0.0
    assert np.isinf(rec.cost)
    assert int(state.t) == 1 and not state.done and not state.passed
    np.testing.assert_array_equal(state.tried, np.arange(A) == 1)
    np.testing.assert_array_equal(state.memory, np.where(np.arange(A) == 1, 0.0, 1.0))

    state, rec = step(spec, s["assess"], state, jnp.int32(4), ())
    assert bool(rec.live) and bool(rec.passed) and float(rec.reward) == 1.0
    assert float(rec.cost) == 2.0
    assert int(state.t) == 2 and bool(state.done) and bool(state.passed)
    assert float(state.cost) == 2.0
    # A passing trial is not a failure: memory unchanged, but the action counts as tried.
    np.testing.assert_array_equal(state.memory, np.where(np.arange(A) == 1, 0.0, 1.0))
    np.testing.assert_array_equal(state.tried, np.isin(np.arange(A), [1, 4]))


def test_step_after_done_changes_nothing():
    spec = EpisodeSpec(num_actions=A, memory="normalized")
    s = _sample(passing=(0,))
    carry0 = jnp.zeros((3,))
    state = reset(spec, s["obs"], carry0)
    state, _ = step(spec, s["assess"], state, jnp.int32(0), carry0 + 1.0)
    assert bool(state.done)
    for action in (2, 0, 5):  # a failing action, the passing one again, another
        new, rec = step(spec, s["assess"], state, jnp.int32(action), carry0 + 7.0)
        chex.assert_trees_all_equal(new, state)
        assert not bool(rec.live) and not bool(rec.passed) and float(rec.reward) == 0.0


def test_trial_limit_ends_episode_and_trials_are_one_based():
    spec = EpisodeSpec(num_actions=A, max_trials=3, memory="binary")
    s = _sample(passing=(5,))
    state = reset(spec, s["obs"], ())
    for i, a in enumerate((0, 1, 2)):
        assert not bool(state.done)
        state, rec = step(spec, s["assess"], state, jnp.int32(a), ())
        assert int(state.t) == i + 1 and bool(rec.live)
    assert bool(state.done) and not bool(state.passed) and np.isinf(state.cost)
    state2, rec = step(spec, s["assess"], state, jnp.int32(5), ())
    assert not bool(rec.live) and not bool(state2.passed) and int(state2.t) == 3


def test_first_trial_pass_counts_one_trial():
    spec = EpisodeSpec(num_actions=A, memory="binary")
    s = _sample(passing=(0,))  # prior is decreasing: SP picks 0 first
    final, rec = rollout(spec, policies.sorting_policy(), None, s, jax.random.PRNGKey(0))
    assert int(final.t) == 1 and bool(final.passed)
    np.testing.assert_array_equal(rec.live, [True, False, False, False, False])
    np.testing.assert_array_equal(rec.reward, [1.0, 0, 0, 0, 0])


def test_rollout_records_have_shape_T_and_follow_sp():
    spec = EpisodeSpec(num_actions=A, max_trials=5, memory="binary")
    s = _sample(passing=(3,))  # SP tries 0, 1, 2, then passes at 3 (4th trial)
    final, rec = jax.jit(lambda k: rollout(spec, policies.sorting_policy(), None, s, k))(
        jax.random.PRNGKey(0))
    assert isinstance(rec, StepRecord)
    chex.assert_shape(list(rec), (5,))
    chex.assert_type(list(rec), [jnp.int32, bool, bool, jnp.float32, jnp.float32])
    _assert_state_types(final, A)
    np.testing.assert_array_equal(rec.action[:4], [0, 1, 2, 3])
    np.testing.assert_array_equal(rec.live, [True, True, True, True, False])
    np.testing.assert_array_equal(rec.passed, [False, False, False, True, False])
    np.testing.assert_array_equal(rec.reward, [0, 0, 0, 1, 0])
    assert int(final.t) == 4 and bool(final.passed) and float(final.cost) == 2.0


def test_rollout_with_no_passing_action_uses_all_trials():
    spec = EpisodeSpec(num_actions=A, max_trials=5, memory="normalized")
    s = _sample(passing=())
    final, rec = rollout(spec, policies.random_exploration(), None, s, jax.random.PRNGKey(3))
    assert int(final.t) == 5 and bool(final.done) and not bool(final.passed)
    assert rec.live.all() and not rec.passed.any()
    assert int(final.tried.sum()) == 5
    chex.assert_tree_all_finite(final.memory)
    np.testing.assert_allclose(final.memory.sum(), 1.0, rtol=1e-5)


def test_batch_rollout_shapes_and_determinism():
    spec = EpisodeSpec(num_actions=A, memory="normalized")
    samples = table_samples(jax.random.PRNGKey(0), 32, A)
    fn = jax.jit(lambda k: batch_rollout(spec, policies.random_exploration(), None, samples, k))
    final, rec = fn(jax.random.PRNGKey(1))
    chex.assert_shape(list(rec), (32, 5))
    chex.assert_shape([final.memory, final.tried], (32, A))
    chex.assert_shape([final.t, final.passed, final.cost], (32,))
    chex.assert_trees_all_equal((final, rec), fn(jax.random.PRNGKey(1)))
    final2, rec2 = fn(jax.random.PRNGKey(2))
    assert not np.array_equal(rec.action, rec2.action)
    # trials used == number of live records, passed iff some record passed
    np.testing.assert_array_equal(final.t, rec.live.sum(1))
    np.testing.assert_array_equal(final.passed, rec.passed.any(1))


def _spy(inner: Policy, t_max: int, a: int) -> Policy:
    """Wrap a stateless policy; its carry logs the memory/tried each live trial saw."""

    def init_carry():
        return (jnp.zeros((), jnp.int32), jnp.zeros((t_max, a), jnp.float32),
                jnp.zeros((t_max, a), bool))

    def select(params, obs, memory, tried, carry, key):
        i, mems, trieds = carry
        action, _ = inner.select(params, obs, memory, tried, (), key)
        return action, (i + 1, mems.at[i].set(memory), trieds.at[i].set(tried))

    return Policy(select=select, init_carry=init_carry)


def _neighbour_footprint(a):
    return lambda action: (jnp.arange(a) == action) | (jnp.arange(a) == (action + 1) % a)


@pytest.mark.parametrize("memory,wide", [("binary", False), ("normalized", False),
                                         ("binary", True), ("normalized", True)])
def test_replay_memory_reproduces_what_the_rollout_saw(memory, wide):
    a, t_max = 8, 5
    spec = EpisodeSpec(num_actions=a, max_trials=t_max, memory=memory,
                       footprint=_neighbour_footprint(a) if wide else None)
    samples = table_samples(jax.random.PRNGKey(4), 64, a, num_passing=2)
    policy = _spy(policies.random_exploration(), t_max, a)

    @jax.jit
    def run(samples, key):
        final, rec = batch_rollout(spec, policy, None, samples, key)
        replayed = jax.vmap(lambda s, act, live: replay_memory(spec, s, act, live))(
            samples, rec.action, rec.live)
        return final, rec, replayed

    final, rec, (mems, trieds) = run(samples, jax.random.PRNGKey(5))
    n_live, seen_mem, seen_tried = final.carry
    chex.assert_shape([mems, trieds], (64, t_max + 1, a))
    chex.assert_type([mems, trieds], [jnp.float32, bool])
    np.testing.assert_array_equal(n_live, final.t)
    live = np.asarray(rec.live)
    # Every live trial saw exactly the replayed inputs ...
    np.testing.assert_allclose(np.asarray(mems)[:, :t_max][live], np.asarray(seen_mem)[live],
                               rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(np.asarray(trieds)[:, :t_max][live],
                                  np.asarray(seen_tried)[live])
    # ... and the replay ends at the rollout's final memory and tried mask.
    np.testing.assert_allclose(mems[:, -1], final.memory, rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(trieds[:, -1], final.tried)
    assert live.sum() > 64 and (~live).sum() > 0  # the case mixes short and long episodes


def test_spec_validation():
    with pytest.raises(ValueError, match="memory"):
        EpisodeSpec(num_actions=4, memory="dense")
    with pytest.raises(ValueError):
        EpisodeSpec(num_actions=1)
    with pytest.raises(ValueError):
        EpisodeSpec(num_actions=4, max_trials=0)
    spec = EpisodeSpec(num_actions=4)
    np.testing.assert_array_equal(spec.footprint(jnp.int32(2)), [False, False, True, False])
    hash(spec)  # static jit argument


def _stepwise_rollout(spec, policy, params, sample, key):
    """The reference: T calls of ``select`` and ``step`` in a scan (done masking per step)."""
    from fapl_jax.episode import _trial_keys

    obs = sample["obs"]

    def body(state, k):
        action, carry = policy.select(params, obs, state.memory, state.tried, state.carry, k)
        return step(spec, sample["assess"], state, action, carry)

    state = reset(spec, obs, policy.init_carry())
    return jax.lax.scan(body, state, _trial_keys(policy, key, spec.max_trials))


def _no_plan(policy):
    return policy._replace(plan=None)


@pytest.mark.parametrize("memory,wide", [("binary", False), ("normalized", True)])
def test_rollout_equals_stepwise_reference_for_every_policy(memory, wide):
    """Live actions, records and the final state are those of step-by-step done masking,
    with and without the policies' plans."""
    from tasks.classification import task

    a, n = 8, 256
    spec = EpisodeSpec(num_actions=a, max_trials=5, memory=memory,
                       footprint=_neighbour_footprint(a) if wide else None)
    samples = table_samples(jax.random.PRNGKey(9), n, a, num_passing=2)
    samples["obs"]["prior"] = jnp.round(samples["obs"]["prior"])  # ties in pi0
    qf = task.fmp2(a)
    qp = qf.init(jax.random.PRNGKey(1), jax.tree_util.tree_map(lambda x: x[0], samples["obs"]))
    cases = {"RE": (policies.random_exploration(), None),
             "LPRE": (policies.learned_then_random(), None),
             "SP": (policies.sorting_policy(), None),
             "SP-k": (policies.eliminating_policy(), None),
             "FMP-2": (policies.greedy_policy(qf), qp),
             "eps": (policies.epsilon_greedy_policy(qf), (qp, 0.5))}
    for name, (policy, params) in cases.items():
        keys = jax.random.split(jax.random.PRNGKey(3), n)
        ref = jax.jit(jax.vmap(lambda s, k: _stepwise_rollout(spec, policy, params, s, k)))
        fast = jax.jit(jax.vmap(lambda s, k: rollout(spec, policy, params, s, k)))
        generic = jax.jit(jax.vmap(lambda s, k: rollout(spec, _no_plan(policy), params, s, k)))
        f_ref, r_ref = ref(samples, keys)
        live = np.asarray(r_ref.live)
        for f, r in (fast(samples, keys), generic(samples, keys)):
            np.testing.assert_array_equal(np.asarray(r.action)[live],
                                          np.asarray(r_ref.action)[live], err_msg=name)
            for field in ("live", "passed", "reward"):
                np.testing.assert_array_equal(getattr(r, field), getattr(r_ref, field),
                                              err_msg=name)
            np.testing.assert_array_equal(np.asarray(r.cost)[live], np.asarray(r_ref.cost)[live])
            chex.assert_trees_all_close(f, f_ref, rtol=1e-6, atol=1e-7)
        assert live.sum() > n and (~live).sum() > 0, name


@pytest.mark.parametrize("name,a", [("RE", 7), ("LPRE", 7), ("SP", 7), ("SP", 130)])
def test_plan_equals_select_with_ties_and_nan(name, a):
    """A policy's plan takes exactly the actions its select takes while every trial fails
    (pi0 with ties, -0.0 and NaN)."""
    from fapl_jax.episode import _planned, _select_failing

    n = 512 if a < 100 else 64
    policy = {"RE": policies.random_exploration(), "LPRE": policies.learned_then_random(),
              "SP": policies.sorting_policy()}[name]
    spec = EpisodeSpec(num_actions=a, max_trials=a, memory="binary")
    prior = jnp.round(jax.random.normal(jax.random.PRNGKey(0), (n, a)))
    prior = prior.at[::3, 2].set(jnp.nan).at[::5].set(jnp.nan)  # NaN here and there / all NaN
    keys = jax.random.split(jax.random.PRNGKey(1), n)
    run = lambda fn: jax.jit(jax.vmap(lambda p, k: fn(spec, policy, None, {"prior": p}, k)[0]))
    planned, selected = run(_planned)(prior, keys), run(_select_failing)(prior, keys)
    np.testing.assert_array_equal(planned, selected)
    np.testing.assert_array_equal(np.sort(np.asarray(planned), 1), np.tile(np.arange(a), (n, 1)))
