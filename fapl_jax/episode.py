"""Functional episodes: ``reset``/``step`` over one sample and a ``lax.scan`` rollout.

One episode = up to T trials on one invariant observation. Every function acts on a single
sample; ``jax.vmap`` batches samples (and seeds) from the outside.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from fapl_jax.memory import init_memory, record_failure
from fapl_jax.spec import EpisodeSpec

Array = jax.Array


@struct.dataclass
class EpisodeState:
    """State of one episode.

    memory [A] float32, tried [A] bool, t [] int32 (trials used), done [] bool,
    passed [] bool, cost [] float32 (cost of the passing trial, inf while none),
    carry: the policy's recurrent state (any pytree; ``()`` for stateless policies).
    """

    memory: Array
    tried: Array
    t: Array
    done: Array
    passed: Array
    cost: Array
    carry: Any


class StepRecord(NamedTuple):
    """What one trial did. All fields are [] per step ([T] after a rollout)."""

    action: Array  # int32
    live: Array  # bool: the trial was taken (episode not done before it)
    passed: Array  # bool: the trial was taken and passed
    reward: Array  # float32, 0 where not live
    cost: Array  # float32, the table/formula cost of the action (inf if failed)


class Policy(NamedTuple):
    """``select(params, obs, memory, tried, carry, key) -> (action, carry)`` and ``init_carry()``.

    ``select`` must never return an action with ``tried[action]`` set while an untried action
    remains; the first trial is the one where ``tried`` is all False. A policy that never
    reads ``key`` sets ``stochastic=False``: rollouts then skip generating per-trial keys
    (threefry on CPU costs more than a table episode itself).
    """

    select: Callable[..., tuple[Array, Any]]
    init_carry: Callable[[], Any]
    stochastic: bool = True


def _trial_keys(policy: Policy, key: Array, num: int) -> Array:
    """``num`` keys from ``key``, or copies of it when the policy ignores keys."""
    if policy.stochastic:
        return jax.random.split(key, num)
    return jnp.broadcast_to(key, (num, *key.shape))


def reset(spec: EpisodeSpec, obs: dict, carry: Any) -> EpisodeState:
    """Initial state for one sample; obs["prior"] is pi0's logits [A]."""
    a = spec.num_actions
    return EpisodeState(
        memory=init_memory(spec.memory, obs["prior"]),
        tried=jnp.zeros((a,), bool),
        t=jnp.zeros((), jnp.int32),
        done=jnp.zeros((), bool),
        passed=jnp.zeros((), bool),
        cost=jnp.full((), jnp.inf, jnp.float32),
        carry=carry,
    )


def update_memory(spec: EpisodeSpec, memory: Array, tried: Array, action: Array, live: Array,
                  passed: Array) -> tuple[Array, Array]:
    """The memory/tried update of one trial (shared by ``step`` and ``replay_memory``).

    memory [A] float, tried [A] bool; action [] int; live, passed [] bool.
    """
    failed = live & ~passed
    memory = record_failure(spec.memory, memory, spec.footprint(action) & failed)
    return memory, tried | (live & (jnp.arange(spec.num_actions) == action))


def step(spec: EpisodeSpec, assess_data: Any, state: EpisodeState, action: Array,
         carry: Any) -> tuple[EpisodeState, StepRecord]:
    """Assess ``action`` and update the state; a no-op (live=False) once the episode is done."""
    live = ~state.done
    passed, cost = spec.assess(assess_data, action)
    passed = passed & live
    memory, tried = update_memory(spec, state.memory, state.tried, action, live, passed)
    t = state.t + live.astype(jnp.int32)
    new_state = EpisodeState(
        memory=memory,
        tried=tried,
        t=t,
        done=state.done | passed | (t >= spec.max_trials),
        passed=state.passed | passed,
        cost=jnp.where(passed, cost.astype(jnp.float32), state.cost),
        carry=jax.tree_util.tree_map(lambda new, old: jnp.where(live, new, old), carry,
                                     state.carry),
    )
    reward = jnp.where(live, spec.reward(passed, cost), 0.0).astype(jnp.float32)
    return new_state, StepRecord(action.astype(jnp.int32), live, passed, reward,
                                 cost.astype(jnp.float32))


def rollout(spec: EpisodeSpec, policy: Policy, params: Any, sample: dict,
            key: Array) -> tuple[EpisodeState, StepRecord]:
    """Run one episode of T trials with done masking.

    Args:
      sample: ``{"obs": ..., "assess": ...}`` for one sample (no leading axis).
    Returns:
      the final EpisodeState and a StepRecord with fields of shape [T].
    """
    obs = sample["obs"]
    state = reset(spec, obs, policy.init_carry())

    def body(state, key):
        action, carry = policy.select(params, obs, state.memory, state.tried, state.carry, key)
        return step(spec, sample["assess"], state, action, carry)

    return jax.lax.scan(body, state, _trial_keys(policy, key, spec.max_trials))


def batch_rollout(spec: EpisodeSpec, policy: Policy, params: Any, samples: dict,
                  key: Array) -> tuple[EpisodeState, StepRecord]:
    """``rollout`` vmapped over samples [N, ...]; one key per sample is split from ``key``."""
    n = jax.tree_util.tree_leaves(samples)[0].shape[0]
    keys = _trial_keys(policy, key, n)
    return jax.vmap(lambda s, k: rollout(spec, policy, params, s, k))(samples, keys)


def replay_memory(spec: EpisodeSpec, sample: dict, actions: Array,
                  live: Array) -> tuple[Array, Array]:
    """Rebuild the memory/tried inputs each trial saw, from a stored episode's actions.

    Episode-level replay stores only actions (memories for a 128x128 action set would not fit);
    this replays the deterministic memory update. actions, live: [T].
    Returns memories [T+1, A] and tried [T+1, A] (index t = before trial t; T = after the end).
    """
    m0 = init_memory(spec.memory, sample["obs"]["prior"])
    tried0 = jnp.zeros((spec.num_actions,), bool)

    def body(carry, inp):
        memory, tried = carry
        action, is_live = inp
        passed, _ = spec.assess(sample["assess"], action)
        memory, tried = update_memory(spec, memory, tried, action, is_live, passed)
        return (memory, tried), (memory, tried)

    _, (mems, trieds) = jax.lax.scan(body, (m0, tried0), (actions, live))
    return (jnp.concatenate([m0[None], mems]), jnp.concatenate([tried0[None], trieds]))
