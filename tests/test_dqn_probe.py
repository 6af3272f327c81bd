"""DQN probes (rejax-style): tiny table tasks with analytically known optimal Q-values.

Task: A = 3, reward 1 on a passed check, gamma = 0.2, binary memory. Sample 0 passes only a1:
  Q*(start)            = [gamma, 1, gamma] = [0.2, 1.0, 0.2]
  Q*(after failing a0) : Q(a1) = 1, Q(a2) = gamma * 1 = 0.2
  Q*(after failing a2) : Q(a0) = 0.2, Q(a1) = 1
  Q*(after a0 and a2)  : Q(a1) = 1
Sample 1 (different features) passes only a2: Q*(start) = [0.2, 0.2, 1.0].
"""

from __future__ import annotations

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fapl_jax import dqn, heads, policies
from fapl_jax.spec import EpisodeSpec
from tests.conftest import run_batch

A, GAMMA = 3, 0.2
SPEC = EpisodeSpec(num_actions=A, max_trials=5, memory="binary")


def probe_samples(passing: list[int]) -> dict:
    n = len(passing)
    features = jnp.eye(A, dtype=jnp.float32)[:n] if n > 1 else jnp.ones((1, A), jnp.float32)
    passed = jnp.eye(A, dtype=bool)[jnp.array(passing)]
    return {"obs": {"prior": jnp.zeros((n, A)), "features": features},
            "assess": {"passed": passed, "cost": jnp.where(passed, 1.0, jnp.inf)}}


class MLPQ(nn.Module):
    """Q(features, memory) for the probe: a small MLP over [features, memory]."""

    @nn.compact
    def __call__(self, features, memory, first, carry):
        del first
        x = jnp.concatenate([features, memory], axis=-1)
        x = nn.relu(nn.Dense(32)(x))
        x = nn.relu(nn.Dense(32)(x))
        return nn.Dense(A)(x), carry


CFG = dqn.DQNConfig(num_updates=1000, episodes_per_update=8, batch_episodes=32,
                    buffer_episodes=512, gamma=GAMMA, loss="huber", optimizer="adam",
                    learning_rate=3e-3, eps_start=1.0, eps_end=0.2, eps_decay_fraction=0.5,
                    target_update_every=50)

# (sample, failed actions) -> {action: Q*}
ANALYTIC = {
    (0, ()): {0: 0.2, 1: 1.0, 2: 0.2},
    (0, (0,)): {1: 1.0, 2: 0.2},
    (0, (2,)): {0: 0.2, 1: 1.0},
    (0, (0, 2)): {1: 1.0},
    (1, ()): {0: 0.2, 1: 0.2, 2: 1.0},
    (1, (0,)): {1: 0.2, 2: 1.0},
    (1, (1,)): {0: 0.2, 2: 1.0},
}


def _check_q_values(qf, params, samples, cases, tol):
    apply = jax.jit(qf.apply)
    errors = {}
    for (i, failed), expected in cases.items():
        obs = jax.tree_util.tree_map(lambda x: x[i], samples["obs"])
        memory = jnp.ones((A,)).at[jnp.array(failed, jnp.int32)].set(0.0) if failed \
            else jnp.ones((A,))
        tried = memory == 0
        # replay the carry along the failed actions (no-op for stateless heads)
        carry = qf.init_carry()
        mem, tr = jnp.ones((A,)), jnp.zeros((A,), bool)
        for a in failed:
            _, carry = apply(params, obs, mem, ~tr.any(), carry)
            mem, tr = mem.at[a].set(0.0), tr.at[a].set(True)
        q, _ = apply(params, obs, memory, ~tried.any(), carry)
        chex.assert_shape(q, (A,))
        chex.assert_tree_all_finite(q)
        for a, v in expected.items():
            errors[(i, failed, a)] = float(q[a]) - v
    worst = max(errors, key=lambda k: abs(errors[k]))
    assert abs(errors[worst]) < tol, f"Q error {errors[worst]:+.3f} at {worst}: {errors}"


def _greedy_tsr_tns(greedy, params, samples):
    final, _ = run_batch(SPEC, greedy, params, samples, jax.random.PRNGKey(0))
    return float(np.asarray(final.passed).mean()), float(np.asarray(final.t).mean())


class GRUQ(nn.Module):
    """FMP-2 for the probe: identity encoders, GRU(16), a Dense decoder to Q [A]."""

    @nn.compact
    def __call__(self, features, memory, first, carry):
        return heads.FMP2(hidden=16, obs_encoder=heads.Identity(),
                          memory_encoder=heads.Identity(), decoder=nn.Dense(A))(
            features, memory, first, carry)


HEADS = {"mlp": lambda: policies.q_from_module(MLPQ(), lambda: ()),
         "fmp2-gru": lambda: policies.q_from_module(GRUQ(), heads.gru_zero_carry(16))}
KEYS = jax.random.split(jax.random.PRNGKey(0), 2)


@pytest.fixture(scope="module", params=sorted(HEADS))
def trained(request):
    """One jitted train(key), vmapped over 2 seeds, for each probe head."""
    samples = probe_samples([1, 2])
    qf = HEADS[request.param]()
    train = jax.jit(jax.vmap(dqn.make_train(SPEC, qf, CFG), in_axes=(0, None)))
    params, hist = train(KEYS, samples)
    return qf, train, samples, params, hist


def _seed(tree, i):
    return jax.tree_util.tree_map(lambda x: x[i], tree)


def test_dqn_learns_analytic_q_values(trained):
    qf, _, samples, params, hist = trained
    chex.assert_tree_all_finite((params, hist["loss"]))
    chex.assert_shape([hist["loss"], hist["success"], hist["epsilon"]], (2, CFG.num_updates))
    greedy = policies.greedy_policy(qf)
    for i in range(2):
        _check_q_values(qf, _seed(params, i), samples, ANALYTIC, tol=0.05)
        assert _greedy_tsr_tns(greedy, _seed(params, i), samples) == (1.0, 1.0)
    assert float(np.asarray(hist["loss"])[:, -100:].mean()) < 1e-3


def test_train_is_deterministic_and_seeds_differ(trained):
    qf, train, samples, params, hist = trained
    leaves = [np.asarray(x) for x in jax.tree_util.tree_leaves(params)]
    assert any(not np.array_equal(x[0], x[1]) for x in leaves), "2 seeds gave equal params"
    again, hist2 = train(KEYS, samples)
    chex.assert_trees_all_equal(again, params)  # bit-identical, not allclose
    chex.assert_trees_all_equal(hist2, hist)
    # the epsilon schedule: linear from eps_start to eps_end over eps_decay_fraction
    eps = np.asarray(hist["epsilon"][0])
    assert eps[0] == pytest.approx(CFG.eps_start) and eps[-1] == pytest.approx(CFG.eps_end)
    assert eps[CFG.num_updates // 2] == pytest.approx(CFG.eps_end)
    assert (np.diff(eps) <= 1e-7).all()
