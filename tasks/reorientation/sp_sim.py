"""SP-sim: sorting by pi0, with untried candidates down-weighted by their similarity to failed ones.

The hand-made analogue of localization's SP-k: a failure is evidence against the candidates that
look like it. With pi0's frozen candidate embeddings ``e_j`` (``obs["features"]``) and the cosine
similarity ``c_ij``, a failed candidate ``i`` multiplies the pass probability of every untried
``j`` by ``1 - k_ij``, ``k_ij = exp((c_ij - 1) / h)`` (1 for an identical embedding, -> 0 for
dissimilar ones):

    score_j = log softmax(pi0)_j + sum_{i failed} log(1 - k_ij)

The one bandwidth ``h`` is chosen on the train split (`choose_bandwidth`); h -> 0 is SP exactly.
In an episode every tried candidate so far has failed (it ends at the first pass), so the failed
set is ``tried``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from fapl_jax.episode import Policy, batch_rollout
from fapl_jax.metrics import episode_metrics
from fapl_jax.policies import masked_argmax_tiebreak
from fapl_jax.spec import EpisodeSpec

BANDWIDTHS = (0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5)
_KMAX = 1.0 - 1e-6          # keeps log(1 - k) finite for a candidate identical to a failure


def similarity_kernel(features: jax.Array, h: jax.Array) -> jax.Array:
    """k_ij = exp((cos(e_i, e_j) - 1) / h): features [A, D], h [] -> [A, A] in (0, 1]."""
    f = features / jnp.maximum(jnp.linalg.norm(features, axis=-1, keepdims=True), 1e-12)
    return jnp.exp((f @ f.T - 1.0) / h)


def scores(h: jax.Array, obs: dict, tried: jax.Array) -> jax.Array:
    """SP-sim scores [A] of every candidate given the failed (= tried) ones [A] bool."""
    k = jnp.minimum(similarity_kernel(obs["features"], h), _KMAX)
    penalty = jnp.sum(jnp.where(tried[:, None], jnp.log1p(-k), 0.0), axis=0)
    return jax.nn.log_softmax(obs["prior"]) + penalty


def sp_sim_policy() -> Policy:
    """The engine policy; ``params`` = the bandwidth h (a scalar array)."""

    def select(params, obs, memory, tried, carry, key):
        return masked_argmax_tiebreak(scores(params, obs, tried), obs["prior"], tried), carry

    return Policy(select=select, init_carry=lambda: (), stochastic=False)


def choose_bandwidth(spec: EpisodeSpec, samples: dict, bandwidths=BANDWIDTHS) -> tuple[float, dict]:
    """The bandwidth with the best success rate on ``samples`` (ties: higher mean 1/cost, then the
    smaller h), and per bandwidth ``{"tsr", "pc_inv"}``; all bandwidths in one vmapped rollout."""
    hs = jnp.asarray(bandwidths, jnp.float32)
    policy = sp_sim_policy()
    key = jax.random.PRNGKey(0)                      # unused: the policy is deterministic
    def run(h, samples):
        final, _ = batch_rollout(spec, policy, h, samples, key)
        return episode_metrics(final.passed, final.t, final.cost)

    # samples as an argument: closed over, XLA constant-folds the [N, A, A] kernels (seconds)
    m = jax.jit(jax.vmap(run, in_axes=(0, None)))(hs, samples)
    tsr, pc_inv = np.asarray(m["tsr"]), np.asarray(m["pc_inv"])
    best = sorted(range(len(bandwidths)), key=lambda i: (-tsr[i], -pc_inv[i], bandwidths[i]))[0]
    table = {str(h): {"tsr": float(t), "pc_inv": float(p)} for h, t, p in zip(bandwidths, tsr, pc_inv)}
    return float(bandwidths[best]), table
