"""Localization training costs: pi0 behaviour cloning per epoch, DQN seconds per update per head.

    python benchmarks/localization_costs.py [--seed S] [--bc-steps 6] [--dqn-updates 6] [--narrow-reps 20]

Short measurement runs on random inputs of the real shapes (128 x 128 maps, the default
NetConfig/Pi0Config/DQN config; costs do not depend on the values): ``--bc-steps`` Adam
steps of pi0 BC (batch 16) after a warm-up pass, scaled to one epoch of the default data
(24 maps x 160 poses); ``--dqn-updates`` DQN updates of each FA head (k = 15, 1 seed) after
a compiling run; ``--narrow-reps`` calls of `task.NarrowDense` against nn.Dense on the
shapes of FMP-2's per-cell GRU (16 episodes x 128 x 128 cells, 9 -> 8 features; forward and
gradient), their ratio measured in this run. Wall and process CPU seconds (the machine may be shared: the load
average is printed). Last line JSON.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fapl_jax import dqn  # noqa: E402
from tasks.localization import data, pi0, task  # noqa: E402


def _timed(fn, count: int) -> tuple[float, float]:
    """(wall, process CPU) seconds per unit of one warm call of fn doing ``count`` units."""
    w, c = time.perf_counter(), time.process_time()
    jax.block_until_ready(fn())
    return (time.perf_counter() - w) / count, (time.process_time() - c) / count


def bc_seconds_per_step(key, steps: int) -> float:
    dcfg, ncfg, bcfg = data.DataConfig(), pi0.NetConfig(), pi0.Pi0Config()
    size, n = dcfg.size, steps * bcfg.batch_size
    k1, k2, k3 = jax.random.split(key, 3)
    maps = (jax.random.uniform(k1, (4, size, size)) < 0.3).astype(jnp.float32)
    scans = (jax.random.uniform(k2, (n, size, size)) < 0.05).astype(jnp.uint8)
    poses = jax.random.randint(k3, (n, 2), 0, size)
    map_index = jnp.arange(n) % 4
    train = pi0.make_bc_train(ncfg, dataclasses.replace(bcfg, epochs=1), size, n)
    jax.block_until_ready(train(key, maps, map_index, poses, scans))  # compile
    return _timed(lambda: train(key, maps, map_index, poses, scans), steps)


def dqn_seconds_per_update(key, method: str, updates: int) -> float:
    dcfg, ncfg = data.DataConfig(), pi0.NetConfig()
    size, n = dcfg.size, 256
    k1, k2, k3, k4 = jax.random.split(key, 4)
    feats = np.asarray(jax.random.uniform(k1, (n, size, size, ncfg.c1)), np.float16)
    logits = np.asarray(jax.random.normal(k2, (n, size * size)))
    poses = np.asarray(jax.random.randint(k3, (n, 2), 0, size))
    samples = task.make_samples(feats, logits, poses)
    spec = task.episode_spec(15, size)
    qf = task.fa_qfunction(method, size, ncfg.c1)
    obs0 = jax.tree_util.tree_map(lambda x: x[0], samples["obs"])
    head = pi0.init_pi0(k4, ncfg, size)["head"]
    cfg = dataclasses.replace(task.DEFAULT_DQN, num_updates=updates)
    run = jax.jit(jax.vmap(dqn.make_train(spec, qf, cfg, task.init_from_pi0(qf, obs0, head)),
                           in_axes=(0, None)))
    keys = jax.random.split(key, 1)
    jax.block_until_ready(run(keys, samples))  # compile
    return _timed(lambda: run(keys, samples), updates)


def narrow_dense_seconds(key, reps: int) -> dict[str, float]:
    """Seconds per forward + gradient of nn.Dense and `task.NarrowDense` (same parameters) on
    x [16 * 128 * 128, 9] -> 8, the shapes of one chunk of FMP-2's `task.CellGRU` gates."""
    import flax.linen as nn
    x = jax.random.normal(key, (16 * 128 * 128, 9))
    out = {}
    params = nn.Dense(8).init(key, x)
    for name, layer in (("dense", nn.Dense(8)), ("narrow", task.NarrowDense(8))):
        f = jax.jit(jax.value_and_grad(lambda p, x: jnp.tanh(layer.apply(p, x)).sum()))
        jax.block_until_ready(f(params, x))  # compile
        out[name] = _timed(lambda: [f(params, x) for _ in range(reps)][-1], reps)[0]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--bc-steps", type=int, default=6)
    ap.add_argument("--dqn-updates", type=int, default=6)
    ap.add_argument("--methods", default=",".join(task.FA_METHODS))
    ap.add_argument("--narrow-reps", type=int, default=20)
    args = ap.parse_args()
    key = jax.random.PRNGKey(args.seed)
    res = {"load_avg_1min_at_start": os.getloadavg()[0], "cpus": os.cpu_count(),
           "xla_flags": os.environ.get("XLA_FLAGS", "")}
    dcfg, bcfg = data.DataConfig(), pi0.Pi0Config()
    steps_per_epoch = dcfg.pi0_maps * dcfg.pi0_poses_per_map // bcfg.batch_size
    if args.bc_steps > 0:
        s, c = bc_seconds_per_step(key, args.bc_steps)
        res.update(bc_seconds_per_step=s, bc_seconds_per_epoch=s * steps_per_epoch,
                   bc_cpu_seconds_per_epoch=c * steps_per_epoch, bc_steps_per_epoch=steps_per_epoch)
        print(f"pi0 BC: {s:.3f} s/step (batch {bcfg.batch_size}), {s * steps_per_epoch:.0f} "
              f"s/epoch ({steps_per_epoch} steps), {c * steps_per_epoch:.0f} CPU-s/epoch",
              flush=True)
    if args.dqn_updates > 0:
        for method in args.methods.split(","):
            s, c = dqn_seconds_per_update(key, method, args.dqn_updates)
            res[f"dqn_seconds_per_update_{method}"] = s
            res[f"dqn_cpu_seconds_per_update_{method}"] = c
            print(f"DQN {method} (k = 15, 1 seed): {s:.3f} s/update, {c:.3f} CPU-s/update",
                  flush=True)
    if args.narrow_reps > 0:
        t = narrow_dense_seconds(key, args.narrow_reps)
        res.update(narrow_dense_seconds=t, narrow_dense_speedup=t["dense"] / t["narrow"])
        print(f"FMP-2 GRU gates (forward + gradient, 16 episodes): nn.Dense {t['dense'] * 1e3:.1f} ms, "
              f"NarrowDense {t['narrow'] * 1e3:.1f} ms ({t['dense'] / t['narrow']:.1f}x)", flush=True)
    res["load_avg_1min_at_end"] = os.getloadavg()[0]
    print(json.dumps(res))


if __name__ == "__main__":
    main()
