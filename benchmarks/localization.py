"""Localization throughput: vectorized evaluation (episodes/s per policy) and training times.

    python benchmarks/localization.py [--checkpoints data/localization] [--k all] [--repeats 3]

Evaluation: each policy's ``jit(vmap(lax.scan))`` rollout over all test samples of S-1..S-3
(128 x 128 maps, A = 16384, T = 5, E_o(o) cached), timed after a warm-up call, best of
``--repeats``. Training: the seconds recorded in the checkpoint folder's manifests (pi0
behaviour cloning, and the DQN of each FA head per k). The machine may be shared (wall time).
The last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fapl_jax.episode import batch_rollout  # noqa: E402
from fapl_jax.errors import UserError  # noqa: E402
from tasks.localization import cli, presets, pretrain, task  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    p.add_argument("--checkpoints", default=str(cli.SHIPPED))
    p.add_argument("--k", default="all")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    try:
        ckpt = Path(args.checkpoints)
        manifest = cli.load_run(ckpt)
        dcfg, ncfg, _ = presets.from_manifest(manifest["config"])
        params0, pi0_manifest = pretrain.load_pi0(ckpt / "pi0.msgpack", ncfg, dcfg.size)
        trained = sorted({cli._split_head(h)[0] for h in manifest["heads"]})
        ks = trained if args.k == "all" else cli.parse_ks(args.k, dcfg.size)
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    splits = cli.eval_splits(argparse.Namespace(dsom=None, checkpoints=args.checkpoints),
                             manifest, dcfg)
    merged = {k: np.concatenate([s[k] for s in splits.values()]) for k in ("poses", "scans")}
    merged["maps"] = np.concatenate([s["maps"] for s in splits.values()])
    merged["map_index"] = np.concatenate([s["map_index"] + i for i, s in enumerate(splits.values())])
    t0 = time.time()
    samples = cli._fa_samples(params0, ncfg, merged)
    enc_s = time.time() - t0
    n = len(merged["poses"])
    obs0 = jax.tree_util.tree_map(lambda x: x[0], samples["obs"])
    out = {"num_test_samples": n, "encode_seconds": round(enc_s, 2),
           "encode_samples_per_s": round(n / enc_s, 1), "eval_episodes_per_s": {},
           "train_seconds": {"pi0": manifest.get("pi0", {}).get("train_seconds")},
           "device": jax.devices()[0].device_kind}
    print(f"E_o(o) + pi0 for {n} test samples: {enc_s:.1f} s ({n / enc_s:.1f} samples/s)")
    for k in ks:
        spec = task.episode_spec(k, dcfg.size)
        methods = cli._methods_for_k(ckpt, manifest, k, dcfg.size, ncfg.c1, obs0, 1)
        rates = {}
        for name in cli.ORDER:
            if name not in methods:
                continue
            m = methods[name]
            params = (jax.tree_util.tree_map(lambda x: x[0], m.params) if m.per_seed
                      else m.params)
            run = jax.jit(lambda p, s, key, pol=m.policy: batch_rollout(spec, pol, p, s, key))
            jax.block_until_ready(run(params, samples, jax.random.PRNGKey(args.seed)))
            best = float("inf")
            for r in range(args.repeats):
                t = time.time()
                jax.block_until_ready(run(params, samples, jax.random.PRNGKey(r)))
                best = min(best, time.time() - t)
            rates[name] = round(n / best, 1)
            print(f"k={k} {name:<8} {n / best:9.1f} episodes/s  ({best * 1000:.0f} ms for {n})")
        out["eval_episodes_per_s"][str(k)] = rates
        out["train_seconds"][str(k)] = {h.split("/")[1]: v["train_seconds"]
                                        for h, v in manifest["heads"].items()
                                        if h.startswith(f"k{k}/")}
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
