"""Synthetic ImageNet-like logits files for tests and benchmarks (fixed seed, no download).

Per sample: 1000 standard-normal logits; the true class gets a margin 4.05 + 0.5 N(0, 1) and two
random "confuser" classes get +2.25 (fine-grained look-alikes). Calibrated by simulation so
that a 1000-class file has top-1 ~ 70% and top-5 ~ 89%, like a ResNet on ImageNet's validation
set (the paper's Table I setting). Logits are scaled by 3, so softmax is about as confident as
a trained network's.

    python -m tasks.classification.synthetic --num-samples 50000 --out val.npz --seed 1
"""

from __future__ import annotations

import argparse
import io
import sys

import numpy as np

from fapl_jax import artifacts

MARGIN, MARGIN_SPREAD, CONFUSERS, CONFUSER_BOOST, SCALE = 4.05, 0.5, 2, 2.25, 3.0
BLOCK = 5000  # rows generated at a time (bounded memory for 50,000 x 1000)


def synthetic_logits(num_samples: int, num_classes: int = 1000,
                     seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(logits [N, C] float32, labels [N] int32); deterministic in (N, C, seed)."""
    rng = np.random.default_rng(seed)
    logits = np.empty((num_samples, num_classes), np.float32)
    labels = rng.integers(0, num_classes, num_samples).astype(np.int32)
    for lo in range(0, num_samples, BLOCK):
        hi = min(lo + BLOCK, num_samples)
        z = rng.standard_normal((hi - lo, num_classes), dtype=np.float32)
        rows = np.arange(hi - lo)
        z[rows, labels[lo:hi]] += MARGIN + MARGIN_SPREAD * rng.standard_normal(hi - lo)
        shift = rng.integers(1, num_classes, (hi - lo, CONFUSERS))
        for j in range(CONFUSERS):  # distinct offsets from the label are not needed: rare
            z[rows, (labels[lo:hi] + shift[:, j]) % num_classes] += CONFUSER_BOOST
        logits[lo:hi] = SCALE * z
    return logits, labels


def topk_accuracy(logits: np.ndarray, labels: np.ndarray, k: int) -> float:
    """Fraction of rows whose label is among the k largest logits (ties: by argsort order)."""
    top = np.argpartition(-logits, k - 1, axis=1)[:, :k]
    return float((top == labels[:, None]).any(1).mean())


def write_npz(path: str, logits: np.ndarray, labels: np.ndarray) -> None:
    buf = io.BytesIO()
    np.savez(buf, logits=logits, labels=labels)
    artifacts.atomic_write_bytes(path, buf.getvalue())


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="write a synthetic ImageNet-like logits .npz")
    p.add_argument("--num-samples", type=int, required=True)
    p.add_argument("--num-classes", type=int, default=1000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="the .npz to write")
    args = p.parse_args(argv)
    if args.num_samples < 1 or args.num_classes < 2:
        print("error: --num-samples must be >= 1 and --num-classes >= 2", file=sys.stderr)
        return 2
    logits, labels = synthetic_logits(args.num_samples, args.num_classes, args.seed)
    write_npz(args.out, logits, labels)
    print(f"wrote {args.out}: {args.num_samples} x {args.num_classes}, top-1 "
          f"{topk_accuracy(logits, labels, 1):.4f}, top-5 {topk_accuracy(logits, labels, 5):.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
