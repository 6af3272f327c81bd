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

__all__ = ["masked_argmax", "masked_argmax_tiebreak", "random_untried", "trial_ranks",
           "nth_untried", "random_exploration", "learned_then_random", "top_indices",
           "sorting_policy", "eliminating_policy", "QFunction", "q_from_module", "first_from_prior",
           "greedy_policy", "epsilon_greedy_policy"]

Array = jax.Array


def _floor_nan(scores: Array) -> Array:
    """NaN and -inf become the lowest finite value: they rank below every other score (tied
    with it), and -inf stays free to mark tried actions, which then never win."""
    low = jnp.finfo(scores.dtype).min
    return jnp.where(jnp.isnan(scores) | (scores == -jnp.inf), low, scores)


def masked_argmax(scores: Array, tried: Array) -> Array:
    """argmax over untried actions (ties: lowest index). scores: [A] float, tried: [A] bool.

    NaN and -inf count as the lowest finite score, so a tried action is taken only when
    every action is tried. -> [] int32.
    """
    return jnp.argmax(jnp.where(tried, -jnp.inf, _floor_nan(scores))).astype(jnp.int32)


def masked_argmax_tiebreak(scores: Array, tiebreak: Array, tried: Array) -> Array:
    """argmax of ``scores`` over untried actions; exact ties go to the highest ``tiebreak``.

    Q-policies break ties by pi0's scores: e.g. classification's FMP-1, Q = softmax(pi0) * m,
    underflows to exact zeros far down pi0's ranking, where plain argmax would take the lowest
    index instead of pi0's next choice. NaN and -inf count as the lowest finite value in
    both, so a tried action is taken only when all are tried (a NaN Q-network falls back to
    pi0's order). scores, tiebreak: [A] float, tried: [A] bool -> [] int32.
    """
    masked = jnp.where(tried, -jnp.inf, _floor_nan(scores))
    best = (masked == masked.max()) & ~tried
    return masked_argmax(tiebreak, ~best)


def random_untried(key: Array, tried: Array) -> Array:
    """Uniform draw among untried actions (one Gumbel per action). tried: [A] bool -> [] int32.

    Used by epsilon-greedy exploration; RE and LPRE use ``nth_untried`` draws instead.
    """
    return jax.random.categorical(key, jnp.where(tried, -jnp.inf, 0.0)).astype(jnp.int32)


def trial_ranks(key: Array, num: int, num_actions: int) -> Array:
    """RE/LPRE's draws of trials 0..num-1 of an episode: rank t uniform in [0, A - t).

    One ``jax.random.randint`` call; jax's counter-based threefry (``jax_threefry_partitionable``,
    the default) draws element t from the key and t alone, so trial t's draw does not depend on
    ``num`` (tested): RE's select (A draws) and plan (T draws) agree. -> [num] int32.
    """
    high = jnp.maximum(num_actions - jnp.arange(num), 1)
    return jax.random.randint(key, (num,), 0, high, jnp.int32)


def nth_untried(tried: Array, rank: Array) -> Array:
    """The ``rank``-th (0-based) untried action in index order. tried [A] bool -> [] int32."""
    return jnp.argmax(jnp.cumsum(~tried) > rank).astype(jnp.int32)


def _nth_not_in(chosen: list[Array], rank: Array) -> Array:
    """The ``rank``-th (0-based) action not in ``chosen`` (distinct ints), in index order:
    ``nth_untried`` without an [A] mask, in O(len(chosen)^2).

    It is the least x with x = rank + #{c in chosen: c <= x}; iterating that map from rank
    climbs to it monotonically, stepping over at least one chosen action per change, so
    len(chosen) rounds reach it.
    """
    if not chosen:
        return rank
    c = jnp.stack(chosen)
    index = rank
    for _ in chosen:
        index = rank + (c <= index).sum().astype(rank.dtype)
    return index


def _random_order(key: Array, first: list[Array], num_actions: int, num_trials: int) -> Array:
    """``first`` then uniform draws without replacement: [num_trials] int32 (plan of RE/LPRE)."""
    chosen, ranks = list(first), trial_ranks(key, num_trials, num_actions)
    for t in range(len(first), num_trials):
        chosen.append(_nth_not_in(chosen, ranks[t]).astype(jnp.int32))
    return jnp.stack(chosen)


def _stateless(select_fn: Callable[..., Array], stochastic: bool,
               plan: Callable[..., Array] | None = None, episode_key: bool = False) -> Policy:
    def select(params, obs, memory, tried, carry, key):
        return select_fn(params, obs, memory, tried, key), carry

    return Policy(select=select, init_carry=lambda: (), stochastic=stochastic,
                  episode_key=episode_key, plan=plan)


def _random_trial(key: Array, tried: Array) -> Array:
    """RE's draw given the tried mask: the uniform rank of trial t = #tried among untried."""
    a = tried.shape[-1]
    return nth_untried(tried, trial_ranks(key, a, a)[tried.sum()])


def random_exploration() -> Policy:
    """RE: uniform among untried actions at every trial.

    One key per episode: trial t draws a uniform rank in [0, A - t) (``trial_ranks``) and
    takes the untried action of that rank, so the T actions are a uniform ordered draw
    without replacement, made in O(T^2) by ``plan`` (no per-action random numbers).
    """
    return _stateless(lambda params, obs, memory, tried, key: _random_trial(key, tried), True,
                      plan=lambda params, obs, key, num_trials: _random_order(
                          key, [], obs["prior"].shape[-1], num_trials),
                      episode_key=True)


def learned_then_random() -> Policy:
    """LPRE: pi0's argmax at the first trial, then uniform among untried actions (as RE)."""

    def select(params, obs, memory, tried, key):
        first = ~tried.any()
        return jnp.where(first, masked_argmax(obs["prior"], tried), _random_trial(key, tried))

    def plan(params, obs, key, num_trials):
        prior = obs["prior"]
        top = masked_argmax(prior, jnp.zeros(prior.shape, bool))
        return _random_order(key, [top], prior.shape[-1], num_trials)

    return _stateless(select, True, plan=plan, episode_key=True)


def top_indices(scores: Array, num: int) -> Array:
    """SP's first ``num`` actions while every trial fails (Eq. 2 ``num`` times): argmax over
    the untried, then mark it tried. Ties to the lowest index, NaN/-inf lowest.
    scores [A], num <= A -> [num] int32."""
    scores, iota, actions = _floor_nan(scores), jnp.arange(scores.shape[-1]), []
    for _ in range(num):
        actions.append(jnp.argmax(scores).astype(jnp.int32))
        scores = jnp.where(iota == actions[-1], -jnp.inf, scores)
    return jnp.stack(actions)


def _sp_plan(params, obs, key, num_trials):
    """SP's T actions as ``select`` takes them (`top_indices`)."""
    return top_indices(obs["prior"], num_trials)


def sorting_policy() -> Policy:
    """SP (process of elimination, Eq. 2): argmax of pi0(o) over the untried actions."""
    return _stateless(lambda params, obs, memory, tried, key: masked_argmax(obs["prior"], tried),
                      False, plan=_sp_plan)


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


def q_from_module(module, init_carry: Callable[[], Any], features: str = "features") -> QFunction:
    """Wrap a Flax module ``module(features, memory, first, carry) -> (q, carry)`` that reads
    ``obs[features]``."""

    def apply(params, obs, memory, first, carry):
        return module.apply({"params": params}, obs[features], memory, first, carry)

    def init(key, obs):
        a = obs["prior"].shape[-1]
        variables = module.init(key, obs[features], jnp.ones((a,), jnp.float32),
                                jnp.ones((), bool), init_carry())
        return variables.get("params", {})

    return QFunction(apply=apply, init_carry=init_carry, init=init)


def first_from_prior(qf: QFunction) -> QFunction:
    """``qf`` with the first trial's Q replaced by obs["prior"], so a_0 = pi0's pick (Fig. 1:
    a_0 = pi0(o)) and the head chooses every retry. The head still sees the first step (a
    recurrent head's carry is updated there); under epsilon-greedy collection a_0 explores
    like every other trial."""

    def apply(params, obs, memory, first, carry):
        q, carry = qf.apply(params, obs, memory, first, carry)
        return jnp.where(first, obs["prior"].astype(q.dtype), q), carry

    return QFunction(apply=apply, init_carry=qf.init_carry, init=qf.init)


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
