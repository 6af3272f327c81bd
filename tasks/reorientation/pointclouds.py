"""Point-cloud observations for reorientation, rebuilt from the shipped tables.

Each object's surface is sampled once, deterministically, in its own frame; a sample's
observation is that cloud moved by the initial, target and 25 candidate poses (workcell
frame). Nothing is planned or meshed at load time beyond the one-off surface sampling.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

NUM_POINTS = 128
SURFACE_SEED = 0


def object_points(meshes, num_points: int = NUM_POINTS, seed: int = SURFACE_SEED) -> np.ndarray:
    """Surface samples of every mesh in its object frame: [O, P, 3] float32.

    Uses ``trimesh.sample.sample_surface`` with a fixed seed per object (seed + object index),
    so the cloud depends only on the geometry and the seed.
    """
    import trimesh

    clouds = [trimesh.sample.sample_surface(m, num_points, seed=seed + i)[0]
              for i, m in enumerate(meshes)]
    return np.stack(clouds).astype(np.float32)


def transform_points(pose: jax.Array, points: jax.Array) -> jax.Array:
    """Apply a rigid transform. pose [4, 4], points [P, 3] -> [P, 3]."""
    return points @ pose[:3, :3].T + pose[:3, 3]


@jax.jit
def build_clouds(points: jax.Array, object_id: jax.Array, poses: jax.Array) -> jax.Array:
    """Clouds for a batch of samples.

    Args:
      points: [O, P, 3] object-frame clouds; object_id: [N] int; poses: [N, K, 4, 4]
        (K = 2 + 25: initial, target, candidates).
    Returns: [N, K, P, 3] float32 in the workcell frame.
    """
    per_sample = lambda oid, ps: jax.vmap(transform_points, in_axes=(0, None))(ps, points[oid])
    return jax.vmap(per_sample)(object_id, poses.astype(jnp.float32))


def sample_poses(table: dict) -> np.ndarray:
    """Stack initial, target and candidate poses of a table split: [N, 27, 4, 4] float32."""
    return np.concatenate([table["initial_pose"][:, None], table["target_pose"][:, None],
                           table["candidate_pose"]], axis=1).astype(np.float32)
