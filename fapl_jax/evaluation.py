"""Batched evaluation of several policies in one jitted pass, and their metrics."""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from fapl_jax import policies, sharding
from fapl_jax.episode import Policy, rollout
from fapl_jax.metrics import summarize
from fapl_jax.spec import EpisodeSpec


class Method(NamedTuple):
    """A policy to evaluate. ``params`` has a leading seed axis [S] when ``per_seed``;
    otherwise it is shared and ``num_seeds`` evaluation keys give the spread (RE, LPRE)."""

    policy: Policy
    params: Any
    per_seed: bool
    num_seeds: int


def baseline_methods(eval_seeds: int) -> dict[str, Method]:
    """The paper's hand-made baselines: RE and LPRE (``eval_seeds`` evaluation keys) and SP."""
    return {"RE": Method(policies.random_exploration(), None, False, eval_seeds),
            "LPRE": Method(policies.learned_then_random(), None, False, eval_seeds),
            "SP": Method(policies.sorting_policy(), None, False, 1)}


def head_method(qf, params: Any) -> Method:
    """The greedy policy of a trained Q-function; params [S, ...], one evaluation per seed."""
    return Method(policies.greedy_policy(qf), params, True,
                  int(jax.tree_util.tree_leaves(params)[0].shape[0]))


PAD_TO = 256  # samples are padded to a multiple of this (at most; see padded_size)
_COMPILED: dict = {}  # signature -> (jitted run_all, its policies), the last 8 compiled


def padded_size(n: int) -> int:
    """n rounded up to a multiple of PAD_TO, or for n < 8 * PAD_TO of an eighth of the largest
    power of two <= n (at least 8): sets of similar size share a compile, and padding costs at
    most 1/8 of the work (130 localization samples: 144, not 256)."""
    step = min(PAD_TO, max(8, (1 << (max(n, 1).bit_length() - 1)) // 8))
    return -(-n // step) * step


def _compiled_run_all(spec: EpisodeSpec, methods: dict[str, Method]):
    """jit(run_all) for these methods, reused while the same policy objects come back (e.g.
    the sequences of one localization k); holds the policies so their ids stay theirs."""
    sig = (spec, tuple((n, id(m.policy), m.per_seed, m.num_seeds) for n, m in sorted(methods.items())))
    if sig in _COMPILED:
        return _COMPILED[sig][0]
    policies = {n: methods[n] for n in sorted(methods)}

    def run_all(params_by_name, samples, keys_by_name):
        out = {}
        for name, m in policies.items():
            def one_seed(p, keys, m=m):
                return jax.vmap(lambda s, k: rollout(spec, m.policy, p, s, k))(samples, keys)

            final, rec = jax.vmap(one_seed, in_axes=(0 if m.per_seed else None, 0))(
                params_by_name[name], keys_by_name[name])
            out[name] = {"passed": final.passed, "trials": final.t, "cost": final.cost,
                         "actions": jnp.where(rec.live, rec.action, -1)}
        return out

    if len(_COMPILED) >= 8:  # several specs or method sets alternate (tasks.speedups)
        _COMPILED.pop(next(iter(_COMPILED)))
    _COMPILED[sig] = (jax.jit(run_all), policies)
    return _COMPILED[sig][0]


def method_keys(methods: dict[str, Method], key: jax.Array, n: int) -> dict:
    """``batch_rollout``'s sample keys [S, n] per method: per method a key, per seed a key."""
    names = sorted(methods)
    split = lambda k, s: jax.vmap(lambda sk: jax.random.split(sk, n))(jax.random.split(k, s))  # noqa: E731
    return {m: split(k, methods[m].num_seeds) for m, k in zip(names, jax.random.split(key, len(names)))}


def run_with_keys(spec: EpisodeSpec, methods: dict[str, Method], samples: dict, keys: dict,
                  size: int | None = None) -> dict[str, dict]:
    """`run_methods` with the sample keys given ([S, n] per method), the n samples padded
    (wrapping around) to ``size`` (default `padded_size`) and the padding cut off again."""
    n = jax.tree_util.tree_leaves(samples)[0].shape[0]
    size = padded_size(n) if size is None else size
    wrap = np.arange(size) % n
    padded = jax.tree_util.tree_map(lambda x: jnp.asarray(x)[wrap], samples)
    keys = {name: k[:, wrap] for name, k in keys.items()}
    mesh = sharding.mesh_for(size)  # the (padded) sample axis over the devices
    padded, keys = sharding.shard(padded, mesh), sharding.shard(keys, mesh, axis=1)
    out = _compiled_run_all(spec, methods)({m: methods[m].params for m in keys}, padded, keys)
    return jax.tree_util.tree_map(lambda x: np.asarray(x)[:, :n], out)


def run_methods(spec: EpisodeSpec, methods: dict[str, Method], samples: dict,
                key: jax.Array) -> dict[str, dict]:
    """Every method on every sample, vmapped over samples and seeds, in one jit (keys:
    `method_keys`). Per method ``{"passed", "trials", "cost"}`` [S, N], ``"actions"`` [S, N, T]."""
    n = jax.tree_util.tree_leaves(samples)[0].shape[0]
    return run_with_keys(spec, methods, samples, method_keys(methods, key, n))


def summarize_methods(rollouts: dict[str, dict], key: jax.Array) -> dict[str, dict]:
    """Metrics with bootstrap intervals for each method's rollouts (see ``run_methods``); every
    method resampled with the same sample indices (one key): differences are paired."""
    return {name: summarize(r["passed"], r["trials"], r["cost"], key)
            for name, r in sorted(rollouts.items())}
