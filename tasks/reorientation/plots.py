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


def case_trace(samples: dict, case: int, fa: dict, heads: dict | None = None) -> dict:
    """For SP, FMP-1, FMP-2 (training seed 0; ``heads`` their Q-functions, default the
    default-architecture ones): actions [T] (-1 after the end), scores [T, 25] seen at each
    trial and passed [T]."""
    heads = heads or {"fmp1": task.fmp1(), "fmp2": task.fmp2()}
    spec = task.episode_spec(1.0)  # the reward does not change decisions
    sample = jax.tree_util.tree_map(lambda x: x[case], samples)
    out = {}
    runs = {"SP": (policies.sorting_policy(), None, None),
            "FMP-1": (policies.greedy_policy(heads["fmp1"]), heads["fmp1"], fa["fmp1"]),
            "FMP-2": (policies.greedy_policy(heads["fmp2"]), heads["fmp2"], fa["fmp2"])}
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


def plot_case(folder: Path, case: int, samples: dict, fa: dict, table: dict,
              object_names: list[str] | None = None, heads: dict | None = None) -> Path:
    """Write FOLDER/reorientation_case_<case>.png and return its path (``heads``: as for
    `case_trace`).

    Top: which of the 25 candidates pass the planning check (and their plan cost). Below, for
    SP, FMP-1 and FMP-2, one row per trial taken: the policy's normalized scores over the
    candidates it has not tried yet, its pick marked (X failed, o passed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    trace = case_trace(samples, case, fa, heads)
    passing = np.asarray(samples["assess"]["passed"][case])
    cost = np.asarray(table["cost"][case])
    taken = {n: int((tr["actions"] >= 0).sum()) for n, tr in trace.items()}
    heights = [0.9] + [taken[n] + 0.2 for n in trace]
    fig = plt.figure(figsize=(11, 1.6 + 0.62 * sum(heights)))
    gs = fig.add_gridspec(len(heights), 2, height_ratios=heights, width_ratios=[1, 0.025],
                          hspace=0.55, wspace=0.03, left=0.1, right=0.9, top=0.86, bottom=0.16)
    strip = fig.add_subplot(gs[0, 0])
    from matplotlib.colors import ListedColormap

    strip.imshow(passing[None].astype(float), cmap=ListedColormap(["#e6a1a1", "#5cb85c"]),
                 vmin=0, vmax=1, aspect="auto")
    for j in np.flatnonzero(passing):
        strip.text(j, 0, f"{cost[j]:.1f}", ha="center", va="center", fontsize=8)
    strip.set_yticks([0], ["passes?"], fontsize=10)
    strip.set_xticks(range(25), [])
    strip.set_title("green = the candidate passes the planning check (number: plan length in "
                    "rad of joint motion); red = it fails", fontsize=10)
    cmap = plt.get_cmap("viridis").with_extremes(bad="#bdbdbd")
    img = None
    for row, (name, tr) in enumerate(trace.items(), start=1):
        ax = fig.add_subplot(gs[row, 0])
        n = taken[name]
        probs = np.stack([np.where(tr["tried"][t], np.nan, normalized(tr["scores"][t],
                                                                       tr["tried"][t]))
                          for t in range(n)])
        img = ax.imshow(probs, cmap=cmap, vmin=0.0, vmax=max(0.3, np.nanmax(probs)),
                        aspect="auto")
        for t in range(n):
            a, ok = int(tr["actions"][t]), bool(tr["passed"][t])
            ax.plot(a, t, "o" if ok else "X", ms=11, mec="black", mew=1.0,
                    color="lime" if ok else "red")
        seq = " -> ".join(str(int(a)) for a in tr["actions"][:n])
        result = (f"passes at trial {n}" if bool(tr["passed"][:n].any())
                  else f"fails all {n} trials")
        ax.set_title(f"{name}: picks {seq}, {result}", fontsize=11, loc="left")
        ax.set_yticks(range(n), [f"trial {t + 1}" for t in range(n)], fontsize=9)
        ax.set_xticks(range(25), [str(j) if row == len(trace) else "" for j in range(25)],
                      fontsize=9)
        for x in range(5, 25, 5):
            ax.axvline(x - 0.5, color="white", lw=0.8)
    ax.set_xlabel("candidate intermediate pose j  (spot j // 5 on the table, pose/yaw "
                  "combination j % 5)", fontsize=10)
    cax = fig.add_subplot(gs[1:, 1])
    bar = fig.colorbar(img, cax=cax)
    bar.set_label("policy's preference: softmax(score / 0.1)\nover untried candidates "
                  "(grey = already tried)", fontsize=9)
    from matplotlib.lines import Line2D

    fig.legend(handles=[Line2D([], [], marker="X", ls="", color="red", mec="black", ms=9,
                               label="pick that failed"),
                        Line2D([], [], marker="o", ls="", color="lime", mec="black", ms=9,
                               label="pick that passed")],
               loc="lower right", fontsize=9, ncol=2, bbox_to_anchor=(0.99, 0.0))
    oid = int(table["object_id"][case])
    obj = (object_names[oid].replace("_", " ") if object_names and oid < len(object_names)
           else f"object {oid}")
    fig.suptitle(f"Object reorientation, test case {case}: the {obj} "
                 f"({int(passing.sum())} of 25 candidates pass)", fontsize=13, x=0.1,
                 ha="left", y=0.985)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"reorientation_case_{case}.png"
    import io

    from fapl_jax.artifacts import atomic_write_bytes

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=80)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
    return path
