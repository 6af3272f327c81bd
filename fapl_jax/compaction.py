"""The compacted rollout: a deterministic closed-loop policy trial by trial, each trial on
only the episodes still going (listed first in an order over fixed rows, one row per
episode, and run CHUNK at a time; no episode state moves), giving the arrays of the
one-pass rollout (`fapl_jax.evaluation`'s ``strategy="compacted"`` uses it; tests assert
the arrays equal).

A one-pass rollout computes every trial of every episode and masks those after a pass; here
a head's forward pass runs only for the trials an episode takes. Neither the spec's k nor
the trial nor the number of going episodes is part of the selection's compile: one compile
per policy serves every k, sequence and trial.
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from fapl_jax.episode import update_memory
from fapl_jax.memory import init_memory
from fapl_jax.spec import EpisodeSpec

__all__ = ["CHUNK", "closed_loop", "compacted_rollouts"]

# Episodes per step of `_select`'s loop: a 128 x 128 head's activations of 16 episodes stay
# in cache, where one vmap over all going episodes runs slower (measured: README, "Speed").
CHUNK = 16


def closed_loop(methods: dict[str, Any]) -> list[str]:
    """The names of the deterministic closed-loop methods (no ``plan``, not stochastic),
    sorted; ``methods`` maps names to `fapl_jax.evaluation.Method`."""
    return [m for m in sorted(methods)
            if methods[m].policy.plan is None and not methods[m].policy.stochastic]


@functools.partial(jax.jit, static_argnames=("policy", "per_seed"), donate_argnames="carry")
def _select(policy, per_seed: bool, params, obs: dict, order, memory, tried, carry, chunks):
    """One trial of the episodes going: for every seed the rows order[s, :chunks * CHUNK]
    (the going ones first), CHUNK at a time. Episode state stays in place, one row per
    episode: obs [N, ...] of every sample (row r is sample min(r, N - 1); rows >= N are
    padding, never going), memory/tried [S, W, A], carry [S, W, ...] (donated: updated in
    place), order [S, W] int32, W a multiple of CHUNK. -> (actions [S, W] int32 (0 where not
    selected), carry)."""
    n = jax.tree_util.tree_leaves(obs)[0].shape[0]
    put = dict(mode="promise_in_bounds", unique_indices=True)  # order[s] is a permutation

    def seed(s, acts_carry):
        # one seed's params sliced here, outside the chunk loop: sliced inside it, XLA fuses
        # the slice into the head's convolutions, which then run far slower (docs/speed.md)
        p = jax.tree_util.tree_map(lambda x: x[s], params) if per_seed else params

        def chunk(k, acts_carry):
            acts, cs = acts_carry
            rows = jax.lax.dynamic_slice_in_dim(order[s], k * CHUNK, CHUNK)
            o = jax.tree_util.tree_map(lambda x: x[jnp.minimum(rows, n - 1)], obs)
            ck = jax.tree_util.tree_map(lambda x: x[s, rows], cs)
            a, ck = jax.vmap(lambda *e: policy.select(p, *e, None))(o, memory[s, rows], tried[s, rows], ck)
            cs = jax.tree_util.tree_map(lambda x, v: x.at[s, rows].set(v, **put), cs, ck)
            return acts.at[s, rows].set(a.astype(jnp.int32), **put), cs

        return jax.lax.fori_loop(0, chunks, chunk, acts_carry)

    return jax.lax.fori_loop(0, order.shape[0], seed, (jnp.zeros(order.shape, jnp.int32), carry))


@functools.partial(jax.jit, static_argnames="spec", donate_argnames=("memory", "tried"))
def _check(spec: EpisodeSpec, assess, going, memory, tried, actions):
    """Check actions [S, W] of rows [S, W] (row r is sample min(r, N - 1)); the episodes
    going on (``going`` and failed) have the failure recorded, in place, and come first in
    the new order (stable). -> passed [S, W] bool, cost [S, W] float32, order [S, W] int32,
    memory, tried."""
    n = jax.tree_util.tree_leaves(assess)[0].shape[0]
    rows = jnp.minimum(jnp.arange(actions.shape[1]), n - 1)
    data = jax.tree_util.tree_map(lambda x: x[rows], assess)
    passed, cost = jax.vmap(jax.vmap(spec.assess), in_axes=(None, 0))(data, actions)
    passed = passed.astype(bool)
    fail = lambda m, t, a: update_memory(spec, m, t, a, jnp.bool_(True), jnp.bool_(False))  # noqa: E731
    memory, tried = jax.vmap(jax.vmap(fail))(memory, tried, actions)
    order = jnp.argsort(~(going & ~passed), axis=1, stable=True).astype(jnp.int32)
    return passed, cost.astype(jnp.float32), order, memory, tried


@functools.partial(jax.jit, static_argnames=("kind", "seeds", "width"))
def _first_memory(kind: str, prior, seeds: int, width: int):
    """m_0 [S, W, A] of rows 0..W-1 (row r: sample min(r, N - 1)) from the priors [N, A]."""
    rows = jnp.minimum(jnp.arange(width), prior.shape[0] - 1)
    m = jax.vmap(lambda p: init_memory(kind, p))(prior[rows])
    return jnp.broadcast_to(m, (seeds, *m.shape))


def compacted_rollouts(spec: EpisodeSpec, method: Any, samples: dict) -> dict:
    """One deterministic closed-loop `fapl_jax.evaluation.Method` on every sample, trial by
    trial on the going episodes. -> ``{"passed", "trials", "cost"}`` [S, N] and
    ``"actions"`` [S, N, T] (-1 after the episode ended), as the one-pass rollout's."""
    n, s, t_max = jax.tree_util.tree_leaves(samples)[0].shape[0], method.num_seeds, spec.max_trials
    out = {"passed": np.zeros((s, n), bool), "trials": np.full((s, n), t_max, np.int32),
           "cost": np.full((s, n), np.inf, np.float32),
           "actions": np.full((s, n, t_max), -1, np.int32)}
    width = -(-n // CHUNK) * CHUNK
    going = np.broadcast_to(np.arange(width) < n, (s, width))  # False: padding or ended
    order = jnp.broadcast_to(jnp.arange(width, dtype=jnp.int32), (s, width))
    memory = _first_memory(spec.memory, samples["obs"]["prior"], s, width)
    tried = jnp.zeros(memory.shape, bool)
    carry = jax.tree_util.tree_map(lambda x: jnp.array(jnp.broadcast_to(x, (s, width, *x.shape))),
                                   method.policy.init_carry())
    for t in range(t_max):
        chunks = -(-int(going.sum(1).max()) // CHUNK)
        actions, carry = _select(method.policy, method.per_seed, method.params, samples["obs"],
                                 order, memory, tried, carry, chunks)
        passed, cost, order, memory, tried = _check(spec, samples["assess"], going, memory, tried,
                                                    actions)
        passed, actions = np.asarray(passed), np.asarray(actions)
        seed, row = np.nonzero(going[:, :n])
        hit = passed[seed, row]
        out["actions"][seed, row, t] = actions[seed, row]
        out["passed"][seed[hit], row[hit]] = True
        out["trials"][seed[hit], row[hit]] = t + 1
        out["cost"][seed[hit], row[hit]] = np.asarray(cost)[seed[hit], row[hit]]
        going = going & ~passed
        if not going.any():
            break
    return out
