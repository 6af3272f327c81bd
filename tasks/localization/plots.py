"""Fig. 4-style case pictures: map with the true cell, the scan, and each policy's heat map at
every trial with the chosen cell and pass/fail marked."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from fapl_jax.dqn import unroll_q
from fapl_jax.episode import replay_memory, rollout
from fapl_jax.errors import UserError
from fapl_jax import policies
from tasks.localization import task


def _locate(case: int, splits: dict) -> tuple[str, int]:
    total = 0
    for name, s in splits.items():
        n = len(s["poses"])
        if case < total + n:
            return name, case - total
        total += n
    raise UserError(f"--case {case}: the test sequences hold {total} samples; use 0..{total - 1}")


def _heat_maps(method: str, qf, params, spec, sample: dict) -> tuple[np.ndarray, dict]:
    """Per-trial scores [T, A] (log pi0 for SP/SP-k, log Q for the FA heads; -inf on
    cells the policy rules out) and the episode's record."""
    if qf is None:
        policy = {"SP": policies.sorting_policy(), "SP-k": policies.eliminating_policy()}[method]
    else:
        policy = policies.greedy_policy(qf)
    _, rec = rollout(spec, policy, params, sample, jax.random.PRNGKey(0))
    mems, tried = replay_memory(spec, sample, rec.action, rec.live)
    t = spec.max_trials
    if qf is None:
        scores = jnp.broadcast_to(jax.nn.log_softmax(sample["obs"]["prior"]), (t, spec.num_actions))
        masked = tried[:t] | ((mems[:t] <= 0) if method == "SP-k" else False)
    else:
        q = unroll_q(qf, params, sample["obs"], mems[:t], tried[:t])
        scores = jnp.log(jnp.maximum(q, 1e-12))  # log Q: same colour scale as log pi0
        masked = tried[:t]
    return np.asarray(jnp.where(masked, -jnp.inf, scores)), jax.tree_util.tree_map(np.asarray, rec)


def plot_case(case: int, k: int, splits: dict, samples: dict, ckpt: Path, manifest: dict,
              size: int, channels: int, out: Path) -> list[Path]:
    """Write OUT/case{N}_k{k}.png; returns the paths written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from fapl_jax.artifacts import atomic_write_bytes
    from tasks.localization.cli import load_head

    seq, i = _locate(case, splits)
    split = splits[seq]
    sample = jax.tree_util.tree_map(lambda x: x[i], samples[seq])
    spec = task.episode_spec(k, size)
    rows = [("SP", None, None), ("SP-k", None, None)]
    for method in task.FA_METHODS:
        info = manifest["heads"].get(f"k{k}/{method}")
        if info:
            qf, params = load_head(ckpt, k, method, size, channels,
                                   jax.tree_util.tree_map(lambda x: x[0], samples[seq]["obs"]),
                                   int(info["num_seeds"]))
            rows.append((method, qf, jax.tree_util.tree_map(lambda x: x[0], params)))
    true = split["poses"][i]
    grid = split["maps"][split["map_index"][i]]
    t_max = spec.max_trials
    fig, axes = plt.subplots(len(rows), t_max + 2, figsize=(2.1 * (t_max + 2), 2.2 * len(rows)),
                             squeeze=False)
    for r, (method, qf, params) in enumerate(rows):
        scores, rec = _heat_maps(method, qf, params, spec, sample)
        ax = axes[r, 0]
        ax.imshow(grid, cmap="gray_r", interpolation="nearest")
        ax.plot(true[1], true[0], "o", color="red", ms=4)
        ax.set_title(f"{seq}[{i}] map", fontsize=8)
        ax.set_ylabel(method, fontsize=10)
        axes[r, 1].imshow(split["scans"][i], cmap="gray_r", interpolation="nearest")
        axes[r, 1].plot(size // 2, size // 2, "o", color="blue", ms=3)
        axes[r, 1].set_title("scan (world-aligned)", fontsize=8)
        for t in range(t_max):
            ax = axes[r, t + 2]
            if not rec.live[t]:
                ax.axis("off")
                continue
            s = scores[t]
            finite = np.isfinite(s)
            img = np.where(finite, s, np.nan).reshape(size, size)
            lo = np.nanpercentile(img, 50) if finite.any() else 0.0
            ax.imshow(np.clip(img, lo, None), cmap="jet", interpolation="nearest")
            ax.contour(grid, levels=[0.5], colors="white", linewidths=0.3)
            a = int(rec.action[t])
            ok = bool(rec.passed[t])
            ax.plot(a % size, a // size, "o" if ok else "x", color="lime" if ok else "white",
                    ms=7, mew=2)
            h = k // 2
            ax.add_patch(plt.Rectangle((true[1] - h - 0.5, true[0] - h - 0.5), k, k,
                                       fill=False, ec="red", lw=0.8))
            ax.set_title(f"trial {t + 1}: {'PASS' if ok else 'fail'}", fontsize=8,
                         color="green" if ok else "black")
        for ax in axes[r]:
            ax.set_xticks([])
            ax.set_yticks([])
    fig.suptitle(f"case {case} ({seq} #{i}), k = {k}: red box = passing cells, "
                 "x = failed pick, o = passed pick", fontsize=9)
    fig.tight_layout()
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=80)
    plt.close(fig)
    path = out / f"case{case}_k{k}.png"
    atomic_write_bytes(path, buf.getvalue())
    return [path]
