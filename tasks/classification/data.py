"""Data for sequential classification: bundled 8x8 digits, or user logits files.

Digits (no download): scikit-learn's 1797 images, a fixed stratified three-way split
(independent of --seed so every run sees the same data):
  pi0   50%  supervised training of the CNN (the paper's behaviour cloning stage)
  fa    25%  DQN training of the FA policies, held out from pi0 so that pi0 makes the
             mistakes there that it makes at test time (on its own training images it is
             ~100% right and DQN would see almost no failures)
  test  25%  evaluation
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fapl_jax.errors import UserError

SPLIT_SEED = 0
NUM_CLASSES = 10


def load_digits_splits() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """{"pi0"|"fa"|"test": (images [N, 8, 8, 1] float32 in [0, 1], labels [N] int32)}."""
    from sklearn.datasets import load_digits
    from sklearn.model_selection import train_test_split

    digits = load_digits()
    x = (digits.images / 16.0).astype(np.float32)[..., None]
    y = digits.target.astype(np.int32)
    x_pi0, x_rest, y_pi0, y_rest = train_test_split(x, y, train_size=0.5, stratify=y,
                                                    random_state=SPLIT_SEED)
    x_fa, x_test, y_fa, y_test = train_test_split(x_rest, y_rest, train_size=0.5,
                                                  stratify=y_rest, random_state=SPLIT_SEED)
    return {"pi0": (x_pi0, y_pi0), "fa": (x_fa, y_fa), "test": (x_test, y_test)}


def load_logits_file(path: str | Path, flag: str) -> tuple[np.ndarray, np.ndarray]:
    """Read ``logits [N, C]`` float and ``labels [N]`` int from an .npz; one-line errors."""
    path = Path(path)
    fix = f"pass {flag} an .npz with arrays 'logits' [N, C] float and 'labels' [N] int"
    if not path.is_file():
        raise UserError(f"{flag} {path}: file not found; {fix}")
    try:
        with np.load(path, allow_pickle=False) as f:
            arrays = {k: f[k] for k in f.files}
    except Exception as exc:
        raise UserError(f"{flag} {path}: not a readable .npz ({type(exc).__name__}); {fix}")
    missing = [k for k in ("logits", "labels") if k not in arrays]
    if missing:
        raise UserError(f"{flag} {path}: missing array(s) {missing} (has {sorted(arrays)}); {fix}")
    logits, labels = arrays["logits"], arrays["labels"]
    if logits.ndim != 2 or logits.shape[1] < 2 or not np.issubdtype(logits.dtype, np.floating):
        raise UserError(f"{flag} {path}: logits has shape {logits.shape} dtype {logits.dtype}, "
                        f"expected [N, C>=2] float; {fix}")
    if logits.shape[0] == 0:
        raise UserError(f"{flag} {path}: has no samples (logits is {logits.shape}); {fix}")
    if labels.shape != (logits.shape[0],) or not np.issubdtype(labels.dtype, np.integer):
        raise UserError(f"{flag} {path}: labels has shape {labels.shape} dtype {labels.dtype}, "
                        f"expected [{logits.shape[0]}] int; {fix}")
    if not np.isfinite(logits).all():
        raise UserError(f"{flag} {path}: logits contain NaN or inf "
                        f"({int((~np.isfinite(logits)).sum())} entries); {fix}")
    if labels.min() < 0 or labels.max() >= logits.shape[1]:
        raise UserError(f"{flag} {path}: labels must lie in [0, {logits.shape[1] - 1}] "
                        f"(found {labels.min()}..{labels.max()}); {fix}")
    return logits.astype(np.float32), labels.astype(np.int32)
