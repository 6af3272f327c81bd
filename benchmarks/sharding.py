"""DQN seed-updates/s with the seeds laid out over 2 host devices vs 1 (fapl_jax.sharding).

    python benchmarks/sharding.py --seeds 4 --updates 200 --repeats 3 --seed 0

Each device count runs in its own process (``XLA_FLAGS=--xla_force_host_platform_device_count``):
the classification FMP-2 head with the task's DQN batch sizes on 450 synthetic 10-label
samples, all seeds vmapped in one jitted ``make_train`` (keys laid out by ``sharding.shard``,
samples by ``sharding.replicate``). The compile is timed apart; the rate is seeds * updates /
the median of ``--repeats`` runs. Host devices share the machine's cores, so the ratio
measures how well XLA runs the two halves side by side, not extra hardware.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def child(a) -> dict:
    sys.path.insert(0, ROOT)
    import jax
    import numpy as np

    from fapl_jax import dqn, sharding
    from tasks.classification import task

    rng = np.random.default_rng(a.seed)
    labels = rng.integers(0, 10, 450)
    samples = task.make_samples(rng.normal(size=(450, 10)).astype(np.float32) + 2 * np.eye(10)[labels], labels)
    cfg = dataclasses.replace(task.DEFAULT_DQN, num_updates=a.updates)
    run = dqn.make_train(task.episode_spec(10), task.fmp2(10), cfg)
    keys = jax.random.split(jax.random.PRNGKey(a.seed), a.seeds)
    mesh = sharding.mesh_for(a.seeds)
    keys, samples = sharding.shard(keys, mesh), sharding.replicate(samples, mesh)
    t0 = time.perf_counter()
    fn = jax.jit(jax.vmap(run, in_axes=(0, None))).lower(keys, samples).compile()
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(a.repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(keys, samples))
        times.append(time.perf_counter() - t0)
    run_s = float(np.median(times))
    return {"devices": len(jax.devices()), "mesh": 1 if mesh is None else mesh.size, "compile_s": compile_s,
            "run_s": run_s, "seed_updates_per_s": a.seeds * a.updates / run_s}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, default=4)
    p.add_argument("--updates", type=int, default=200)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.child:
        print(json.dumps(child(a)))
        return
    res = {}
    for d in (1, 2):
        env = dict(os.environ, JAX_PLATFORMS="cpu", XLA_FLAGS=f"--xla_force_host_platform_device_count={d}")
        r = subprocess.run([sys.executable, __file__, "--child", *sys.argv[1:]], env=env, capture_output=True,
                           text=True, timeout=3600)
        if r.returncode != 0:
            raise SystemExit(r.stderr[-2000:])
        res[d] = json.loads(r.stdout.strip().splitlines()[-1])
        print(f"{d} host device(s), mesh {res[d]['mesh']}: compile {res[d]['compile_s']:.1f} s, run "
              f"{res[d]['run_s']:.2f} s, {res[d]['seed_updates_per_s']:.0f} seed-updates/s")
    print(f"ratio 2 devices / 1 device: {res[2]['seed_updates_per_s'] / res[1]['seed_updates_per_s']:.2f}x "
          f"({a.seeds} seeds x {a.updates} updates; load average {os.getloadavg()[0]:.1f} on "
          f"{os.cpu_count()} cores, shared with other jobs)")


if __name__ == "__main__":
    main()
