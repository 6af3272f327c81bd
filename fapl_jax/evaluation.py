"""Batched evaluation of several policies, and their metrics.

`run_methods` evaluates every method on every sample by one of three strategies that give
the same arrays (tests assert it):

- ``"one_pass"`` (the reference): every method vmapped over samples and seeds in one jit;
  every trial of every episode is computed and those after a pass are masked.
- ``"two_stage"``: the deterministic closed-loop methods (greedy heads) run their first
  trial on every sample, then whole episodes on only the samples some seed failed; pays
  where most episodes pass at the first trial on many samples (classification at ImageNet
  scale). Below MIN_TWO_STAGE_SAMPLES samples it is the one pass.
- ``"compacted"``: the closed-loop methods with params trial by trial on only the episodes
  still going (`fapl_jax.compaction`); pays where a head's forward pass is costly and
  episodes end early (localization's 128 x 128 heads). With several devices it is the one
  pass, which shards the samples over them.

The rest (open-loop plans, stochastic baselines) always run in one pass.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from fapl_jax import policies, sharding
from fapl_jax.compaction import closed_loop, compacted_rollouts
from fapl_jax.deprecation import moved_names
from fapl_jax.episode import Policy, rollout
from fapl_jax.metrics import summarize
from fapl_jax.spec import EpisodeSpec

__all__ = ["Method", "STRATEGIES", "PAD_TO", "MIN_TWO_STAGE_SAMPLES", "baseline_methods",
           "head_method", "padded_size", "method_keys", "run_with_keys", "run_methods",
           "summarize_methods"]

# what left this module for tasks/commands/report.py in 0.1.0: warning aliases for a release
__getattr__ = moved_names(__name__, {"results_document": "tasks.commands.report",
                                     "format_table": "tasks.commands.report"})

STRATEGIES = ("one_pass", "two_stage", "compacted")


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


def padded_size(n: int) -> int:
    """n rounded up to a multiple of PAD_TO, or for n < 8 * PAD_TO of an eighth of the largest
    power of two <= n (at least 8): sets of similar size share a compile, and padding costs at
    most 1/8 of the work (130 localization samples: 144, not 256)."""
    step = min(PAD_TO, max(8, (1 << (max(n, 1).bit_length() - 1)) // 8))
    return -(-n // step) * step


def _compiled_run_all(spec: EpisodeSpec, methods: dict[str, Method]):
    """jit(run_all) for these methods, reused while the same policies come back (e.g. the
    sequences of one localization k): memoized on the policies, not on their params."""
    return _jitted_run_all(spec, tuple((n, m.policy, m.per_seed, m.num_seeds)
                                       for n, m in sorted(methods.items())))


@functools.lru_cache(maxsize=8)  # several specs or method sets alternate (the strategies)
def _jitted_run_all(spec: EpisodeSpec, signature: tuple):
    """jit of every (name, policy, per_seed, num_seeds) of ``signature`` on every sample."""

    def run_all(params_by_name, samples, keys_by_name):
        out = {}
        for name, policy, per_seed, _ in signature:
            def one_seed(p, keys, policy=policy):
                return jax.vmap(lambda s, k: rollout(spec, policy, p, s, k))(samples, keys)

            final, rec = jax.vmap(one_seed, in_axes=(0 if per_seed else None, 0))(
                params_by_name[name], keys_by_name[name])
            out[name] = {"passed": final.passed, "trials": final.t, "cost": final.cost,
                         "actions": jnp.where(rec.live, rec.action, -1)}
        return out

    return jax.jit(run_all)


def method_keys(methods: dict[str, Method], key: jax.Array, n: int,
                key_names: Sequence[str] | None = None) -> dict:
    """``batch_rollout``'s sample keys [S, n] per method: per method a key, per seed a key.

    ``key`` is split over the sorted ``key_names`` (default: the methods given): a task that
    passes its full method list gives each method the same draws whichever subset it
    evaluates (a run folder without some heads), so RE and LPRE pair across such runs."""
    names = sorted(set(key_names or ()) | set(methods))
    split = lambda k, s: jax.vmap(lambda sk: jax.random.split(sk, n))(jax.random.split(k, s))  # noqa: E731
    return {m: split(k, methods[m].num_seeds)
            for m, k in zip(names, jax.random.split(key, len(names))) if m in methods}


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
                key: jax.Array, strategy: str = "one_pass",
                key_names: Sequence[str] | None = None) -> dict[str, dict]:
    """Every method on every sample (keys: `method_keys`, over ``key_names``) by ``strategy``,
    one of STRATEGIES (the module docstring says which pays where; all give the same arrays).
    Per method ``{"passed", "trials", "cost"}`` [S, N], ``"actions"`` [S, N, T]."""
    if strategy not in STRATEGIES:
        raise ValueError(f"strategy {strategy!r}: use one of {', '.join(STRATEGIES)}")
    n = jax.tree_util.tree_leaves(samples)[0].shape[0]
    keys = method_keys(methods, key, n, key_names)
    staged = closed_loop(methods)
    if strategy == "compacted":
        staged = [m for m in staged if methods[m].params is not None]
        if len(jax.devices()) > 1:
            staged = []
    elif strategy == "two_stage" and (padded_size(n) < MIN_TWO_STAGE_SAMPLES
                                      or spec.max_trials <= FIRST_TRIALS):
        staged = []
    if strategy == "one_pass" or not staged:
        return run_with_keys(spec, methods, samples, keys)
    rest = [m for m in sorted(methods) if m not in staged]
    out = run_with_keys(spec, {m: methods[m] for m in rest}, samples,
                        {m: keys[m] for m in rest}) if rest else {}
    if strategy == "compacted":
        out.update({m: compacted_rollouts(spec, methods[m], samples) for m in staged})
    else:
        out.update(_two_stage(spec, {m: methods[m] for m in staged}, samples,
                              {m: keys[m] for m in staged}))
    return {m: out[m] for m in sorted(methods)}


# The two-stage strategy's first stage runs this many trials (one: most episodes end there;
# `episode._select_failing`'s barrier keeps XLA from constant-folding that trial's all-False
# tried mask, which compiled for many seconds).
FIRST_TRIALS = 1
# Below this many (padded) samples its two extra compiles cost more than they save.
MIN_TWO_STAGE_SAMPLES = 2048


def _bucket(n: int) -> int:
    """The least of 8, 12, 16, 24, 32, 48, ... (2^k and 1.5 * 2^k) >= n: few sizes, few compiles."""
    b = 8
    while b < n:
        b = b * 3 // 2 if b & (b - 1) == 0 else b * 4 // 3
    return b


def _two_stage(spec: EpisodeSpec, methods: dict[str, Method], samples: dict, keys: dict) -> dict:
    """FIRST_TRIALS trials on every sample, then the whole episode on the samples that some
    method or seed has not passed by then (an episode does not depend on the other samples)."""
    size = padded_size(jax.tree_util.tree_leaves(samples)[0].shape[0])
    first = run_with_keys(dataclasses.replace(spec, max_trials=FIRST_TRIALS), methods,
                          samples, keys, size)
    redo = np.flatnonzero(~np.all([r["passed"].all(0) for r in first.values()], 0))
    if _bucket(len(redo)) > size // 2:
        return run_with_keys(spec, methods, samples, keys, size)
    out = {}
    for name, r in first.items():  # every early pass is final; the rest is overwritten below
        actions = np.full(r["actions"].shape[:2] + (spec.max_trials,), -1, np.int32)
        actions[..., :FIRST_TRIALS] = r["actions"]
        out[name] = dict({f: np.array(v) for f, v in r.items()}, actions=actions)
    if len(redo):
        sub = jax.tree_util.tree_map(lambda x: jnp.asarray(x)[redo], samples)
        again = run_with_keys(spec, methods, sub, {m: k[:, redo] for m, k in keys.items()},
                              _bucket(len(redo)))
        for name, r in again.items():
            for field, v in r.items():
                out[name][field][:, redo] = v
    return out


def summarize_methods(rollouts: dict[str, dict], key: jax.Array) -> dict[str, dict]:
    """Metrics with bootstrap intervals for each method's rollouts (see ``run_methods``); every
    method resampled with the same sample indices (one key): differences are paired."""
    return {name: summarize(r["passed"], r["trials"], r["cost"], key)
            for name, r in sorted(rollouts.items())}
