"""DQN engine pieces: the masked TD target, the unroll, config and optimizer.

jit/vmap over seeds and determinism of train(key) are tested with the probes
(test_dqn_probe.py) and end to end by train.py (test_cli.py).
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from fapl_jax import dqn, policies
from fapl_jax.spec import EpisodeSpec
from tasks.classification import task

A = 6
SPEC = task.episode_spec(A)
QF = task.fmp2(A)


class ConstQ:
    """A QFunction whose Q-values are its parameters (independent of memory)."""

    @staticmethod
    def make():
        return policies.QFunction(apply=lambda params, obs, memory, first, carry: (params, carry),
                                  init_carry=lambda: (), init=lambda key, obs: jnp.zeros(4))


@pytest.mark.parametrize("loss", ["l1", "huber"])
def test_td_target_maxes_over_untried_actions_only(loss):
    """Q = [10, 0, 0.5, 0] for every state; episode: a0 fails, a1 passes.

    t=0: target = 0 + gamma * max(Q over untried {1, 2, 3}) = 0.2 * 0.5 = 0.1 (the tried a0's
    Q = 10 must be masked out), TD error 10 - 0.1 = 9.9.
    t=1: passed -> terminal, target 1, error 0 - 1 = -1. t=2..4 not live: ignored.
    """
    spec = EpisodeSpec(num_actions=4, max_trials=5, memory="binary")
    cfg = dqn.DQNConfig(gamma=0.2, loss=loss)
    q = jnp.array([10.0, 0.0, 0.5, 0.0])
    sample = {"obs": {"prior": jnp.zeros(4), "features": jnp.zeros(4)},
              "assess": {"passed": jnp.array([False, True, False, False]),
                         "cost": jnp.array([jnp.inf, 1.0, jnp.inf, jnp.inf])}}
    episode = {"action": jnp.array([0, 1, 0, 0, 0], jnp.int32),
               "live": jnp.array([True, True, False, False, False]),
               "passed": jnp.array([False, True, False, False, False]),
               "reward": jnp.array([0.0, 1.0, 0.0, 0.0, 0.0])}
    total, count = jax.jit(lambda: dqn.episode_td_loss(spec, ConstQ.make(), cfg, q, q, sample,
                                                       episode))()
    chex.assert_shape([total, count], ())
    chex.assert_tree_all_finite((total, count))
    per_step = {"l1": [9.9, 1.0], "huber": [9.9 - 0.5, 0.5]}[loss]
    assert float(count) == 2.0
    np.testing.assert_allclose(float(total), sum(per_step), rtol=1e-5)


def test_td_target_is_terminal_at_the_trial_limit():
    """A 2-trial episode that fails twice: the last trial has no bootstrap term."""
    spec = EpisodeSpec(num_actions=4, max_trials=2, memory="binary")
    cfg = dqn.DQNConfig(gamma=0.5, loss="l1")
    q = jnp.array([1.0, 2.0, 3.0, 4.0])
    sample = {"obs": {"prior": jnp.zeros(4), "features": jnp.zeros(4)},
              "assess": {"passed": jnp.zeros(4, bool), "cost": jnp.full(4, jnp.inf)}}
    episode = {"action": jnp.array([3, 2], jnp.int32), "live": jnp.array([True, True]),
               "passed": jnp.array([False, False]), "reward": jnp.zeros(2)}
    total, count = jax.jit(lambda: dqn.episode_td_loss(spec, ConstQ.make(), cfg, q, q, sample,
                                                       episode))()
    # t=0: |4 - 0.5 * max(1, 2, 3)| = 2.5; t=1 (terminal): |3 - 0| = 3
    np.testing.assert_allclose(float(total), 5.5, rtol=1e-6)
    assert float(count) == 2.0


def test_unroll_q_threads_the_gru_carry():
    obs = {"prior": jnp.zeros(A), "features": jax.nn.softmax(jnp.arange(A, dtype=jnp.float32))}
    params = QF.init(jax.random.PRNGKey(0), obs)
    memories = jnp.tile(jnp.full((A,), 1.0 / A), (3, 1))
    tried = jnp.zeros((3, A), bool).at[1:, 0].set(True)
    q = jax.jit(lambda p: dqn.unroll_q(QF, p, obs, memories, tried))(params)
    chex.assert_shape(q, (3, A))
    chex.assert_tree_all_finite(q)
    # same memory at t=1 and t=2 but a different hidden state: different Q
    assert not np.allclose(q[1], q[2])


def test_config_validation_and_optimizer():
    with pytest.raises(ValueError, match="loss"):
        dqn.DQNConfig(loss="mse")
    with pytest.raises(ValueError, match="optimizer"):
        dqn.DQNConfig(optimizer="rmsprop")
    with pytest.raises(ValueError, match="multiple"):
        dqn.DQNConfig(buffer_episodes=100, episodes_per_update=64)
    # SGD with coupled weight decay: one step from w=1 with grad 0 is -lr * wd
    tx = dqn.make_optimizer(dqn.DQNConfig(optimizer="sgd", learning_rate=0.1, momentum=0.0,
                                          weight_decay=0.5))
    params = {"w": jnp.ones(2)}
    updates, _ = tx.update({"w": jnp.zeros(2)}, tx.init(params), params)
    np.testing.assert_allclose(optax.apply_updates(params, updates)["w"], [0.95, 0.95])
    np.testing.assert_allclose(dqn.td_error_loss("l1", jnp.array([-2.0, 0.5])), [2.0, 0.5])
    np.testing.assert_allclose(dqn.td_error_loss("huber", jnp.array([-2.0, 0.5])), [1.5, 0.125])


def test_classification_default_config_follows_the_paper():
    cfg = task.DEFAULT_DQN
    assert (cfg.gamma, cfg.loss, cfg.optimizer, cfg.momentum) == (0.2, "l1", "sgd", 0.9)
    assert cfg.weight_decay == 2e-5
    assert task.episode_spec(10).memory == "normalized" and task.MAX_TRIALS == 5
