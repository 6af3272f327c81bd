"""Progress bars for jitted loops: a host callback that moves a tqdm bar."""

from __future__ import annotations

import contextlib
import sys

import numpy as np
from tqdm.auto import tqdm


@contextlib.contextmanager
def host_progress(total: int, desc: str):
    """Yield ``tick(i)``: sets the bar to i (called from ``jax.debug.callback``).

    Under ``jax.vmap`` the callback may fire once per batch element with the same i; the bar
    only moves forward, so repeats are harmless.
    """
    bar = tqdm(total=total, desc=desc, file=sys.stderr, mininterval=0.5, leave=True)

    def tick(i):
        i = int(np.max(np.asarray(i)))
        if i > bar.n:
            bar.update(i - bar.n)

    try:
        yield tick
    finally:
        bar.close()
