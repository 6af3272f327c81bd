"""Speed tricks that a user-visible command needs, each with its measured saving.

- `run_methods_two_stage` (classification's `evaluate.py`, the ImageNet-scale path): the
  greedy heads' first trials on every sample, whole episodes only where those failed.
  50,000 x 1000 (`python benchmarks/imagenet.py --untrained --skip-train --baseline ...`,
  quiet, one process after the other in one run; two runs): 103.1 -> 80.5 and 108.7 -> 87.9 s
  wall, 193.8 -> 142.2 and 203.1 -> 155.4 CPU-s, results.json identical.
- `run_methods_compacted` (localization's `evaluate.py`): the greedy heads trial by trial on
  only the episodes still going, gathered into a batch of a few fixed sizes.
  MEASURED-LOCALIZATION
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from fapl_jax import evaluation
from fapl_jax.episode import update_memory
from fapl_jax.evaluation import Method
from fapl_jax.memory import init_memory
from fapl_jax.spec import EpisodeSpec

# Stage 1 runs this many trials (one: most episodes end there; `episode._select_failing`'s
# barrier keeps XLA from constant-folding that trial's all-False tried mask, 22 s of compile).
FIRST_TRIALS = 1
# Below this many samples the two extra compiles cost more than they save (measured on the
# localization sequences, 130 samples: +16% CPU-s for evaluate.py --task all).
MIN_SAMPLES = 2048


def _bucket(n: int) -> int:
    """The least of 8, 12, 16, 24, 32, 48, ... (2^k and 1.5 * 2^k) >= n: few sizes, few compiles."""
    b = 8
    while b < n:
        b = b * 3 // 2 if b & (b - 1) == 0 else b * 4 // 3
    return b


def _two_stage(spec: EpisodeSpec, methods: dict[str, Method], samples: dict, keys: dict) -> dict:
    """FIRST_TRIALS trials on every sample, then the whole episode on the samples that some
    method or seed has not passed by then (an episode does not depend on the other samples)."""
    size = evaluation.padded_size(jax.tree_util.tree_leaves(samples)[0].shape[0])
    first = evaluation.run_with_keys(dataclasses.replace(spec, max_trials=FIRST_TRIALS), methods,
                                     samples, keys, size)
    redo = np.flatnonzero(~np.all([r["passed"].all(0) for r in first.values()], 0))
    if _bucket(len(redo)) > size // 2:
        return evaluation.run_with_keys(spec, methods, samples, keys, size)
    out = {}
    for name, r in first.items():  # every early pass is final; the rest is overwritten below
        actions = np.full(r["actions"].shape[:2] + (spec.max_trials,), -1, np.int32)
        actions[..., :FIRST_TRIALS] = r["actions"]
        out[name] = dict({f: np.array(v) for f, v in r.items()}, actions=actions)
    if len(redo):
        sub = jax.tree_util.tree_map(lambda x: jnp.asarray(x)[redo], samples)
        again = evaluation.run_with_keys(spec, methods, sub, {m: k[:, redo] for m, k in keys.items()},
                                         _bucket(len(redo)))
        for name, r in again.items():
            for field, v in r.items():
                out[name][field][:, redo] = v
    return out


def run_methods_two_stage(spec: EpisodeSpec, methods: dict[str, Method], samples: dict,
                          key: jax.Array) -> dict[str, dict]:
    """`evaluation.run_methods`, the same arrays (tested), with the deterministic closed-loop
    policies (greedy heads: no ``plan``, not stochastic) in two stages from MIN_SAMPLES samples
    on: the one-pass rollout computes every trial of every episode and drops those after a
    pass, which at ImageNet's ~80% top-2 is most of a GRU head's work."""
    n = jax.tree_util.tree_leaves(samples)[0].shape[0]
    keys = evaluation.method_keys(methods, key, n)
    staged = _closed_loop(methods)
    if evaluation.padded_size(n) < MIN_SAMPLES or spec.max_trials <= FIRST_TRIALS or not staged:
        return evaluation.run_with_keys(spec, methods, samples, keys)
    rest = [m for m in sorted(methods) if m not in staged]
    out = _two_stage(spec, {m: methods[m] for m in staged}, samples, {m: keys[m] for m in staged})
    if rest:
        out.update(evaluation.run_with_keys(spec, {m: methods[m] for m in rest}, samples,
                                            {m: keys[m] for m in rest}))
    return {m: out[m] for m in sorted(methods)}


def _closed_loop(methods: dict[str, Method]) -> list[str]:
    """The deterministic closed-loop methods (no ``plan``, not stochastic), sorted."""
    return [m for m in sorted(methods)
            if methods[m].policy.plan is None and not methods[m].policy.stochastic]


@functools.partial(jax.jit, static_argnames=("policy", "per_seed"))
def _select(policy, per_seed: bool, params, obs: dict, idx, memory, tried, carry):
    """One trial of B episodes per seed: obs [N, ...] of every sample, idx [S, B] int32 (the
    sample of each episode), memory/tried [S, B, A], carry [S, B, ...]. The spec is not an
    argument, so one compile serves every k of a task. -> (actions [S, B] int32, carry)."""

    def per_seed_batch(p, i, m, tr, c):
        o = jax.tree_util.tree_map(lambda x: x[i], obs)
        return jax.vmap(lambda *a: policy.select(p, *a, None))(o, m, tr, c)

    return jax.vmap(per_seed_batch, in_axes=(0 if per_seed else None, 0, 0, 0, 0))(
        params, idx, memory, tried, carry)


@functools.partial(jax.jit, static_argnames="spec")
def _check_and_fail(spec: EpisodeSpec, assess, idx, memory, tried, actions):
    """Check actions [S, B] and record each as failed (only the failed episodes go on)
    -> passed [S, B] bool, cost [S, B] float32, memory, tried."""
    data = jax.tree_util.tree_map(lambda x: x[idx], assess)
    passed, cost = jax.vmap(jax.vmap(spec.assess))(data, actions)
    fail = lambda m, t, a: update_memory(spec, m, t, a, jnp.bool_(True), jnp.bool_(False))  # noqa: E731
    memory, tried = jax.vmap(jax.vmap(fail))(memory, tried, actions)
    return passed.astype(bool), cost.astype(jnp.float32), memory, tried


@functools.partial(jax.jit, static_argnames="kind")
def _first_memory(kind: str, prior, idx):
    """m_0 [S, B, A] of the samples idx [S, B] from their priors [N, A]."""
    return jax.vmap(jax.vmap(lambda p: init_memory(kind, p)))(prior[idx])


def _compacted(spec: EpisodeSpec, m: Method, samples: dict) -> dict:
    """One closed-loop method trial by trial on the episodes still going ([S, B] per trial,
    B = `_bucket` of the most any seed has left); the arrays of `evaluation.run_methods`."""
    n, s, t_max = jax.tree_util.tree_leaves(samples)[0].shape[0], m.num_seeds, spec.max_trials
    out = {"passed": np.zeros((s, n), bool), "trials": np.full((s, n), t_max, np.int32),
           "cost": np.full((s, n), np.inf, np.float32),
           "actions": np.full((s, n, t_max), -1, np.int32)}
    size = evaluation.padded_size(n)
    idx = np.broadcast_to(np.arange(size) % n, (s, size))
    going = np.broadcast_to(np.arange(size) < n, (s, size))  # False: padding or ended
    memory = np.asarray(_first_memory(spec.memory, samples["obs"]["prior"], idx))
    tried = np.zeros(memory.shape, bool)
    carry = jax.tree_util.tree_map(lambda x: np.broadcast_to(x, (s, size, *x.shape)),
                                   m.policy.init_carry())
    for t in range(t_max):
        actions, carry = _select(m.policy, m.per_seed, m.params, samples["obs"], idx, memory,
                                 tried, carry)
        passed, cost, memory, tried = _check_and_fail(spec, samples["assess"], idx, memory,
                                                      tried, actions)
        passed, seed, slot = np.asarray(passed), *np.nonzero(going)
        row, hit = idx[seed, slot], passed[seed, slot]
        out["actions"][seed, row, t] = np.asarray(actions)[seed, slot]
        out["passed"][seed[hit], row[hit]] = True
        out["trials"][seed[hit], row[hit]] = t + 1
        out["cost"][seed[hit], row[hit]] = np.asarray(cost)[seed[hit], slot[hit]]
        going = going & ~passed
        left = going.sum(1)
        if t + 1 == t_max or not left.any():
            break
        width = min(size, _bucket(int(left.max())))
        pos = np.argsort(~going, axis=1, kind="stable")[:, :width]  # the going first, in order
        take = lambda x: np.asarray(x)[np.arange(s)[:, None], pos]  # noqa: E731 (no compiles)
        memory, tried, carry = jax.tree_util.tree_map(take, (memory, tried, carry))
        idx, going = np.take_along_axis(idx, pos, 1), np.arange(width) < left[:, None]
    return out


def run_methods_compacted(spec: EpisodeSpec, methods: dict[str, Method], samples: dict,
                          key: jax.Array) -> dict[str, dict]:
    """`evaluation.run_methods`, the same arrays (tested), with the deterministic closed-loop
    policies that have params (greedy heads) run by `_compacted`: a head's forward pass then
    runs only for the trials an episode takes (localization's heads pass at the first trial
    on most samples), and one compile per batch width serves every k and sequence. The rest
    (cheap: plans, SP-k) keep their single pass."""
    n = jax.tree_util.tree_leaves(samples)[0].shape[0]
    keys = evaluation.method_keys(methods, key, n)
    staged = [m for m in _closed_loop(methods) if methods[m].params is not None]
    rest = [m for m in sorted(methods) if m not in staged]
    out = evaluation.run_with_keys(spec, {m: methods[m] for m in rest}, samples,
                                   {m: keys[m] for m in rest}) if rest else {}
    out.update({m: _compacted(spec, methods[m], samples) for m in staged})
    return {m: out[m] for m in sorted(methods)}
