"""A picture like the paper's Fig. 5: each policy's normalized scores over the 25 candidates
at every trial, the passing candidates and the choice sequence of one test case."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from fapl_jax import policies
from fapl_jax.dqn import unroll_q
from fapl_jax.episode import rollout, replay_memory
from tasks.reorientation import task

TEMPERATURE = 0.1  # scores are reward-scaled (0..1); softmax(s / 0.1) over untried candidates


def case_trace(samples: dict, case: int, fa: dict) -> dict:
    """For SP, FMP-1, FMP-2 (training seed 0): actions [T] (-1 after the end), scores
    [T, 25] seen at each trial and passed [T]."""
    spec = task.episode_spec(1.0)  # the reward does not change decisions
    sample = jax.tree_util.tree_map(lambda x: x[case], samples)
    out = {}
    runs = {"SP": (policies.sorting_policy(), None, None),
            "FMP-1": (policies.greedy_policy(task.fmp1()), task.fmp1(), fa["fmp1"]),
            "FMP-2": (policies.greedy_policy(task.fmp2()), task.fmp2(), fa["fmp2"])}
    for name, (pol, qf, params) in runs.items():
        p0 = None if params is None else jax.tree_util.tree_map(lambda x: x[0], params)
        _, rec = rollout(spec, pol, p0, sample, jax.random.PRNGKey(0))
        mems, tried = replay_memory(spec, sample, rec.action, rec.live)
        if qf is None:
            scores = jnp.broadcast_to(sample["obs"]["prior"], (spec.max_trials, 25))
        else:
            scores = unroll_q(qf, p0, sample["obs"], mems[:-1], tried[:-1])
        out[name] = {"actions": np.where(rec.live, rec.action, -1), "passed": np.asarray(rec.passed),
                     "scores": np.asarray(scores), "tried": np.asarray(tried[:-1])}
    return out


def normalized(scores: np.ndarray, tried: np.ndarray) -> np.ndarray:
    """softmax(scores / TEMPERATURE) over untried candidates, 0 on tried ones. [25] -> [25]."""
    z = np.where(tried, -np.inf, scores / TEMPERATURE)
    z = np.exp(z - z[~tried].max()) if (~tried).any() else np.zeros_like(z)
    return z / max(z.sum(), 1e-12)


def plot_case(folder: Path, case: int, samples: dict, fa: dict, table: dict) -> Path:
    """Write FOLDER/reorientation_case_<case>.png and return its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    trace = case_trace(samples, case, fa)
    passing = np.asarray(samples["assess"]["passed"][case])
    t_max = task.MAX_TRIALS
    fig, axes = plt.subplots(3, t_max, figsize=(3.2 * t_max, 7.5), sharey=True)
    for row, (name, tr) in enumerate(trace.items()):
        seq = [int(a) for a in tr["actions"] if a >= 0]
        for t in range(t_max):
            ax = axes[row, t]
            if t >= len(seq):
                ax.axis("off")
                continue
            p = normalized(tr["scores"][t], tr["tried"][t])
            colours = np.where(passing, "tab:green", "tab:gray")
            ax.bar(np.arange(25), p, color=colours)
            a = seq[t]
            ax.bar([a], [p[a]], color="none", edgecolor="red", linewidth=2)
            ok = bool(tr["passed"][t])
            ax.set_title(f"{name} trial {t + 1}: pick {a} {'PASS' if ok else 'fail'}",
                         fontsize=9, color="green" if ok else "black")
            ax.set_xticks(range(0, 25, 4))
        axes[row, 0].set_ylabel(f"{name}\n" + " -> ".join(map(str, seq)))
    fig.suptitle(f"test case {case} (object {int(table['object_id'][case])}): passing "
                 f"candidates {np.flatnonzero(passing).tolist()} (green); red outline = choice")
    fig.tight_layout()
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"reorientation_case_{case}.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
