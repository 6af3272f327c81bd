"""2D lidar: vectorized ray casting on an occupancy grid and DSOM-style scan images.

Cells are unit squares; a pose is a free cell (r, c) and the sensor sits at its centre
(r + 0.5, c + 0.5). Each of B beams marches in steps of ``STEP`` cells up to ``max_range``;
its endpoint is the first occupied cell it enters (none if it reaches max range).
The robot's heading is known (IMU), so the scan is rendered *world-aligned*: a robot-centred
S x S image (S = 128 by default) with 1 at every endpoint's offset from the pose, centre
pixel (S // 2, S // 2) = the robot. (With a 360-degree lidar and a known heading, the
robot-frame scan rotated by the heading is exactly this image.)
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

NUM_BEAMS = 360
MAX_RANGE = 40.0
STEP = 0.5


@functools.partial(jax.jit, static_argnames=("num_beams", "max_range"))
def cast_rays(grid: jax.Array, pose: jax.Array, num_beams: int = NUM_BEAMS,
              max_range: float = MAX_RANGE) -> tuple[jax.Array, jax.Array]:
    """Endpoints of all beams from one pose.

    Args:
      grid: [H, W] bool occupancy; pose: [2] int32 (row, col) of a free cell.
    Returns:
      endpoints [B, 2] int32 (the first occupied cell of each beam), hit [B] bool (False where
      the beam reached ``max_range`` without hitting anything; its endpoint is then meaningless).
    """
    h, w = grid.shape
    angles = jnp.arange(num_beams) * (2 * jnp.pi / num_beams)
    dirs = jnp.stack([jnp.sin(angles), jnp.cos(angles)], -1)  # [B, 2]
    ts = jnp.arange(1, int(max_range / STEP) + 1) * STEP  # [S]
    centre = pose.astype(jnp.float32) + 0.5
    pts = centre[None, None] + ts[None, :, None] * dirs[:, None]  # [B, S, 2]
    cells = jnp.floor(pts).astype(jnp.int32)
    inside = (cells[..., 0] >= 0) & (cells[..., 0] < h) & (cells[..., 1] >= 0) & (cells[..., 1] < w)
    occ = jnp.where(inside, grid[jnp.clip(cells[..., 0], 0, h - 1),
                                 jnp.clip(cells[..., 1], 0, w - 1)], True)  # outside = wall
    hit = occ.any(-1)
    first = jnp.argmax(occ, axis=-1)  # [B]
    endpoints = jnp.take_along_axis(cells, first[:, None, None], axis=1)[:, 0]
    return endpoints, hit


def render_scan(endpoints: jax.Array, hit: jax.Array, pose: jax.Array, keep: jax.Array,
                size: int = 128) -> jax.Array:
    """World-aligned robot-centred scan image [size, size] float32 (1 at endpoints).

    endpoints [B, 2] int32, hit [B] bool, pose [2] int32, keep [B] bool (beam not dropped).
    """
    off = endpoints - pose[None] + size // 2
    ok = hit & keep & (off >= 0).all(-1) & (off < size).all(-1)
    img = jnp.zeros((size, size), jnp.float32)
    return img.at[jnp.where(ok, off[:, 0], size), jnp.where(ok, off[:, 1], size)].set(
        1.0, mode="drop")


@functools.partial(jax.jit, static_argnames=("size", "num_beams", "max_range"))
def scans_for_poses(maps: jax.Array, map_index: jax.Array, poses: jax.Array, key: jax.Array,
                    dropout: float = 0.1, size: int = 128, num_beams: int = NUM_BEAMS,
                    max_range: float = MAX_RANGE) -> jax.Array:
    """Scan images for many poses at once.

    maps [M, H, W] bool, map_index [N] int32, poses [N, 2] int32, key: beam-dropout PRNG key.
    Returns [N, size, size] float32. Each beam is dropped with probability ``dropout``.
    """
    keep = jax.random.uniform(key, (poses.shape[0], num_beams)) >= dropout

    def one(mi, pose, kp):
        ends, hit = cast_rays(maps[mi], pose, num_beams, max_range)
        return render_scan(ends, hit, pose, kp, size)

    return jax.lax.map(lambda x: one(*x), (map_index, poses, keep), batch_size=256)


def free_cells(grid: np.ndarray, clearance: float = 2.0) -> np.ndarray:
    """[F, 2] int32 cells at Euclidean distance >= clearance from any occupied cell."""
    from scipy.ndimage import distance_transform_edt

    dist = distance_transform_edt(~grid)
    return np.argwhere(dist >= clearance).astype(np.int32)
