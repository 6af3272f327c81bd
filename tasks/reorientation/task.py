"""Reorientation as an engine task: table self-assessment, binary memory, FMP pieces.

Appendix A-2: m_t is binary over the 25 candidates. FMP-1: E_o = NE + self-attention (frozen;
``FREEZE`` says how much),
E_m = a replica of m_t over each candidate's embedding, D = pi0's evaluation head (trained).
FMP-2: E_o followed by extra convolution blocks, a GRU as the memory module, identity E_m and
D (GRU width 25). DQN: Adam lr 1e-4, betas (0.9, 0.99), Huber loss, gamma 0.2.

Reward of a trial (the "cheaper plan earns more" shaping of Xu et al., in closed form):
    r = passed * min(1, c_ref / cost)
with c_ref the 10th percentile of the passing costs of the training split, so a plan at
least that short earns 1, a plan twice as long 0.5, a failed trial 0.
"""

from __future__ import annotations

import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from fapl_jax.dqn import DQNConfig
from fapl_jax.heads import FMP1, FMP2, Identity, gru_zero_carry
from fapl_jax.policies import QFunction, q_from_module
from fapl_jax.spec import EpisodeSpec
from tasks.reorientation import networks

from .selfassess.layout import NUM_CANDIDATES  # noqa: E402,F401 (re-exported)
MAX_TRIALS = 5
C_REF_QUANTILE = 0.10

# Paper A-2: Adam, Huber, lr 1e-4, betas (0.9, 0.99), gamma 0.2; weight decay printed as
# 2^-5, read as 2e-5 as for classification.
DEFAULT_DQN = DQNConfig(
    num_updates=2500, episodes_per_update=32, batch_episodes=32, buffer_episodes=8192,
    gamma=0.2, loss="huber", optimizer="adam", learning_rate=1e-4, b1=0.9, b2=0.99,
    weight_decay=2e-5, eps_start=1.0, eps_end=0.05, eps_decay_fraction=0.5,
    target_update_every=100,
)


def reference_cost(passed: np.ndarray, cost: np.ndarray) -> float:
    """c_ref: the C_REF_QUANTILE quantile of the passing costs. [N, 25] -> float."""
    return float(np.quantile(cost[passed], C_REF_QUANTILE))


def trial_reward(passed: np.ndarray | jax.Array, cost, c_ref: float):
    """r = passed * min(1, c_ref / cost); works on NumPy and JAX arrays of any shape."""
    xp = jnp if isinstance(passed, jax.Array) else np
    safe = xp.where(passed, cost, 1.0)
    return xp.where(passed, xp.minimum(1.0, c_ref / safe), 0.0).astype(xp.float32)


# The DQN reward: "cost" (above; the default reading of "the same as in Xu et al.") or
# "binary", r = 1 on the passing trial as in the paper's other two tasks.
REWARDS = ("cost", "binary")


def episode_spec(c_ref: float, reward: str = "cost") -> EpisodeSpec:
    """25 candidates, T = 5, binary memory, table self-assessment, the ``reward`` of REWARDS."""
    if reward not in REWARDS:
        raise ValueError(f"reward={reward!r}: expected one of {REWARDS}")
    fn = ((lambda passed, cost: trial_reward(passed, cost, c_ref)) if reward == "cost"
          else (lambda passed, cost: passed.astype(jnp.float32)))
    return EpisodeSpec(num_actions=NUM_CANDIDATES, max_trials=MAX_TRIALS, memory="binary", reward=fn)


def make_samples(prior: np.ndarray, features: np.ndarray, passed: np.ndarray,
                 cost: np.ndarray) -> dict:
    """Engine samples. prior [N, 25] pi0 scores, features [N, 25, D] cached E_o(o),
    passed [N, 25] bool, cost [N, 25] float32 (inf where failed)."""
    passed = jnp.asarray(passed, bool)
    return {"obs": {"prior": jnp.asarray(prior, jnp.float32),
                    "features": jnp.asarray(features, jnp.float32),
                    # the ceiling policy reads this (evaluation only): 1/cost of passing ones
                    "oracle": jnp.where(passed, 1.0 / jnp.asarray(cost, jnp.float32), -1.0)},
            "assess": {"passed": passed, "cost": jnp.asarray(cost, jnp.float32)}}


# What DQN keeps fixed of pi0's E_o: "encoder", all of it (cached once per sample; the default),
# or "ne", the point-cloud extractor alone as Appendix A-2 says (R7), the token MLP, position
# embedding and attention then trained by DQN from pi0's weights.
FREEZE = ("encoder", "ne")


def _upper(freeze: str):
    if freeze not in FREEZE:
        raise ValueError(f"freeze={freeze!r}: expected one of {FREEZE}")
    return networks.CandidateEncoder() if freeze == "ne" else None


def _input(freeze: str) -> str:
    """The obs key a head reads: E_o(o) (``features``) or NE's output (``ne_features``)."""
    return "ne_features" if freeze == "ne" else "features"


def fmp1(freeze: str = "encoder") -> QFunction:
    """FMP-1: Q = D(E_o(o) * replica(m_t)), D = pi0's evaluation head (trainable)."""
    module = FMP1(memory_encoder=networks.Replicate(), decoder=networks.EvaluationHead(),
                  obs_encoder=_upper(freeze))
    return q_from_module(module, lambda: (), _input(freeze))


def fmp2(freeze: str = "encoder") -> QFunction:
    """FMP-2: GRU (width 25) over ConvBlocks(E_o(o)) at t=0, then over m_t; identity D."""
    upper = _upper(freeze)
    blocks = networks.ConvBlocks() if upper is None else nn.Sequential([upper, networks.ConvBlocks()])
    module = FMP2(hidden=NUM_CANDIDATES, obs_encoder=blocks,
                  memory_encoder=Identity(), decoder=Identity())
    return q_from_module(module, gru_zero_carry(NUM_CANDIDATES), _input(freeze))


def init_from_pi0(name: str, freeze: str, qf: QFunction, pi0_params: dict, obs0: dict):
    """The head's params with pi0's weights where it has pi0's pieces: FMP-1's D is pi0's
    evaluation head; under freeze "ne" the trained rest of E_o starts as pi0's. key -> params
    (None: the head's own init)."""
    upper = {k: v for k, v in pi0_params["encoder"].items() if k != "PointEncoder_0"}
    if name == "fmp2" and freeze == "encoder":
        return None

    def init(key):
        params = dict(qf.init(key, obs0))
        if name == "fmp1":
            params["decoder"] = pi0_params["head"]
            if freeze == "ne":
                params["obs_encoder"] = upper
        else:
            params["obs_encoder"] = {**params["obs_encoder"], "layers_0": upper}
        return params

    return init


@dataclasses.dataclass(frozen=True)
class Pi0Config:
    epochs: int = 16          # at 8 the BC loss was still falling (v2.0 tables); 16 ends at 0.063
    batch_size: int = 32
    learning_rate: float = 1e-3
