"""Ring task: 24 candidate actions on a circle; a contiguous arc of 3-5 of them passes.

pi0 (simulated, no training) sees two bumps of evidence on the ring: one over the passing arc
and a decoy of similar height at least 6 actions away. After a failure at a bump's peak its
neighbours fail too, so SP, which follows pi0's order, wastes trials on the decoy's shoulders.
A failure-aware policy can learn to jump to the other bump: failures are informative.

Engine pieces: binary memory, single footprint, pass/fail reward, ``table_assess`` without a
cost. FMP-1 here is trainable: E_m = a learned circular convolution of m_t (so a failure can
mask its neighbours), D = two circular convolutions; FMP-2 is a GRU of width 64 over a learned
embedding, decoder a Dense layer.
"""

from __future__ import annotations

import dataclasses

import flax.linen as nn
import jax.numpy as jnp
import numpy as np

from fapl_jax.dqn import DQNConfig
from fapl_jax.heads import FMP1, FMP2, q_function
from fapl_jax.policies import QFunction
from fapl_jax.spec import EpisodeSpec

NUM_ACTIONS, MAX_TRIALS, BUMP_WIDTH = 24, 5, 3.0
SPLITS = {"train": (4000, 0), "val": (500, 1), "test": (2000, 2)}  # (samples, data seed)

# DQNConfig guidance: a pass/fail reward in {0, 1} with a short horizon suits Huber loss,
# Adam 1e-3 (small heads, few parameters) and gamma 0.2 (the paper's); 32 new episodes per
# update into a 16384-episode buffer keep the replay diverse; eps decays over the first half.
DQN = DQNConfig(num_updates=500, episodes_per_update=32, batch_episodes=64,
                buffer_episodes=16384, gamma=0.2, loss="huber", optimizer="adam",
                learning_rate=1e-3, eps_start=1.0, eps_end=0.05, eps_decay_fraction=0.5,
                target_update_every=100)


def ring_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = np.abs(a - b) % NUM_ACTIONS
    return np.minimum(d, NUM_ACTIONS - d)


def make_split(name: str) -> dict:
    """Engine samples of one split: obs {prior [N, 24], features [N, 24, 1]}, assess {passed}."""
    n, seed = SPLITS[name]
    rng = np.random.default_rng(seed)
    idx = np.arange(NUM_ACTIONS)[None]
    centre = rng.integers(0, NUM_ACTIONS, (n, 1))
    passed = ring_distance(idx, centre) <= rng.integers(1, 3, (n, 1))  # arcs of 3 or 5
    decoy = (centre + rng.integers(6, NUM_ACTIONS - 5, (n, 1))) % NUM_ACTIONS
    offset = rng.integers(-1, 2, (n, 1))  # pi0's bump is not always centred on the arc

    def bump(c, h):
        return h * np.exp(-ring_distance(idx, c) ** 2 / (2 * BUMP_WIDTH ** 2))

    evidence = (bump(centre + offset, rng.uniform(0.6, 1.4, (n, 1)))
                + bump(decoy, rng.uniform(0.6, 1.4, (n, 1))))
    prior = (4.0 * evidence + 0.3 * rng.standard_normal((n, NUM_ACTIONS))).astype(np.float32)
    features = np.exp(prior - prior.max(1, keepdims=True))
    features /= features.sum(1, keepdims=True)
    return {"obs": {"prior": jnp.asarray(prior), "features": jnp.asarray(features[..., None])},
            "assess": {"passed": jnp.asarray(passed)}}


def episode_spec() -> EpisodeSpec:
    return EpisodeSpec(num_actions=NUM_ACTIONS, max_trials=MAX_TRIALS, memory="binary")


class RingMemoryEncoder(nn.Module):
    """E_m: m_t [24] -> a multiplicative mask [24, 1] via a learned circular convolution."""

    @nn.compact
    def __call__(self, memory):
        x = nn.Conv(4, (5,), padding="CIRCULAR")(memory[:, None])
        return nn.sigmoid(nn.Conv(1, (1,))(nn.relu(x)) + 4.0) * memory[:, None]


class RingDecoder(nn.Module):
    """D: masked features [24, 1] -> Q [24] (circular convolutions, then one value per action)."""

    @nn.compact
    def __call__(self, e):
        x = nn.relu(nn.Conv(8, (5,), padding="CIRCULAR")(jnp.log(e + 1e-6)))
        return nn.Conv(1, (5,), padding="CIRCULAR")(x)[:, 0]


class RingEmbed(nn.Module):
    """E_o' and E_m of FMP-2: [24] or [24, 1] -> [32]."""

    @nn.compact
    def __call__(self, x):
        return nn.relu(nn.Dense(32)(x.reshape(-1)))


def fmp1() -> QFunction:
    return q_function(FMP1(memory_encoder=RingMemoryEncoder(), decoder=RingDecoder()))


def fmp2() -> QFunction:
    return q_function(FMP2(hidden=64, obs_encoder=RingEmbed(), memory_encoder=RingEmbed(),
                           decoder=nn.Dense(NUM_ACTIONS)))


HEADS = {"fmp1": fmp1, "fmp2": fmp2}


def dqn_config(num_updates: int | None) -> DQNConfig:
    return dataclasses.replace(DQN, num_updates=num_updates or DQN.num_updates)
