"""A small synthetic table folder in the shipped schema, for tests of the learning side.

Candidates pass by a known rule of their pose (upright enough and within reach), so pi0 can
learn it; costs grow with the distance travelled.
"""

from __future__ import annotations

import json
import os

import numpy as np

from fapl_jax.artifacts import file_sha256
from tasks.reorientation.selfassess import tables
from tasks.reorientation.selfassess.objects import OBJECT_NAMES, get_objects, object_set_hash


def _pose(rng, n):
    """Random rigid transforms [n, 4, 4]: yaw, a tilt about x, a spot on the table."""
    yaw, tilt = rng.uniform(-np.pi, np.pi, n), rng.choice([0.0, np.pi / 2, np.pi], n)
    cz, sz, cx, sx = np.cos(yaw), np.sin(yaw), np.cos(tilt), np.sin(tilt)
    rz = np.stack([np.stack([cz, -sz, 0 * cz], -1), np.stack([sz, cz, 0 * cz], -1),
                   np.stack([0 * cz, 0 * cz, 1 + 0 * cz], -1)], -2)
    rx = np.stack([np.stack([1 + 0 * cx, 0 * cx, 0 * cx], -1), np.stack([0 * cx, cx, -sx], -1),
                   np.stack([0 * cx, sx, cx], -1)], -2)
    t = np.eye(4)[None].repeat(n, 0)
    t[:, :3, :3] = rz @ rx
    t[:, :3, 3] = np.c_[rng.uniform(-0.4, 0.4, n), rng.uniform(0.3, 0.7, n), np.full(n, 0.05)]
    return t.astype(np.float32)


def make_table(seed: int, n: int) -> dict:
    rng = np.random.default_rng(seed)
    c = tables.NUM_CANDIDATES
    cand = _pose(rng, n * c).reshape(n, c, 4, 4)
    up = cand[:, :, 2, 2]  # z-axis alignment of the candidate
    passed = (up > 0.5) & (np.abs(cand[:, :, 0, 3]) < 0.3)
    cost = np.where(passed, 5.0 + 10 * np.abs(cand[:, :, 0, 3]), np.inf).astype(np.float32)
    z8, z16 = np.zeros((n, c), np.int8), np.zeros((n, c), np.int16)
    t = {"index": np.arange(n), "object_id": rng.integers(0, len(OBJECT_NAMES), n),
         "initial_pose": _pose(rng, n), "target_pose": _pose(rng, n),
         "initial_pose_idx": np.zeros(n), "target_pose_idx": np.ones(n),
         "candidate_pose": cand, "candidate_pose_idx": z8, "candidate_yaw": np.zeros((n, c)),
         "passed": passed, "cost": cost, "reason": np.where(passed, 0, 1).astype(np.int8),
         "grasp1": np.where(passed, 0, -1) + z16, "grasp2": np.where(passed, 0, -1) + z16,
         "direct_passed": np.zeros(n, bool), "direct_reason": np.ones(n), "draws": np.ones(n),
         "cpu_seconds": np.zeros(n), "ompl_calls": np.zeros(n), "ompl_solved": np.zeros(n),
         "guard_hits": np.zeros(n), "straight": np.zeros(n)}
    return {k: np.asarray(v).astype(dt) for k, (dt, _) in tables.FIELDS.items() for v in [t[k]]}


def write_folder(folder: str, n_train: int = 48, n_test: int = 16, seed: int = 0, n_dqn: int = 0,
                 n_test2: int = 0) -> str:
    """Write train.npz, test.npz (and dqn.npz / test2.npz if ``n_dqn`` / ``n_test2``) and
    manifest.json (schema of the generator) into ``folder``."""
    os.makedirs(folder, exist_ok=True)
    splits = {}
    sizes = (("train", n_train), ("test", n_test)) + ((("dqn", n_dqn),) if n_dqn else ()) + \
        ((("test2", n_test2),) if n_test2 else ())
    for i, (split, n) in enumerate(sizes):
        path = os.path.join(folder, f"{split}.npz")
        tables.save_table(path, make_table(seed + i, n))
        splits[split] = {"sha256": file_sha256(path), "num_samples": n}
    manifest = {"splits": splits, "object_names": list(OBJECT_NAMES),
                "object_set_hash": object_set_hash(get_objects()),
                "objects_source": "built-in (tasks/reorientation/objects.py)", "synthetic": True}
    with open(os.path.join(folder, "manifest.json"), "w") as f:
        json.dump(manifest, f)
    return folder


def write_outcomes(folder: str, tables_dir: str, seed: int = 0, fail: float = 0.3) -> str:
    """Physics outcomes in the shipped schema for every passing candidate of ``tables_dir``:
    a ``fail`` fraction (drawn with ``seed``) failed in MuJoCo. No mujoco needed."""
    os.makedirs(folder, exist_ok=True)
    rng = np.random.default_rng(seed)
    splits = {}
    for split in ("train", "test"):
        name = f"{split}.npz"
        table = tables.load_table(os.path.join(tables_dir, name))
        r, c = np.nonzero(table["passed"])
        success = rng.random(len(r)) >= fail
        arrays = {"plan_index": table["index"][r].astype(np.int64), "plan_candidate": c.astype(np.int64),
                  "executed": np.ones(len(r), bool), "success": success,
                  "reason": np.where(success, 0, 1).astype(np.int8)}
        path = os.path.join(folder, f"{split}.outcomes.npz")
        np.savez_compressed(path, **arrays)
        splits[split] = {"sha256": file_sha256(path),
                         "tables_sha256": {name: file_sha256(os.path.join(tables_dir, name))}}
    with open(os.path.join(folder, "manifest.json"), "w") as f:
        json.dump({"schema": "fapl-jax/reorientation-physics/1", "splits": splits, "synthetic": True}, f)
    return folder
