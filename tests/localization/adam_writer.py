"""Test data written the way the DSOM authors' writers write it (GitHub Runjian-Chen/AdaM_MCL,
code/Data_processor/{synthetic,UPO_rc,Bicocca_rc}_dataset.py and code/src/utils.py), not the
way our reader reads: this module shares no code with tasks/localization/dsom.py.

Conventions followed (see tasks/localization/README.md for file and line):
  * map axis: row x down, column y right; base axis: x_base = column, y_base = H - row (up);
    a heading (radians, uniform in [-3.14159, 3.14159]) turns counterclockwise from +x_base;
  * a beam at heading + start + i * step marches in unit steps from the pose (i, j) while the
    pixel is <= 230 and strictly inside the border; its endpoint counts if within range;
  * the endpoint offset (+ N(0, 0.01) noise), rotated by -heading into the robot frame, is
    drawn at int(H // 2 + d_row), int(W // 2 + d_col) of an H x W image (the map's size);
  * pmap: 255 at the pose, Gaussian blur (7 x 7, sigma 3), min-max normalised to 0..255;
  * rotation/N.txt = np.savetxt of [heading]; files numbered 0, 1, 2, ... per folder;
  * poses need an 8 x 8 window (rows i-4..i+3) of pixels <= 230 away from the border.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from PIL import Image

RAD = 3.14159
SENSORS = {  # (start angle, angle step, beams, max range in pixels) of each writer
    "synthetic": (-179 / 180 * RAD, 1 / 180 * RAD, 360, 30.0),
    "UPO": (-1.57079637051, 0.00436332309619, 720, 60 * 5.6),
    "Bicocca": (-90 / 180 * RAD, 1 / 180 * RAD, 183, 30 / 0.2),
}


def clear(grid: np.ndarray, i: int, j: int) -> bool:
    """AdaM_MCL's check_collision: no pixel > 230 and no border pixel in rows i-4..i+3, j-4..j+3."""
    h, w = grid.shape
    if i - 4 <= 0 or j - 4 <= 0 or i + 3 >= h - 1 or j + 3 >= w - 1:
        return False
    return bool((grid[i - 4:i + 4, j - 4:j + 4] <= 230).all())


def trace(grid: np.ndarray, i: int, j: int, heading: float, sensor,
          rng: np.random.Generator, dropout: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """One robot-frame scan. ``sensor``: a SENSORS name or (start, step, beams, range px);
    ``dropout``: fraction of beams dropped at random (0 in AdaM_MCL's writers).
    Returns (scan [H, W] uint8 with 255 at endpoints, world hits [n, 2] float: where each
    drawn beam stopped, in continuous map (row, col) coordinates)."""
    start, step, beams, max_range = SENSORS[sensor] if isinstance(sensor, str) else sensor
    h, w = grid.shape
    angles = heading + start + step * np.arange(beams)
    t = np.arange(int(math.hypot(h, w)) + 2, dtype=np.float64)
    x_base = j + t[None] * np.cos(angles)[:, None]
    y_base = (h - i) + t[None] * np.sin(angles)[:, None]
    rows, cols = h - y_base, x_base
    ri, ci = np.trunc(rows).astype(np.int64), np.trunc(cols).astype(np.int64)
    inside = (ri > 0) & (ri < h - 1) & (ci > 0) & (ci < w - 1)
    free = inside & (grid[np.clip(ri, 0, h - 1), np.clip(ci, 0, w - 1)] <= 230)
    stop = np.argmax(~free, axis=1)
    b = np.arange(beams)
    r_hit, c_hit = rows[b, stop], cols[b, stop]
    ok = inside[b, stop] & ((r_hit - i) ** 2 + (c_hit - j) ** 2 < max_range ** 2)
    d_row = r_hit - i + rng.normal(0, 0.01, beams)
    d_col = c_hit - j + rng.normal(0, 0.01, beams)
    dx, dy = d_col, -d_row  # into the base axis
    c, s = math.cos(-heading), math.sin(-heading)
    x_robot, y_robot = dx * c - dy * s, dx * s + dy * c
    pr = np.trunc(h // 2 - y_robot).astype(np.int64)
    pc = np.trunc(w // 2 + x_robot).astype(np.int64)
    ok &= (pr > 0) & (pr < h - 1) & (pc > 0) & (pc < w - 1)
    ok &= rng.random(beams) >= dropout
    scan = np.zeros((h, w), np.uint8)
    scan[pr[ok], pc[ok]] = 255
    return scan, np.stack([r_hit[ok], c_hit[ok]], -1)


def pose_map(shape: tuple[int, int], i: int, j: int) -> np.ndarray:
    """cv2.GaussianBlur((7, 7), 3) of a 255 impulse (reflect-101 border), min-max to 0..255."""
    from scipy.ndimage import gaussian_filter

    impulse = np.zeros(shape)
    impulse[i, j] = 255.0
    blurred = gaussian_filter(impulse, 3.0, truncate=1.0, mode="mirror")
    lo, hi = blurred.min(), blurred.max()
    return np.rint((blurred - lo) / (hi - lo) * 255).astype(np.uint8)


def rooms(h: int, w: int, rng: np.random.Generator) -> np.ndarray:
    """An h x w map: 1-pixel outer and inner walls with doors, small blocks, and grey pixels
    on both sides of the 230 cut-off (200: free for AdaM_MCL; 240: an obstacle)."""
    g = np.zeros((h, w), np.uint8)
    g[0, :] = g[-1, :] = g[:, 0] = g[:, -1] = 255
    for frac in (0.35, 0.7):
        r, c = int(frac * h), int(frac * w)
        g[r, :] = 255
        g[:, c] = 255
        for lo, hi, horiz in ((0, c, True), (c, w, True), (0, r, False), (r, h, False)):
            d = int(rng.integers(lo + 3, max(lo + 4, hi - 14)))
            if horiz:
                g[r, d:d + 10] = 0
            else:
                g[d:d + 10, c] = 0
    for _ in range(6):
        r, c = int(rng.integers(10, h - 14)), int(rng.integers(10, w - 14))
        g[r:r + 3, c:c + 4] = 255
    for value in (200, 240):
        r, c = int(rng.integers(10, h - 20)), int(rng.integers(10, w - 20))
        g[r:r + 6, c] = value
    return g


def draw_poses(grid: np.ndarray, n: int, rng: np.random.Generator, lattice: int = 3) -> list:
    """n distinct poses on AdaM_MCL's sampling lattice that pass ``clear``."""
    cells = [(i, j) for i in range(0, grid.shape[0], lattice)
             for j in range(0, grid.shape[1], lattice) if clear(grid, i, j)]
    pick = rng.choice(len(cells), n, replace=False)
    return [cells[k] for k in pick]


def write_folder(folder: Path, grid: np.ndarray, poses: list, sensor, seed: int,
                 headings=None, colour_map: bool = False, start: int = 0,
                 dropout: float = 0.0) -> list[dict]:
    """Write one sample folder (map/, scan/, pmap/, rotation/), files numbered from ``start``
    in a shuffled order. Returns per sample: number, pose, heading, world hits."""
    rng = np.random.default_rng(seed)
    for sub in ("map", "scan", "pmap", "rotation"):
        (folder / sub).mkdir(parents=True, exist_ok=True)
    if headings is None:
        headings = rng.uniform(-RAD, RAD, len(poses))
    out = []
    for k in rng.permutation(len(poses)):
        (i, j), heading, n = poses[k], float(headings[k]), start + int(k)
        scan, hits = trace(grid, i, j, heading, sensor, rng, dropout)
        img = np.repeat(grid[..., None], 3, -1) if colour_map else grid
        Image.fromarray(img).save(folder / "map" / f"{n}.png")
        Image.fromarray(scan).save(folder / "scan" / f"{n}.png")
        Image.fromarray(pose_map(grid.shape, i, j)).save(folder / "pmap" / f"{n}.png")
        np.savetxt(folder / "rotation" / f"{n}.txt", np.array([heading]))
        out.append({"number": n, "pose": (i, j), "heading": heading, "hits": hits})
    return sorted(out, key=lambda d: d["number"])


def native_scene(grid: np.ndarray, poses: np.ndarray, factor: int, max_range_cells: float = 40.0):
    """One of the project's scenes (grid [S, S] bool, poses [N, 2] cells) at ``factor`` native
    pixels per cell: (map uint8 0/255, native poses at the cells' middles, a 360-beam sensor
    reaching ``max_range_cells`` cells). With an even factor the pose pixel's corner, where
    AdaM_MCL's robot stands, is exactly the cell's centre, where the project's lidar stands."""
    native = np.kron(grid.astype(np.uint8), np.ones((factor, factor), np.uint8)) * 255
    native_poses = [(int(r) * factor + factor // 2, int(c) * factor + factor // 2)
                    for r, c in poses]
    sensor = (0.0, 2 * math.pi / 360, 360, max_range_cells * factor)
    return native, native_poses, sensor
