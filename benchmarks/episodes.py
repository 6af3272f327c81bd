"""Episode-rollout and DQN throughput: vectorized JAX vs a plain per-episode Python loop.

    python benchmarks/episodes.py [--seed S] [--num-samples 100000] [--loop-episodes 3000]

A table task (N samples, 25 actions, T = 5, binary memory) is rolled out with SP and with a
GRU policy (FMP-2 with identity E_m/D, width 25): vectorized = jit(vmap(lax.scan)) in batches
of 4096 under ``lax.map``; the loop = the same episodes, one at a time, in Python/NumPy (the
GRU re-implemented in NumPy with the same parameters, and checked to choose the same actions).
Then DQN training updates/s for 1 seed and for 5 seeds vmapped. Steps = trials taken.
The last line printed is a JSON object.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from fapl_jax.dqn import DQNConfig, make_train
from fapl_jax.episode import batch_rollout
from fapl_jax.heads import FMP2, Identity, gru_zero_carry
from fapl_jax.policies import greedy_policy, q_from_module, sorting_policy
from fapl_jax.spec import EpisodeSpec

A, T, BATCH = 25, 5, 4096


def make_table(key, n: int) -> dict:
    """Random pi0 logits [n, A] and a pass table correlated with them (about 20% pass)."""
    k1, k2 = jax.random.split(key)
    logits = jax.random.normal(k1, (n, A))
    passed = jax.random.uniform(k2, (n, A)) < jax.nn.sigmoid(logits - 1.5)
    cost = jnp.where(passed, 1.0 + jax.random.uniform(k2, (n, A)), jnp.inf)
    return {"obs": {"prior": logits, "features": jnp.ones((n, A))},
            "assess": {"passed": passed, "cost": cost}}


def vectorized_rollouts(spec, policy, params, samples, key):
    """Live trials per sample [N] for all N samples, in batches of BATCH under lax.map."""
    n = samples["obs"]["prior"].shape[0]
    pad = (-n) % BATCH
    idx = jnp.arange(n + pad) % n  # wrap around to fill the last batch
    padded = jax.tree_util.tree_map(lambda x: x[idx], samples)
    batched = jax.tree_util.tree_map(lambda x: x.reshape(-1, BATCH, *x.shape[1:]), padded)
    keys = jax.random.split(key, batched["obs"]["prior"].shape[0])

    def one_batch(args):
        s, k = args
        final, rec = batch_rollout(spec, policy, params, s, k)
        return rec.live.sum(-1), jnp.where(rec.live, rec.action, -1)

    live, actions = jax.lax.map(one_batch, (batched, keys))
    return live.reshape(-1)[:n], actions.reshape(-1, T)[:n]


def np_gru(p, h, x):
    """flax.linen.GRUCell in NumPy (same parameter names and equations)."""
    sig = lambda v: 1.0 / (1.0 + np.exp(-v))
    dense = lambda name, v: v @ p[name]["kernel"] + p[name].get("bias", 0.0)
    r = sig(dense("ir", x) + dense("hr", h))
    z = sig(dense("iz", x) + dense("hz", h))
    n = np.tanh(dense("in", x) + r * dense("hn", h))
    return (1.0 - z) * n + z * h


def python_loop(samples, num: int, gru_params=None):
    """The same episodes one at a time in Python/NumPy. Returns (live trials, actions)."""
    prior = np.asarray(samples["obs"]["prior"])
    feats = np.asarray(samples["obs"]["features"])
    passed = np.asarray(samples["assess"]["passed"])
    p = None if gru_params is None else jax.tree_util.tree_map(np.asarray, gru_params["GRUCell_0"])
    live = np.zeros(num, np.int64)
    actions = np.full((num, T), -1)
    for i in range(num):
        memory, tried, h = np.ones(A, np.float32), np.zeros(A, bool), np.zeros(A, np.float32)
        for t in range(T):
            if p is None:
                scores = prior[i]
            else:
                h = np_gru(p, h, feats[i] if t == 0 else memory)
                scores = h
            a = int(np.argmax(np.where(tried, -np.inf, scores)))
            actions[i, t], tried[a] = a, True
            live[i] += 1
            if passed[i, a]:
                break
            memory[a] = 0.0
    return live, actions


def timed(fn, *args):
    jax.block_until_ready(fn(*args))  # compile
    start = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    return out, time.perf_counter() - start


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--num-samples", type=int, default=100_000)
    ap.add_argument("--loop-episodes", type=int, default=3000)
    ap.add_argument("--dqn-updates", type=int, default=300)
    args = ap.parse_args()
    k_table, k_init, k_roll, k_dqn = jax.random.split(jax.random.PRNGKey(args.seed), 4)
    spec = EpisodeSpec(num_actions=A, max_trials=T, memory="binary")
    samples = make_table(k_table, args.num_samples)
    module = FMP2(hidden=A, obs_encoder=Identity(), memory_encoder=Identity(), decoder=Identity())
    qf = q_from_module(module, gru_zero_carry(A))
    gru_params = qf.init(k_init, jax.tree_util.tree_map(lambda x: x[0], samples["obs"]))
    res = {}
    for name, policy, params in (("sp", sorting_policy(), None),
                                 ("gru", greedy_policy(qf), gru_params)):
        run = jax.jit(lambda s, k, policy=policy, params=params:
                      vectorized_rollouts(spec, policy, params, s, k))
        (live, actions), secs = timed(run, samples, k_roll)
        res[f"vectorized_{name}_steps_per_s"] = float(live.sum()) / secs
        sub = jax.tree_util.tree_map(lambda x: x[: args.loop_episodes], samples)
        start = time.perf_counter()
        loop_live, loop_actions = python_loop(sub, args.loop_episodes,
                                              None if name == "sp" else gru_params)
        res[f"python_loop_{name}_steps_per_s"] = float(loop_live.sum()) / (time.perf_counter()
                                                                           - start)
        same = np.asarray(actions[: args.loop_episodes]) == loop_actions
        res[f"{name}_loop_agrees_with_vectorized"] = float(same.mean())
        res[f"speedup_{name}"] = (res[f"vectorized_{name}_steps_per_s"]
                                  / res[f"python_loop_{name}_steps_per_s"])
        print(f"{name}: vectorized {res[f'vectorized_{name}_steps_per_s']:.3g} steps/s, "
              f"python loop {res[f'python_loop_{name}_steps_per_s']:.3g} steps/s, "
              f"speedup {res[f'speedup_{name}']:.0f}x, action agreement "
              f"{res[f'{name}_loop_agrees_with_vectorized']:.4f}")
    cfg = DQNConfig(num_updates=args.dqn_updates, episodes_per_update=64, batch_episodes=128,
                    buffer_episodes=8192, loss="l1", optimizer="sgd", learning_rate=1e-2)
    train = make_train(spec, qf, cfg)
    for seeds in (1, 5):
        run = jax.jit(jax.vmap(train, in_axes=(0, None)))
        _, secs = timed(run, jax.random.split(k_dqn, seeds), samples)
        res[f"dqn_updates_per_s_{seeds}seed" + ("s" if seeds > 1 else "")] = (
            seeds * cfg.num_updates / secs)
    print(f"DQN (FMP-2, batch 128 episodes): 1 seed {res['dqn_updates_per_s_1seed']:.0f} "
          f"updates/s, 5 seeds vmapped {res['dqn_updates_per_s_5seeds']:.0f} seed-updates/s")
    res.update(vectorized_steps_per_s=res["vectorized_sp_steps_per_s"],
               python_loop_steps_per_s=res["python_loop_sp_steps_per_s"],
               speedup=res["speedup_sp"], num_samples=args.num_samples, batch=BATCH)
    print(json.dumps(res))


if __name__ == "__main__":
    main()
