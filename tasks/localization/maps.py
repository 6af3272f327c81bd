"""Procedural 128 x 128 floor plans (seeded, deterministic, NumPy only).

A plan is a bool occupancy grid [H, W] (True = occupied). Layout:
  * a border wall;
  * a building split into *wings*; one wing is laid out by recursive (BSP) splits into rooms
    with walls and doors, and its layout is *repeated* (translated copy) or *mirrored* into
    the other wings, so that several places look alike -- the ambiguity that makes
    re-choosing after a failed check matter;
  * an optional corridor between wings;
  * furniture-like blocks, partly copied with the rooms (keeping the ambiguity), partly
    unique per wing (so that the copies are only *almost* alike).
All randomness comes from ``np.random.default_rng(seed)``: the same seed gives the same map.
"""

from __future__ import annotations

import numpy as np

MAP_SIZE = 128
MIN_ROOM = 14  # a room side below twice this is not split further
DOOR = (4, 7)  # door width range [lo, hi)


def _bsp(grid: np.ndarray, rng: np.random.Generator, r0: int, c0: int, r1: int, c1: int,
         depth: int) -> None:
    """Split the free rectangle [r0, r1) x [c0, c1) of ``grid`` by walls with doors, in place."""
    h, w = r1 - r0, c1 - c0
    if depth <= 0 or max(h, w) < 2 * MIN_ROOM:
        return
    horizontal = h > w if h != w else rng.random() < 0.5
    if horizontal and h >= 2 * MIN_ROOM:
        r = int(rng.integers(r0 + MIN_ROOM, r1 - MIN_ROOM + 1))
        grid[r, c0:c1] = True
        d = int(rng.integers(*DOOR))
        dc = int(rng.integers(c0, max(c0 + 1, c1 - d)))
        grid[r, dc:dc + d] = False
        _bsp(grid, rng, r0, c0, r, c1, depth - 1)
        _bsp(grid, rng, r + 1, c0, r1, c1, depth - 1)
    elif w >= 2 * MIN_ROOM:
        c = int(rng.integers(c0 + MIN_ROOM, c1 - MIN_ROOM + 1))
        grid[r0:r1, c] = True
        d = int(rng.integers(*DOOR))
        dr = int(rng.integers(r0, max(r0 + 1, r1 - d)))
        grid[dr:dr + d, c] = False
        _bsp(grid, rng, r0, c0, r1, c, depth - 1)
        _bsp(grid, rng, r0, c + 1, r1, c1, depth - 1)


def _furniture(grid: np.ndarray, rng: np.random.Generator, count: int) -> None:
    """Drop ``count`` solid blocks of 2..5 cells a side at random places of ``grid``, in place."""
    h, w = grid.shape
    for _ in range(count):
        bh, bw = (int(x) for x in rng.integers(2, 6, size=2))
        r, c = int(rng.integers(2, h - bh - 2)), int(rng.integers(2, w - bw - 2))
        grid[r:r + bh, c:c + bw] = True


def _wing(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """One wing [h, w] bool: outer wall ring with a doorway, BSP rooms, shared furniture."""
    g = np.zeros((h, w), bool)
    g[0, :] = g[-1, :] = g[:, 0] = g[:, -1] = True
    _bsp(g, rng, 1, 1, h - 1, w - 1, depth=int(rng.integers(2, 5)))
    _furniture(g, rng, int(rng.integers(2, 6)))
    return g


def _open_doorways(grid: np.ndarray, rng: np.random.Generator, line: int, axis: int,
                   lo: int, hi: int, n: int) -> None:
    """Carve ``n`` doors into the wall at index ``line`` along ``axis`` between lo and hi."""
    for _ in range(n):
        d = int(rng.integers(*DOOR))
        p = int(rng.integers(lo, max(lo + 1, hi - d)))
        if axis == 0:
            grid[line - 1:line + 2, p:p + d] = False
        else:
            grid[p:p + d, line - 1:line + 2] = False


MODES = ("repeat", "mirror", "repeat_mirror", "unique")


def make_map(seed: int, size: int = MAP_SIZE, mode: str | None = None) -> np.ndarray:
    """A floor plan [size, size] bool (True = occupied), deterministic in ``seed``.

    ``size`` >= 32; the default 128 matches the paper's H = W = 128. ``mode`` forces the wing
    layout (one of MODES; default: drawn from the seed): "repeat" = translated copy of a wing
    (the most ambiguous), "mirror", "repeat_mirror" (copies within wings too), "unique".
    """
    if mode is not None and mode not in MODES:
        raise ValueError(f"mode {mode!r}: use one of {MODES}")
    if size < 32:
        raise ValueError(f"map size {size} is too small: use >= 32")
    rng = np.random.default_rng(seed)
    grid = np.zeros((size, size), bool)
    corridor = int(rng.integers(0, 2)) * max(4, size // 16)  # 0: wings touch
    half = (size - corridor) // 2
    drawn = MODES[int(rng.integers(0, 4))]
    mode = mode or drawn
    top = _wing(rng, half, size)
    if mode == "unique":
        bottom = _wing(rng, size - corridor - half, size)
    else:
        bottom = np.zeros((size - corridor - half, size), bool)
        src = top[: bottom.shape[0]]
        bottom[:] = src[::-1] if mode == "mirror" else src
    if mode == "repeat_mirror":  # left/right halves of each wing alike too
        q = size // 2
        top[:, q:2 * q] = top[:, :q][:, ::-1] if rng.random() < 0.5 else top[:, :q]
        bottom[:, q:2 * q] = top[: bottom.shape[0], q:2 * q]
    grid[:half] = top
    grid[size - bottom.shape[0]:] = bottom
    if corridor:
        _open_doorways(grid, rng, half - 1, 0, 2, size - 2, int(rng.integers(2, 4)))
        _open_doorways(grid, rng, size - bottom.shape[0], 0, 2, size - 2,
                       int(rng.integers(2, 4)))
    else:
        _open_doorways(grid, rng, half, 0, 2, size - 2, int(rng.integers(2, 4)))
    unique = np.zeros_like(grid)
    _furniture(unique, rng, int(rng.integers(1, 5)))  # makes the copies only almost alike
    grid |= unique
    grid[0, :] = grid[-1, :] = grid[:, 0] = grid[:, -1] = True
    return grid


def make_maps(seeds, size: int = MAP_SIZE, modes=None) -> np.ndarray:
    """Stack of plans [M, size, size] bool for the given seeds (and forced modes, or None)."""
    modes = modes or [None] * len(seeds)
    return np.stack([make_map(int(s), size, m) for s, m in zip(seeds, modes)])
