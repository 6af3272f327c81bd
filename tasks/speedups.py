"""Speed tricks that a user-visible command needs, each with its measured saving.

- `run_methods_two_stage` (classification's `evaluate.py`, the ImageNet-scale path): the
  greedy heads' first trials on every sample, whole episodes only where those failed.
  50,000 x 1000 (`python benchmarks/imagenet.py --untrained --skip-train --baseline ...`,
  quiet, one process after the other in one run; two runs): 103.1 -> 80.5 and 108.7 -> 87.9 s
  wall, 193.8 -> 142.2 and 203.1 -> 155.4 CPU-s, results.json identical.
- `run_methods_compacted` (localization's `evaluate.py`): the greedy heads trial by trial on
  only the episodes still going (FMP-1 takes 1.34 trials per episode of the 5 a one-pass
  rollout computes), CHUNK episodes at a time so that a 128 x 128 head's activations stay in
  cache, one compile per head for every k. `python benchmarks/evaluate_all.py --baseline
  CHECKOUT_OF_0745866` (quiet, one run after the other): `evaluate.py --task all` 247.8 ->
  64.5 s wall, 331 -> 100 CPU-s, peak RSS 3222 -> 1343 MiB, every results.json identical
  (that also counts `run_folder.param_template`, which took ~30 s of loading). Per k = 5
  sequence, after compiles: FMP-1 / FMP-1.5 / FMP-2 4.45 / 5.85 / 6.42 s in one pass, 1.81 /
  2.20 / 4.12 s compacted in one vmap, 0.76 / 1.05 / 1.62 s compacted 16 at a time in the
  fixed-width buffer here (0.56 / 0.77 / 1.48 s with a compile per batch width instead: 23
  compiles of 10.6 s in all).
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


# Episodes per step of `_select`'s loop: a 128 x 128 head's activations of 16 episodes stay
# in cache; one vmap over all of them ran 1.6-2.7x slower (measured, see the module docstring).
CHUNK = 16


def _closed_loop(methods: dict[str, Method]) -> list[str]:
    """The deterministic closed-loop methods (no ``plan``, not stochastic), sorted."""
    return [m for m in sorted(methods)
            if methods[m].policy.plan is None and not methods[m].policy.stochastic]


@functools.partial(jax.jit, static_argnames=("policy", "per_seed"))
def _select(policy, per_seed: bool, params, obs: dict, idx, memory, tried, carry, chunks):
    """One trial of the first ``chunks`` * CHUNK episodes of every seed (seed by seed, CHUNK
    at a time; the rest keep action 0 and their carry). obs [N, ...] of every sample, idx
    [S, W] int32 (each episode's sample), memory/tried [S, W, A], carry [S, W, ...], W a
    multiple of CHUNK. No spec and no width in it: one compile serves every k and trial.
    -> (actions [S, W] int32, carry)."""

    def one_seed(p, i, m, tr, c):
        split = lambda x: x.reshape(-1, CHUNK, *x.shape[1:])  # noqa: E731
        i, m, tr, c = jax.tree_util.tree_map(split, (i, m, tr, c))

        def chunk(k, acts_carry):
            acts, cs = acts_carry
            at = lambda x: jax.lax.dynamic_index_in_dim(x, k, keepdims=False)  # noqa: E731
            j, mk, tk, ck = jax.tree_util.tree_map(at, (i, m, tr, cs))
            o = jax.tree_util.tree_map(lambda x: x[j], obs)
            a, ck = jax.vmap(lambda *e: policy.select(p, *e, None))(o, mk, tk, ck)
            put = lambda x, v: jax.lax.dynamic_update_index_in_dim(x, v, k, 0)  # noqa: E731
            return put(acts, a.astype(jnp.int32)), jax.tree_util.tree_map(put, cs, ck)

        acts, c = jax.lax.fori_loop(0, chunks, chunk, (jnp.zeros(i.shape, jnp.int32), c))
        return jax.tree_util.tree_map(lambda x: x.reshape(-1, *x.shape[2:]), (acts, c))

    if per_seed:
        return jax.lax.map(lambda a: one_seed(*a), (params, idx, memory, tried, carry))
    return jax.lax.map(lambda a: one_seed(params, *a), (idx, memory, tried, carry))


@functools.partial(jax.jit, static_argnames="spec")
def _check_and_compact(spec: EpisodeSpec, assess, idx, going, memory, tried, carry, actions):
    """Check actions [S, W]; the episodes going on (``going`` and failed) have the failure
    recorded and move to the front of their seed's row, in order (``pos``).
    -> passed [S, W] bool, cost [S, W] float32, pos [S, W], and idx, memory, tried, carry
    gathered by pos."""
    data = jax.tree_util.tree_map(lambda x: x[idx], assess)
    passed, cost = jax.vmap(jax.vmap(spec.assess))(data, actions)
    passed = passed.astype(bool)
    fail = lambda m, t, a: update_memory(spec, m, t, a, jnp.bool_(True), jnp.bool_(False))  # noqa: E731
    memory, tried = jax.vmap(jax.vmap(fail))(memory, tried, actions)
    pos = jnp.argsort(~(going & ~passed), axis=1, stable=True)
    take = lambda x: jnp.take_along_axis(x, pos.reshape(pos.shape + (1,) * (x.ndim - 2)), 1)  # noqa: E731
    return (passed, cost.astype(jnp.float32), pos,
            *jax.tree_util.tree_map(take, (idx, memory, tried, carry)))


@functools.partial(jax.jit, static_argnames="kind")
def _first_memory(kind: str, prior, idx):
    """m_0 [S, W, A] of the samples idx [S, W] from their priors [N, A]."""
    return jax.vmap(jax.vmap(lambda p: init_memory(kind, p)))(prior[idx])


def _record(out: dict, t: int, going, idx, actions, passed, cost) -> None:
    """Write trial t of the going episodes (seed s, slot j is sample idx[s, j]) into out."""
    seed, slot = np.nonzero(going)
    row, hit = idx[seed, slot], passed[seed, slot]
    out["actions"][seed, row, t] = actions[seed, slot]
    out["passed"][seed[hit], row[hit]] = True
    out["trials"][seed[hit], row[hit]] = t + 1
    out["cost"][seed[hit], row[hit]] = cost[seed[hit], slot[hit]]


def _compacted(spec: EpisodeSpec, m: Method, samples: dict) -> dict:
    """One closed-loop method trial by trial, each trial on only the episodes still going
    (gathered to the front, CHUNK at a time); the arrays of `evaluation.run_methods`."""
    n, s, t_max = jax.tree_util.tree_leaves(samples)[0].shape[0], m.num_seeds, spec.max_trials
    out = {"passed": np.zeros((s, n), bool), "trials": np.full((s, n), t_max, np.int32),
           "cost": np.full((s, n), np.inf, np.float32),
           "actions": np.full((s, n, t_max), -1, np.int32)}
    width = -(-n // CHUNK) * CHUNK
    idx = np.broadcast_to(np.arange(width, dtype=np.int32) % n, (s, width))
    going = np.broadcast_to(np.arange(width) < n, (s, width))  # False: padding or ended
    memory = _first_memory(spec.memory, samples["obs"]["prior"], idx)
    tried = jnp.zeros(memory.shape, bool)
    carry = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (s, width, *x.shape)),
                                   m.policy.init_carry())
    on_device = idx
    for t in range(t_max):
        chunks = -(-int(going.sum(1).max()) // CHUNK)
        actions, carry = _select(m.policy, m.per_seed, m.params, samples["obs"], on_device,
                                 memory, tried, carry, chunks)
        passed, cost, pos, on_device, memory, tried, carry = _check_and_compact(
            spec, samples["assess"], on_device, going, memory, tried, carry, actions)
        passed = np.asarray(passed)
        _record(out, t, going, idx, np.asarray(actions), passed, np.asarray(cost))
        going = going & ~passed
        left = going.sum(1)
        if not left.any():
            break
        idx, going = np.take_along_axis(idx, np.asarray(pos), 1), np.arange(width) < left[:, None]
    return out


def run_methods_compacted(spec: EpisodeSpec, methods: dict[str, Method], samples: dict,
                          key: jax.Array) -> dict[str, dict]:
    """`evaluation.run_methods`, the same arrays (tested), with the deterministic closed-loop
    policies that have params (greedy heads) run by `_compacted`: a head's forward pass then
    runs only for the trials an episode takes (localization's heads pass at the first trial
    on most samples), and one compile per head serves every k, sequence and trial. The rest
    (cheap: plans, SP-k) keep their single pass. With several devices everything runs as
    `evaluation.run_methods`, whose one pass shards the samples over them (`fapl_jax.sharding`)."""
    if len(jax.devices()) > 1:
        return evaluation.run_methods(spec, methods, samples, key)
    n = jax.tree_util.tree_leaves(samples)[0].shape[0]
    keys = evaluation.method_keys(methods, key, n)
    staged = [m for m in _closed_loop(methods) if methods[m].params is not None]
    rest = [m for m in sorted(methods) if m not in staged]
    out = evaluation.run_with_keys(spec, {m: methods[m] for m in rest}, samples,
                                   {m: keys[m] for m in rest}) if rest else {}
    out.update({m: _compacted(spec, methods[m], samples) for m in staged})
    return {m: out[m] for m in sorted(methods)}
