"""Smoke check (jumanji-style): the classification environment jits, steps and stays finite
for every policy, with stable state shapes/dtypes and no retracing between steps."""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fapl_jax import episode, policies
from tasks.classification import task
from tests.conftest import one_sample, run_batch

A, N = 10, 64
SPEC = task.episode_spec(A)
FMP1, FMP2 = task.fmp1(A), task.fmp2(A)
POLICIES = {
    "RE": policies.random_exploration(), "LPRE": policies.learned_then_random(),
    "SP": policies.sorting_policy(), "FMP-1": policies.greedy_policy(FMP1),
    "FMP-2": policies.greedy_policy(FMP2), "FMP-2 eps": policies.epsilon_greedy_policy(FMP2),
}


@pytest.fixture(scope="module")
def env():
    rng = np.random.default_rng(0)
    labels = rng.integers(0, A, N)
    samples = task.make_samples(rng.normal(size=(N, A)) + 3 * np.eye(A)[labels], labels)
    obs0 = one_sample(samples)["obs"]
    params = {"RE": None, "LPRE": None, "SP": None, "FMP-1": FMP1.init(jax.random.PRNGKey(0), obs0),
              "FMP-2": FMP2.init(jax.random.PRNGKey(0), obs0)}
    params["FMP-2 eps"] = (params["FMP-2"], 0.3)
    return samples, params


@pytest.mark.parametrize("name", sorted(POLICIES))
def test_env_jits_steps_and_stays_finite(name, env):
    samples, all_params = env
    policy, params = POLICIES[name], all_params[name]
    sample = one_sample(samples, 3)

    @jax.jit
    @chex.assert_max_traces(n=1)
    def act_and_step(state, key):
        action, carry = policy.select(params, sample["obs"], state.memory, state.tried,
                                      state.carry, key)
        return episode.step(SPEC, sample["assess"], state, action, carry)

    chex.clear_trace_counter()
    state = jax.jit(lambda o: episode.reset(SPEC, o, policy.init_carry()))(sample["obs"])
    keys = jax.random.split(jax.random.PRNGKey(1), SPEC.max_trials + 2)
    for key in keys:  # two steps past the trial limit: done masking keeps it a no-op
        new, rec = act_and_step(state, key)
        chex.assert_trees_all_equal_shapes_and_dtypes(new, state)
        chex.assert_tree_all_finite((new.memory, new.carry, rec.reward))
        assert 0 <= int(rec.action) < A and float(rec.reward) in (0.0, 1.0)
        assert np.asarray(new.memory).sum() == pytest.approx(1.0, abs=1e-5)
        state = new
    assert bool(state.done) and 1 <= int(state.t) <= SPEC.max_trials

    final, rec = run_batch(SPEC, policy, params, samples, jax.random.PRNGKey(2))
    chex.assert_shape(list(rec), (N, SPEC.max_trials))
    chex.assert_tree_all_finite((final.memory, final.carry, rec.reward))
    assert bool(np.asarray(final.done).all())
    np.testing.assert_array_equal(final.passed, np.asarray(rec.reward).sum(1) == 1.0)


def test_q_values_are_finite_along_an_episode(env):
    samples, all_params = env
    sample = one_sample(samples, 5)
    for qf, params in ((FMP1, all_params["FMP-1"]), (FMP2, all_params["FMP-2"])):
        apply = jax.jit(qf.apply)
        memory = jax.nn.softmax(sample["obs"]["prior"])
        carry, first = qf.init_carry(), jnp.array(True)
        for a in range(SPEC.max_trials):
            q, carry = apply(params, sample["obs"], memory, first, carry)
            chex.assert_shape(q, (A,))
            chex.assert_type(q, jnp.float32)
            chex.assert_tree_all_finite((q, carry))
            memory = jnp.where(jnp.arange(A) == a, 0.0, memory)
            memory = memory / memory.sum()
            first = jnp.array(False)
