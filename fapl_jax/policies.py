"""Baselines (RE, LPRE, SP; paper Sec. V-B, Eq. 2) and Q-network policies, one signature.

Every policy is an :class:`~fapl_jax.episode.Policy`:
``select(params, obs, memory, tried, carry, key) -> (action, carry)``. Tried actions are
masked at selection: the check is deterministic, so a retry would be a wasted trial.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from fapl_jax.episode import Policy

Array = jax.Array


def masked_argmax(scores: Array, tried: Array) -> Array:
    """argmax over untried actions. scores: [A] float, tried: [A] bool -> [] int32."""
    return jnp.argmax(jnp.where(tried, -jnp.inf, scores)).astype(jnp.int32)


def masked_argmax_tiebreak(scores: Array, tiebreak: Array, tried: Array) -> Array:
    """argmax of ``scores`` over untried actions; exact ties go to the highest ``tiebreak``.

    Q-policies break ties by pi0's scores: e.g. classification's FMP-1, Q = softmax(pi0) * m,
    underflows to exact zeros far down pi0's ranking, where plain argmax would take the lowest
    index instead of pi0's next choice. scores, tiebreak: [A] float, tried: [A] bool.
    """
    masked = jnp.where(tried, -jnp.inf, scores)
    best = (masked == masked.max()) & ~tried
    return jnp.argmax(jnp.where(best, tiebreak, -jnp.inf)).astype(jnp.int32)


def random_untried(key: Array, tried: Array) -> Array:
    """Uniform draw among untried actions. tried: [A] bool -> [] int32."""
    return jax.random.categorical(key, jnp.where(tried, -jnp.inf, 0.0)).astype(jnp.int32)


def _stateless(select_fn: Callable[..., Array], stochastic: bool) -> Policy:
    def select(params, obs, memory, tried, carry, key):
        return select_fn(params, obs, memory, tried, key), carry

    return Policy(select=select, init_carry=lambda: (), stochastic=stochastic)


def random_exploration() -> Policy:
    """RE: uniform among untried actions at every trial."""
    return _stateless(lambda params, obs, memory, tried, key: random_untried(key, tried), True)


def learned_then_random() -> Policy:
    """LPRE: pi0's argmax at the first trial, then uniform among untried actions."""

    def select(params, obs, memory, tried, key):
        first = ~tried.any()
        return jnp.where(first, masked_argmax(obs["prior"], tried), random_untried(key, tried))

    return _stateless(select, True)


def sorting_policy() -> Policy:
    """SP (process of elimination, Eq. 2): argmax of pi0(o) over the untried actions."""
    return _stateless(lambda params, obs, memory, tried, key: masked_argmax(obs["prior"], tried),
                     False)


def eliminating_policy() -> Policy:
    """SP over the memory instead of ``tried``: argmax of pi0(o) where m_t > 0.

    With a footprint wider than one action (e.g. localization's k x k neighbourhood) this is
    "SP-k": it also eliminates every action a failure has ruled out. Falls back to plain SP
    when the memory has nothing left.
    """

    def select(params, obs, memory, tried, key):
        ruled_out = tried | (memory <= 0)
        ruled_out = jnp.where(ruled_out.all(), tried, ruled_out)
        return masked_argmax(obs["prior"], ruled_out)

    return _stateless(select, False)


class QFunction(NamedTuple):
    """A failure-aware Q-network for one sample.

    apply(params, obs, memory [A], first [] bool, carry) -> (q [A] float32, carry)
    init_carry() -> carry pytree; init(key, obs) -> params.
    """

    apply: Callable[..., tuple[Array, Any]]
    init_carry: Callable[[], Any]
    init: Callable[[Array, dict], Any]


def q_from_module(module, init_carry: Callable[[], Any]) -> QFunction:
    """Wrap a Flax module ``module(features, memory, first, carry) -> (q, carry)``."""

    def apply(params, obs, memory, first, carry):
        return module.apply({"params": params}, obs["features"], memory, first, carry)

    def init(key, obs):
        a = obs["prior"].shape[-1]
        variables = module.init(key, obs["features"], jnp.ones((a,), jnp.float32),
                                jnp.ones((), bool), init_carry())
        return variables.get("params", {})

    return QFunction(apply=apply, init_carry=init_carry, init=init)


def greedy_policy(qf: QFunction) -> Policy:
    """argmax_a Q(o, m_t, a) over untried actions (evaluation); params = Q params."""

    def select(params, obs, memory, tried, carry, key):
        q, carry = qf.apply(params, obs, memory, ~tried.any(), carry)
        return masked_argmax_tiebreak(q, obs["prior"], tried), carry

    return Policy(select=select, init_carry=qf.init_carry, stochastic=False)


def epsilon_greedy_policy(qf: QFunction) -> Policy:
    """Epsilon-greedy over untried actions (DQN collection); params = (Q params, epsilon)."""

    def select(params, obs, memory, tried, carry, key):
        q_params, epsilon = params
        q, carry = qf.apply(q_params, obs, memory, ~tried.any(), carry)
        k_explore, k_action = jax.random.split(key)
        explore = jax.random.uniform(k_explore) < epsilon
        greedy = masked_argmax_tiebreak(q, obs["prior"], tried)
        action = jnp.where(explore, random_untried(k_action, tried), greedy)
        return action, carry

    return Policy(select=select, init_carry=qf.init_carry)
