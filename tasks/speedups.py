"""Speed tricks that a user-visible command needs, each with its measured saving.

- `run_methods_two_stage` (classification's `evaluate.py`, the ImageNet-scale path): the
  greedy heads' first trials on every sample, whole episodes only where those failed.
  50,000 x 1000 (`python benchmarks/imagenet.py --untrained --skip-train --baseline ...`,
  quiet, one process after the other in one run; two runs): 103.1 -> 80.5 and 108.7 -> 87.9 s
  wall, 193.8 -> 142.2 and 203.1 -> 155.4 CPU-s, results.json identical.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from fapl_jax import evaluation
from fapl_jax.evaluation import Method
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
    staged = [m for m in sorted(methods)
              if methods[m].policy.plan is None and not methods[m].policy.stochastic]
    if evaluation.padded_size(n) < MIN_SAMPLES or spec.max_trials <= FIRST_TRIALS or not staged:
        return evaluation.run_with_keys(spec, methods, samples, keys)
    rest = [m for m in sorted(methods) if m not in staged]
    out = _two_stage(spec, {m: methods[m] for m in staged}, samples, {m: keys[m] for m in staged})
    if rest:
        out.update(evaluation.run_with_keys(spec, {m: methods[m] for m in rest}, samples,
                                            {m: keys[m] for m in rest}))
    return {m: out[m] for m in sorted(methods)}
