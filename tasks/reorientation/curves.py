"""Training curves of a reorientation run: pi0's BC loss per epoch and, per DQN method and seed,
the TD loss and the success rate of the collected episodes, binned over updates.

Written by ``train.py --task reorientation`` into the run folder as ``curves.csv`` (long format:
method, seed, step, loss, success) and ``curves.png``.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

BIN = 20          # DQN updates averaged per curve point


def binned(x: np.ndarray, size: int = BIN) -> np.ndarray:
    """Means of consecutive ``size``-blocks along the last axis: [..., U] -> [..., ceil(U / size)]."""
    u = x.shape[-1]
    pad = (-u) % size
    xp = np.concatenate([x, np.repeat(x[..., -1:], pad, axis=-1)], axis=-1) if pad else x
    return xp.reshape(*x.shape[:-1], -1, size).mean(-1)


def rows(bc_loss: list, dqn_hist: dict) -> list[dict]:
    """Long-format rows: pi0 per epoch (seed 0), each DQN method per seed and update bin."""
    out = [{"method": "pi0-bc", "seed": 0, "step": e + 1, "loss": float(v), "success": ""}
           for e, v in enumerate(bc_loss)]
    for name, h in dqn_hist.items():
        loss, succ = binned(np.asarray(h["loss"])), binned(np.asarray(h["success"]))
        for s in range(loss.shape[0]):
            for b in range(loss.shape[1]):
                out.append({"method": name, "seed": s, "step": min((b + 1) * BIN, h["loss"].shape[-1]),
                            "loss": float(loss[s, b]), "success": float(succ[s, b])})
    return out


def write(out: Path, bc_loss: list, dqn_hist: dict) -> tuple[Path, Path]:
    """Write ``curves.csv`` and ``curves.png`` into ``out`` (atomically); returns their paths."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from fapl_jax import artifacts

    data = rows(bc_loss, dqn_hist)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=["method", "seed", "step", "loss", "success"])
    w.writeheader()
    w.writerows(data)
    csv_path, png_path = out / "curves.csv", out / "curves.png"
    artifacts.atomic_write_bytes(csv_path, buf.getvalue().encode())
    fig, ax = plt.subplots(1, 3, figsize=(14, 3.8))
    ax[0].plot(np.arange(1, len(bc_loss) + 1), bc_loss, "o-")
    ax[0].set(title="pi0 behaviour cloning", xlabel="epoch", ylabel="BC loss")
    for name, h in dqn_hist.items():
        loss, succ = binned(np.asarray(h["loss"])), binned(np.asarray(h["success"]))
        x = np.minimum((np.arange(loss.shape[1]) + 1) * BIN, np.asarray(h["loss"]).shape[-1])
        for s in range(loss.shape[0]):
            ax[1].plot(x, loss[s], lw=0.8, color="C0" if name == "fmp1" else "C1",
                       label=name.upper() if s == 0 else None)
            ax[2].plot(x, 100 * succ[s], lw=0.8, color="C0" if name == "fmp1" else "C1",
                       label=name.upper() if s == 0 else None)
    ax[1].set(title=f"DQN TD loss (mean of {BIN} updates)", xlabel="update", yscale="log")
    ax[2].set(title="success of collected episodes (epsilon-greedy) %", xlabel="update")
    for a in ax[1:]:
        a.legend()
    fig.tight_layout()
    pbuf = io.BytesIO()
    fig.savefig(pbuf, format="png", dpi=80)
    plt.close(fig)
    artifacts.atomic_write_bytes(png_path, pbuf.getvalue())
    return csv_path, png_path
