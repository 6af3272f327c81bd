"""Baselines (RE, LPRE, SP; paper Sec. V-B, Eq. 2) and Q-network policies, one signature.

Every policy is an :class:`~fapl_jax.episode.Policy`:
``select(params, obs, memory, tried, carry, key) -> (action, carry)``. Tried actions are
masked at selection: the check is deterministic, so a retry would be a wasted trial.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from fapl_jax.episode import Policy

Array = jax.Array


def _floor_nan(scores: Array) -> Array:
    """NaN and -inf become the lowest finite value: they rank below every other score (tied
    with it), and -inf stays free to mark tried actions, which then never win."""
    low = jnp.finfo(scores.dtype).min
    return jnp.where(jnp.isnan(scores) | (scores == -jnp.inf), low, scores)


_SHORT = 28  # rows up to this long: jnp.argmax; longer: max, then the least index at the max


def first_argmax(x: Array) -> Array:
    """``jnp.argmax`` over the last axis for scores without NaN (ties: lowest index) -> int32.

    On XLA CPU argmax's (value, index) reduction costs 3-10 ns per element on rows of 32 or
    more, while ``max`` runs near memory speed; so long rows take the max, then the least
    index holding it (two fast reductions; measured 1.5-2.3x faster from 32 to 16384, and
    1.8-4.7x slower at 16-25).
    """
    if x.shape[-1] <= _SHORT:
        return jnp.argmax(x, axis=-1).astype(jnp.int32)
    iota = jax.lax.broadcasted_iota(jnp.int32, x.shape, x.ndim - 1)
    at_max = x == x.max(axis=-1, keepdims=True)
    return jnp.min(jnp.where(at_max, iota, x.shape[-1]), axis=-1).astype(jnp.int32)


def masked_argmax(scores: Array, tried: Array) -> Array:
    """argmax over untried actions (ties: lowest index). scores: [A] float, tried: [A] bool.

    NaN and -inf count as the lowest finite score, so a tried action is taken only when
    every action is tried. -> [] int32.
    """
    return first_argmax(jnp.where(tried, -jnp.inf, _floor_nan(scores)))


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
    return first_argmax(jnp.where(best, _floor_nan(tiebreak), -jnp.inf))


def random_untried(key: Array, tried: Array) -> Array:
    """Uniform draw among untried actions (one Gumbel per action). tried: [A] bool -> [] int32.

    Used by epsilon-greedy exploration; RE and LPRE use ``nth_untried`` draws instead.
    """
    return jax.random.categorical(key, jnp.where(tried, -jnp.inf, 0.0)).astype(jnp.int32)


_RANK_STREAM = 0x52414E4B  # second threefry counter word of RE/LPRE's ranks ("RANK")
_ROTATIONS = ((13, 15, 26, 6), (17, 29, 16, 24))


def threefry_block(key: Array, x0: Array, x1: Array) -> tuple[Array, Array]:
    """Threefry-2x32 (20 rounds, Random123) of the counter pair (x0, x1) under key [2] uint32:
    bit-identical to ``jax.extend.random.threefry_2x32(key, [x0, x1])`` (tested), written out
    round by round. On CPU jax lowers threefry as a rolled loop of small kernels, which made it
    RE's whole cost; unrolled, XLA fuses the rounds into one vectorized loop."""
    k0, k1 = key[0], key[1]
    ks = (k0, k1, k0 ^ k1 ^ jnp.uint32(0x1BD11BDA))
    x0, x1 = x0 + ks[0], x1 + ks[1]
    for i in range(5):
        for r in _ROTATIONS[i % 2]:
            x0 = x0 + x1
            x1 = x0 ^ ((x1 << jnp.uint32(r)) | (x1 >> jnp.uint32(32 - r)))
        x0 = x0 + ks[(i + 1) % 3]
        x1 = x1 + ks[(i + 2) % 3] + jnp.uint32(i + 1)
    return x0, x1


def uniform_rank(key: Array, t: Array, num_actions: int) -> Array:
    """Trial t's draw of RE/LPRE: uniform in [0, A - t).

    64 bits = one threefry-2x32 block of the episode key at counter (t, _RANK_STREAM)
    (counter mode: trial t's bits do not depend on the others), reduced modulo n = A - t as
    ``jax.random.randint`` does (hi * 2^32 + lo mod n in 32-bit steps): uniform up to a bias
    below n / 2^64, for n <= 2^16 (beyond, the 32-bit products wrap, as in randint).
    key: a raw uint32 [2] key or a typed key; t: [] int -> [] int32.
    """
    if jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key):
        key = jax.random.key_data(key)
    n = jnp.maximum(num_actions - t, 1).astype(jnp.uint32)
    hi, lo = threefry_block(key.astype(jnp.uint32), jnp.asarray(t).astype(jnp.uint32),
                            jnp.uint32(_RANK_STREAM))
    mult = jax.lax.rem(jnp.uint32(1 << 16) % n * (jnp.uint32(1 << 16) % n), n)  # 2^32 mod n
    return jax.lax.rem(hi % n * mult + lo % n, n).astype(jnp.int32)


def nth_untried(tried: Array, rank: Array) -> Array:
    """The ``rank``-th (0-based) untried action in index order. tried [A] bool -> [] int32."""
    return jnp.argmax(jnp.cumsum(~tried) > rank).astype(jnp.int32)


def _nth_not_in(chosen: list[Array], rank: Array) -> Array:
    """The ``rank``-th (0-based) action not in ``chosen`` (distinct ints), in index order.

    It is the least x with x = rank + #{c in chosen: c <= x}; iterating that map from rank
    climbs to it monotonically, stepping over at least one chosen action per change, so
    len(chosen) rounds reach it (no sort: small sorts are slow under vmap on XLA CPU).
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
    chosen = list(first)
    for t in range(len(first), num_trials):
        rank = uniform_rank(key, jnp.int32(t), num_actions)
        chosen.append(_nth_not_in(chosen, rank).astype(jnp.int32))
    return jnp.stack(chosen)


def _stateless(select_fn: Callable[..., Array], stochastic: bool,
               plan: Callable[..., Array] | None = None, episode_key: bool = False) -> Policy:
    def select(params, obs, memory, tried, carry, key):
        return select_fn(params, obs, memory, tried, key), carry

    return Policy(select=select, init_carry=lambda: (), stochastic=stochastic,
                  episode_key=episode_key, plan=plan)


def _random_trial(key: Array, tried: Array) -> Array:
    """RE's draw given the tried mask: the uniform rank of trial t = #tried among untried."""
    t = tried.sum().astype(jnp.int32)
    return nth_untried(tried, uniform_rank(key, t, tried.shape[-1]))


def random_exploration() -> Policy:
    """RE: uniform among untried actions at every trial.

    One key per episode: trial t draws a uniform rank in [0, A - t) (``uniform_rank``) and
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
        top = first_argmax(_floor_nan(prior))
        return _random_order(key, [top], prior.shape[-1], num_trials)

    return _stateless(select, True, plan=plan, episode_key=True)


def _argmax_rounds(scores: Array, num: int) -> Array:
    """``num`` argmaxes, each winner then set to -inf: [num] int32 (scores [n], no NaN)."""
    iota, actions = jnp.arange(scores.shape[-1]), []
    for _ in range(num):
        actions.append(first_argmax(scores))
        scores = jnp.where(iota == actions[-1], -jnp.inf, scores)
    return jnp.stack(actions)


def _block_size(n: int, num: int) -> int:
    """Block length near sqrt(n / num): one dividing n within 2x of it if any (the closest,
    ties to the shorter), else the power of two above it (the last block is then short)."""
    target = np.sqrt(n / num)
    divisors = [d for d in range(max(2, int(target / 2)), int(2 * target) + 1) if n % d == 0]
    if divisors:
        return min(divisors, key=lambda d: (round(abs(np.log(d / target)), 3), d))
    return 1 << max(1, int(np.ceil(np.log2(target))))


def _sorted(values: list[Array]) -> Array:
    """Ascending [len(values)] of a few scalars (odd-even transposition: no sort op, which is
    slow under vmap on XLA CPU)."""
    v = list(values)
    for i in range(len(v)):
        for j in range(i % 2, len(v) - 1, 2):
            v[j], v[j + 1] = jnp.minimum(v[j], v[j + 1]), jnp.maximum(v[j], v[j + 1])
    return jnp.stack(v)


def top_indices(scores: Array, num: int, clean: Callable[[Array], Array] = lambda x: x) -> Array:
    """Indices [num] int32 of the ``num`` largest ``clean(scores)`` in decreasing order, equal
    scores in index order: exactly ``num`` rounds of argmax-then-remove. scores [n], num <= n.

    Long rows go by blocks of L contiguous scores (L near sqrt(n / num), `_block_size`): the
    ``num`` best blocks by their maxima (ties to the lower block) hold every winner. A block
    ranked above a winner's block has a maximum that outranks the winner (a higher score, or an
    equal one at a lower index, as blocks are contiguous), so ``num`` of them would put ``num``
    scores ahead of it. Both the block maxima and the num * L scores of the chosen blocks (in
    index order) are then ranked the same way, recursively, down to rows of at most 28, where
    argmax rounds are fast. One max pass over the row replaces num argmax passes. Where L does
    not divide n, the last block is read as the row's last L scores and the chosen blocks'
    scores go through argmax rounds (overlapping indices are harmless there: rounds pick by
    value, then by least global index). ``clean`` (elementwise, e.g. NaN -> lowest) is applied
    to every score read.
    """
    n = scores.shape[-1]
    size = _block_size(n, num)
    full = n // size
    if n <= _SHORT or full + (n % size > 0) <= num:
        return _argmax_rounds(clean(scores), num)
    if n % size == 0:
        x = scores.reshape(full, size)
        blocks = _sorted(list(top_indices(clean(x).max(axis=-1), num)))   # in index order
        pos = top_indices(clean(x[blocks]).ravel(), num)                    # ties by position
        return (blocks[pos // size] * size + pos % size).astype(jnp.int32)
    bmax = jnp.concatenate([clean(scores[:full * size]).reshape(full, size).max(axis=-1),
                            clean(scores[full * size:]).max(keepdims=True)])
    starts = jnp.minimum(top_indices(bmax, num) * size, n - size)
    index = (starts[:, None] + jnp.arange(size)).ravel()                      # [num * size]
    cand = clean(scores[index])
    actions = []
    for _ in range(num):
        at_max = cand == cand.max()
        actions.append(jnp.min(jnp.where(at_max, index, n)).astype(jnp.int32))
        cand = jnp.where(index == actions[-1], -jnp.inf, cand)
    return jnp.stack(actions)


def _sp_plan(params, obs, key, num_trials):
    """SP's T actions as ``select`` takes them: ties to the lowest index, NaN/-inf lowest
    (`top_indices`; ``lax.top_k`` is not used: XLA CPU's top_k does not keep equal scores in
    index order)."""
    return top_indices(obs["prior"], num_trials, _floor_nan)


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
