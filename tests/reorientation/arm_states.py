"""Random UR5 joint vectors for the collision tests: uniform ones and IK solutions for flange
poses inside the workspace (those reach near the table, the obstacles and the object)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from tasks.reorientation.selfassess.kinematics import ik


def random_configs(n: int, seed: int, max_ik: int | None = None) -> np.ndarray:
    """``[n, 6]``: uniform joint vectors, the first up to ``max_ik`` (default all that solve)
    replaced by IK solutions of random flange poses in the workspace."""
    rng = np.random.default_rng(seed)
    q = rng.uniform(-np.pi, np.pi, (n, 6))
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = Rotation.random(n, random_state=seed).as_matrix()
    T[:, :3, 3] = rng.uniform([-0.85, -0.65, 0.0], [-0.15, 0.6, 0.45], (n, 3))
    qi, ok = ik(T)
    pick = np.flatnonzero(ok.any(1))[:max_ik]
    q[: len(pick)] = qi[pick, np.argmax(ok[pick], axis=1)]
    return q
