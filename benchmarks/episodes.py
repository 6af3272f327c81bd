"""Episode throughput of the engine beside its real peers, in one run.

    python benchmarks/episodes.py [--seed S] [--cells 4194304] [--repeats 5] [--dqn-updates 300]

For A in {25, 1000, 16384} actions (N = cells / A samples, T = 5, binary memory, a random
pass table correlated with pi0's logits) and three policies:

  SP   the engine (``jit(batch_rollout)`` over all N at once); NumPy batched over samples
       (argmax over [N, A], gather, mask; T times); a fused lower bound (the fastest of
       ``lax.top_k`` once and T unrolled argmaxes, then the first passing one); the
       per-episode Python loop.
  RE   the engine; NumPy batched (a uniform rank in [0, A - t) per sample and trial, mapped
       to the untried action of that rank: O(T) per sample); the per-episode loop.
  GRU  FMP-2 (Dense E_o/E_m/D, a width-32 GRUCell): the engine; the same network in NumPy
       batched over samples; the per-episode loop.

Every peer is checked to take exactly the engine's live actions (RE's peers are fed the
engine's ranks for that check; their timed run draws its own with NumPy). Times are the
best of ``--repeats`` interleaved runs, both wall time and process CPU time (all threads;
on a shared machine the fair measure of work); steps = trials taken. Then DQN updates/s.
The last line printed is a JSON object with every rate and ratio.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout, as the others

from fapl_jax.dqn import DQNConfig, make_train  # noqa: E402
from fapl_jax.episode import batch_rollout  # noqa: E402
from fapl_jax.heads import FMP2, gru_zero_carry  # noqa: E402
from fapl_jax.policies import greedy_policy, q_from_module, random_exploration, trial_ranks  # noqa: E402
from fapl_jax.policies import sorting_policy  # noqa: E402
from fapl_jax.spec import EpisodeSpec  # noqa: E402

T, HIDDEN, ACTIONS = 5, 32, (25, 1000, 16384)


def make_table(key, n: int, a: int) -> dict:
    """Random pi0 logits [n, a], features [n, a] and a pass table correlated with the logits
    (about 5 passing actions per sample)."""
    k1, k2, k3 = jax.random.split(key, 3)
    logits = jax.random.normal(k1, (n, a))
    passed = jax.random.uniform(k2, (n, a)) < jax.nn.sigmoid(logits - 1.5 - np.log(a / 25))
    return {"obs": {"prior": logits, "features": jax.random.normal(k3, (n, a))},
            "assess": {"passed": passed, "cost": jnp.where(passed, 1.0, jnp.inf)}}


def gru_qf(a: int):
    module = FMP2(hidden=HIDDEN, obs_encoder=nn.Dense(HIDDEN), memory_encoder=nn.Dense(HIDDEN),
                  decoder=nn.Dense(a))
    return q_from_module(module, gru_zero_carry(HIDDEN))


def engine(spec, policy, params):
    """jit over all samples at once: (live trials [N], actions [N, T] with -1 where not live)."""

    @jax.jit
    def run(samples, key):
        _, rec = batch_rollout(spec, policy, params, samples, key)
        return rec.live.sum(-1), jnp.where(rec.live, rec.action, -1)

    return run


def engine_ranks(key, n: int, a: int) -> np.ndarray:
    """The uniform ranks [n, T] RE's engine draws (per-sample keys as batch_rollout splits)."""
    keys = jax.random.split(key, n)
    ranks = jax.vmap(lambda k: trial_ranks(k, T, a))(keys)
    return np.asarray(ranks)


# ------------------------------------------------------------------------------- peers

def _record(actions, trials, passed_now, done, t, a):
    actions[~done, t] = a[~done]
    trials[~done] += 1
    return done | passed_now


def numpy_sp(prior: np.ndarray, passed: np.ndarray):
    x = prior.copy()
    n = len(x)
    rows, done = np.arange(n), np.zeros(n, bool)
    trials, actions = np.zeros(n, np.int64), np.full((n, T), -1)
    for t in range(T):
        a = x.argmax(1)
        done = _record(actions, trials, passed[rows, a] & ~done, done, t, a)
        x[rows, a] = -np.inf
    return trials, actions


def numpy_re(passed: np.ndarray, ranks: np.ndarray | None, rng: np.random.Generator):
    """RE batched: rank r_t uniform in [0, A - t), stepped over the already chosen actions."""
    n, a_count = passed.shape
    rows, done = np.arange(n), np.zeros(n, bool)
    trials, actions = np.zeros(n, np.int64), np.full((n, T), -1)
    chosen = np.zeros((n, 0), np.int64)
    for t in range(T):
        r = ranks[:, t] if ranks is not None else rng.integers(0, a_count - t, n)
        a = r.astype(np.int64)
        for c in np.sort(chosen, 1).T:
            a = a + (c <= a)
        chosen = np.concatenate([chosen, a[:, None]], 1)
        done = _record(actions, trials, passed[rows, a] & ~done, done, t, a)
    return trials, actions


def _np_dense(p, x):
    return x @ p["kernel"] + p.get("bias", 0.0)


def np_gru(p, h, x):
    """flax.linen.GRUCell in NumPy (same parameter names and equations)."""
    sig = lambda v: 1.0 / (1.0 + np.exp(-v))
    r = sig(_np_dense(p["ir"], x) + _np_dense(p["hr"], h))
    z = sig(_np_dense(p["iz"], x) + _np_dense(p["hz"], h))
    n = np.tanh(_np_dense(p["in"], x) + r * _np_dense(p["hn"], h))
    return (1.0 - z) * n + z * h


def numpy_gru(params, prior, features, passed):
    """greedy FMP-2 batched over samples: GRU step, masked argmax with pi0 tie-break."""
    p = jax.tree_util.tree_map(np.asarray, params)
    n, a_count = prior.shape
    rows, done = np.arange(n), np.zeros(n, bool)
    trials, actions = np.zeros(n, np.int64), np.full((n, T), -1)
    memory, tried = np.ones((n, a_count), np.float32), np.zeros((n, a_count), bool)
    h = np.zeros((n, HIDDEN), np.float32)
    for t in range(T):
        e = _np_dense(p["obs_encoder"] if t == 0 else p["memory_encoder"],
                      features if t == 0 else memory)
        h = np_gru(p["GRUCell_0"], h, e)
        q = np.where(tried, -np.inf, _np_dense(p["decoder"], h))
        best = q == q.max(1, keepdims=True)
        a = np.where(best, prior, -np.inf).argmax(1)
        done = _record(actions, trials, passed[rows, a] & ~done, done, t, a)
        tried[rows, a] = True
        memory[rows, a] = 0.0
    return trials, actions


def per_episode_loop(kind, samples, num, params=None, ranks=None):
    """The same episodes one at a time in Python/NumPy: (live trials [num], actions)."""
    prior = np.asarray(samples["obs"]["prior"][:num])
    feats = np.asarray(samples["obs"]["features"][:num])
    passed = np.asarray(samples["assess"]["passed"][:num])
    p = None if params is None else jax.tree_util.tree_map(np.asarray, params)
    a_count = prior.shape[1]
    trials, actions = np.zeros(num, np.int64), np.full((num, T), -1)
    for i in range(num):
        memory, tried = np.ones(a_count, np.float32), np.zeros(a_count, bool)
        h, chosen = np.zeros(HIDDEN, np.float32), []
        for t in range(T):
            if kind == "re":
                a = int(np.flatnonzero(~tried)[ranks[i, t]])
            else:
                if kind == "sp":
                    scores = prior[i]
                else:
                    e = _np_dense(p["obs_encoder"] if t == 0 else p["memory_encoder"],
                                  feats[i] if t == 0 else memory)
                    h = np_gru(p["GRUCell_0"], h, e)
                    scores = _np_dense(p["decoder"], h)
                q = np.where(tried, -np.inf, scores)
                a = int(np.where(q == q.max(), prior[i], -np.inf).argmax())
            actions[i, t], tried[a] = a, True
            trials[i] += 1
            if passed[i, a]:
                break
            memory[a] = 0.0
    return trials, actions


# ------------------------------------------------------------------------- fused bound

def _first_pass(actions, passed):
    hit = jnp.take_along_axis(passed, actions, 1)
    return jnp.where(hit.any(1), jnp.argmax(hit, 1) + 1, T)


@jax.jit
def fused_topk(prior, passed):
    return _first_pass(jax.lax.top_k(prior, T)[1], passed)


@jax.jit
def fused_argmax(prior, passed):
    iota, x, actions = jnp.arange(prior.shape[1]), prior, []
    for _ in range(T):
        actions.append(jnp.argmax(x, 1))
        x = jnp.where(iota == actions[-1][:, None], -jnp.inf, x)
    return _first_pass(jnp.stack(actions, 1), passed)


# ------------------------------------------------------------------------------- timing

def best_times(fns: dict, repeats: int) -> tuple[dict, dict]:
    """Best wall time and best CPU time of each zero-argument function over interleaved
    repeats (warm). On a shared machine wall time measures contention as much as work; CPU
    seconds count the work: the whole process's (XLA's threads, and any spinning, included)
    for JAX, the calling thread's for the single-threaded NumPy peer ("numpy")."""
    for f in fns.values():
        jax.block_until_ready(f())
    wall = {name: float("inf") for name in fns}
    cpu = dict(wall)
    for _ in range(repeats):
        for name, f in fns.items():
            clock = time.thread_time if name == "numpy" else time.process_time
            w, c = time.perf_counter(), clock()
            jax.block_until_ready(f())
            wall[name] = min(wall[name], time.perf_counter() - w)
            cpu[name] = min(cpu[name], clock() - c)
    return wall, cpu


def agree(engine_out, peer_out) -> float:
    """Fraction of samples whose trial count and live actions match exactly."""
    (t1, a1), (t2, a2) = engine_out, peer_out
    n = len(t2)
    same = (np.asarray(t1)[:n] == t2) & (np.asarray(a1)[:n] == a2).all(1)
    return float(same.mean())


def bench_actions(a: int, args, key, res: dict) -> None:
    n = max(args.cells // a, 64)
    k_table, k_init, k_roll = jax.random.split(key, 3)
    samples = make_table(k_table, n, a)
    spec = EpisodeSpec(num_actions=a, max_trials=T, memory="binary")
    prior, feats = (np.asarray(samples["obs"][k]) for k in ("prior", "features"))
    passed = np.asarray(samples["assess"]["passed"])
    loop_n = min(n, max(args.loop_steps // 3, 16))
    qf = gru_qf(a)
    gru_params = qf.init(k_init, jax.tree_util.tree_map(lambda x: x[0], samples["obs"]))
    ranks = engine_ranks(k_roll, n, a)
    rng = np.random.default_rng(args.seed)
    cases = {
        "sp": (sorting_policy(), None, lambda: numpy_sp(prior, passed),
               lambda: numpy_sp(prior, passed), {}),
        "re": (random_exploration(), None, lambda: numpy_re(passed, None, rng),
               lambda: numpy_re(passed, ranks, rng), {"ranks": ranks}),
        "gru": (greedy_policy(qf), gru_params,
                lambda: numpy_gru(gru_params, prior, feats, passed),
                lambda: numpy_gru(gru_params, prior, feats, passed), {"params": gru_params}),
    }
    for name, (policy, params, np_timed, np_check, loop_kw) in cases.items():
        if name not in args.policies.split(","):
            continue
        run = engine(spec, policy, params)
        out = run(samples, k_roll)
        fns = {"engine": lambda: run(samples, k_roll), "numpy": np_timed}
        if name == "sp":
            fns["fused_topk"] = lambda: fused_topk(samples["obs"]["prior"], passed)
            fns["fused_argmax"] = lambda: fused_argmax(samples["obs"]["prior"], passed)
        wall, cpu = best_times(fns, args.repeats)
        steps = float(np.asarray(out[0]).sum())
        start = time.perf_counter()
        loop_out = per_episode_loop(name, samples, loop_n, **loop_kw)
        loop_rate = float(loop_out[0].sum()) / (time.perf_counter() - start)
        tag = f"{name}_A{a}"
        np_steps = float(np_timed()[0].sum()) if name == "re" else steps  # its own draws
        for clock, secs in (("", wall), ("cpu_", cpu)):
            r = {"engine": steps / secs["engine"], "numpy": np_steps / secs["numpy"]}
            if name == "sp":
                r["fused"] = steps / min(secs["fused_topk"], secs["fused_argmax"])
                res[f"{tag}_{clock}engine_over_fused"] = r["engine"] / r["fused"]
            res.update({f"{tag}_{clock}{k}_steps_per_s": v for k, v in r.items()})
            res[f"{tag}_{clock}engine_over_numpy"] = r["engine"] / r["numpy"]
        res[f"{tag}_loop_steps_per_s"] = loop_rate
        res[f"{tag}_engine_over_loop"] = res[f"{tag}_engine_steps_per_s"] / loop_rate
        checks = {"numpy": agree(out, np_check()), "loop": agree(out, loop_out)}
        if name == "sp":
            for f in ("fused_topk", "fused_argmax"):
                trials = np.asarray(fns[f]())
                checks[f] = float((trials == np.asarray(out[0])).mean())
        res.update({f"{tag}_agreement_{k}": v for k, v in checks.items()})
        line = f"{name:>3} A={a:<5} N={n:<7}"
        for clock, label in (("", "wall"), ("cpu_", "cpu")):
            g = lambda k: res[f"{tag}_{clock}{k}"]
            line += (f" | {label}: engine {g('engine_steps_per_s'):.3g} steps/s, numpy "
                     f"{g('numpy_steps_per_s'):.3g} ({g('engine_over_numpy'):.2f}x)")
            if name == "sp":
                line += f", fused {100 * g('engine_over_fused'):.0f}%"
        print(line + f" | loop {loop_rate:.3g} ({res[f'{tag}_engine_over_loop']:.0f}x); "
              "agreement " + ", ".join(f"{k} {v:.4f}" for k, v in checks.items()), flush=True)


def bench_dqn(args, key, res: dict) -> None:
    spec = EpisodeSpec(num_actions=25, max_trials=T, memory="binary")
    samples = make_table(key, 16384, 25)
    cfg = DQNConfig(num_updates=args.dqn_updates, episodes_per_update=64, batch_episodes=128,
                    buffer_episodes=8192, loss="l1", optimizer="sgd", learning_rate=1e-2)
    train = make_train(spec, gru_qf(25), cfg)
    for seeds in (1, 5):
        run = jax.jit(jax.vmap(train, in_axes=(0, None)))
        keys = jax.random.split(key, seeds)
        secs = best_times({"dqn": lambda: run(keys, samples)}, 1)[0]["dqn"]
        res[f"dqn_updates_per_s_{seeds}seed" + ("s" if seeds > 1 else "")] = (
            seeds * cfg.num_updates / secs)
    print(f"DQN (FMP-2 GRU, A = 25, batch 128 episodes): 1 seed "
          f"{res['dqn_updates_per_s_1seed']:.0f} updates/s, 5 seeds vmapped "
          f"{res['dqn_updates_per_s_5seeds']:.0f} seed-updates/s")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cells", type=int, default=1 << 22, help="N * A per table")
    ap.add_argument("--actions", default=",".join(map(str, ACTIONS)))
    ap.add_argument("--policies", default="sp,re,gru")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--loop-steps", type=int, default=6000, help="trials of the Python loop")
    ap.add_argument("--dqn-updates", type=int, default=300, help="0 skips the DQN part")
    args = ap.parse_args()
    res = {"seed": args.seed, "cells": args.cells, "load_avg_1min_at_start": os.getloadavg()[0],
           "cpus": os.cpu_count()}
    key = jax.random.PRNGKey(args.seed)
    for a in map(int, args.actions.split(",")):
        bench_actions(a, args, jax.random.fold_in(key, a), res)
    if args.dqn_updates > 0:
        bench_dqn(args, jax.random.fold_in(key, 1), res)
    res["load_avg_1min_at_end"] = os.getloadavg()[0]
    print(json.dumps(res))


if __name__ == "__main__":
    main()
