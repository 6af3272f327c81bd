"""Classification as an engine task: table self-assessment, normalized memory, FMP heads.

Appendix A-1: m_t is normalized and starts at softmax(pi0); E_o = pi0 (its softmax output is
the observation feature); FMP-1 has identity E_m and D (so it makes SP's decisions); FMP-2 is
a GRU over E_o(o), then over m_t, with identity E_m and D (GRU width = number of classes).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from fapl_jax.dqn import DQNConfig
from fapl_jax.heads import FMP1, FMP2, Identity, gru_zero_carry
from fapl_jax.policies import QFunction, q_from_module
from fapl_jax.spec import EpisodeSpec

MAX_TRIALS = 5

# Paper Appendix A-1: SGD, L1 loss, lr 1e-4, momentum 0.9, gamma 0.2. The paper prints the
# weight decay as 2^-5; we read it as 2e-5 (a typeset "2e-5"; 2^-5 = 0.03 would be an
# unusually strong L2 term for SGD). The paper's lr 1e-4 went with ImageNet's 1.28M training
# images; on the 449 digits FA-training images it had not learned in 2000 updates (FMP-2 tsr
# 48% vs SP's 99.8%), so the digits default uses lr 1e-2 (--lr 1e-4 restores the paper's).
DEFAULT_DQN = DQNConfig(
    num_updates=3000, episodes_per_update=64, batch_episodes=128, buffer_episodes=16384,
    gamma=0.2, loss="l1", optimizer="sgd", learning_rate=1e-2, momentum=0.9,
    weight_decay=2e-5, eps_start=1.0, eps_end=0.05, eps_decay_fraction=0.5,
    target_update_every=100,
)


def episode_spec(num_actions: int) -> EpisodeSpec:
    """A-way classification, T = 5 trials, normalized memory, reward 1 on the right label."""
    return EpisodeSpec(num_actions=num_actions, max_trials=MAX_TRIALS, memory="normalized")


def make_samples(logits: np.ndarray, labels: np.ndarray) -> dict:
    """Engine samples from pi0 logits [N, A] and labels [N].

    obs: prior = logits [N, A], features = E_o(o) = softmax(logits) [N, A];
    assess: passed = one-hot(label) [N, A] bool, cost = 1 where passed else inf [N, A].
    """
    logits = jnp.asarray(logits, jnp.float32)
    passed = jax.nn.one_hot(jnp.asarray(labels), logits.shape[1], dtype=bool)
    return {"obs": {"prior": logits, "features": jax.nn.softmax(logits, axis=-1)},
            "assess": {"passed": passed, "cost": jnp.where(passed, 1.0, jnp.inf)}}


def fmp1(num_actions: int) -> QFunction:
    """FMP-1 with identity E_m and D: Q = softmax(pi0) * m_t (no trainable parameters)."""
    del num_actions
    return q_from_module(FMP1(memory_encoder=Identity(), decoder=Identity()), lambda: ())


def fmp2(num_actions: int) -> QFunction:
    """FMP-2: GRU of width A over softmax(pi0) at t=0 and m_t after; identity E_m and D."""
    module = FMP2(hidden=num_actions, obs_encoder=Identity(), memory_encoder=Identity(),
                  decoder=Identity())
    return q_from_module(module, gru_zero_carry(num_actions))
