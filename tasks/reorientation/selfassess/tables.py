"""On-disk tables: the npz schema, atomic writes, and a validating loader with one-line errors.

A table (a shard or a merged split) is an ``.npz`` without pickled objects holding, for ``N``
samples and ``C = 25`` candidates:

    index [N] int64             sample index i (the job's identity: sample i depends on (seed, i))
    object_id [N] int16         index into the manifest's ``object_names``
    initial_pose, target_pose [N, 4, 4] float32     world poses of the object
    initial_pose_idx, target_pose_idx [N] int8       stable-pose indices
    candidate_pose [N, C, 4, 4] float32, candidate_pose_idx [N, C] int8, candidate_yaw [N, C] float32
    passed [N, C] bool, cost [N, C] float32 (inf where not passed), reason [N, C] int8 (REASON codes)
    grasp1, grasp2 [N, C] int16 (grasp indices, -1 where not passed)
    direct_passed [N] bool, direct_reason [N] int8, draws [N] int16
    cpu_seconds [N] float32, ompl_calls, ompl_solved, guard_hits, straight [N] int32
    schema_version [] int32
"""

from __future__ import annotations

import json
import os

import numpy as np

from fapl_jax.files import atomic_write, file_sha256

SCHEMA_VERSION = 1
SHIPPED = "data/reorientation/tables"   # the tables every tool reads by default (relative to the checkout)
from .layout import NUM_CANDIDATES  # noqa: E402,F401 (re-exported)

# name -> (dtype, trailing shape)
FIELDS: dict[str, tuple[str, tuple[int, ...]]] = {
    "index": ("int64", ()),
    "object_id": ("int16", ()),
    "initial_pose": ("float32", (4, 4)),
    "target_pose": ("float32", (4, 4)),
    "initial_pose_idx": ("int8", ()),
    "target_pose_idx": ("int8", ()),
    "candidate_pose": ("float32", (NUM_CANDIDATES, 4, 4)),
    "candidate_pose_idx": ("int8", (NUM_CANDIDATES,)),
    "candidate_yaw": ("float32", (NUM_CANDIDATES,)),
    "passed": ("bool", (NUM_CANDIDATES,)),
    "cost": ("float32", (NUM_CANDIDATES,)),
    "reason": ("int8", (NUM_CANDIDATES,)),
    "grasp1": ("int16", (NUM_CANDIDATES,)),
    "grasp2": ("int16", (NUM_CANDIDATES,)),
    "direct_passed": ("bool", ()),
    "direct_reason": ("int8", ()),
    "draws": ("int16", ()),
    "cpu_seconds": ("float32", ()),
    "ompl_calls": ("int32", ()),
    "ompl_solved": ("int32", ()),
    "guard_hits": ("int32", ()),
    "straight": ("int32", ()),
}


class TableError(ValueError):
    """A table file is missing, corrupted or does not match the schema (message is one line)."""


def samples_to_table(samples: list) -> dict[str, np.ndarray]:
    """Stack `feasibility.Sample` results (with their ``index`` attribute set) into table arrays."""
    def col(f):
        return [f(s) for s in samples]
    t = {
        "index": col(lambda s: s.index),
        "object_id": col(lambda s: s.object_id),
        "initial_pose": col(lambda s: s.initial),
        "target_pose": col(lambda s: s.target),
        "initial_pose_idx": col(lambda s: s.init_pose),
        "target_pose_idx": col(lambda s: s.target_pose),
        "candidate_pose": col(lambda s: s.candidate),
        "candidate_pose_idx": col(lambda s: s.cand_pose_idx),
        "candidate_yaw": col(lambda s: s.cand_yaw),
        "passed": col(lambda s: s.passed),
        "cost": col(lambda s: s.cost),
        "reason": col(lambda s: s.reason),
        "grasp1": col(lambda s: s.grasp1),
        "grasp2": col(lambda s: s.grasp2),
        "direct_passed": col(lambda s: s.direct_passed),
        "direct_reason": col(lambda s: s.direct_reason),
        "draws": col(lambda s: s.draws),
        "cpu_seconds": col(lambda s: s.seconds),
        "ompl_calls": col(lambda s: s.stats.ompl_calls),
        "ompl_solved": col(lambda s: s.stats.ompl_solved),
        "guard_hits": col(lambda s: s.stats.guard_hits),
        "straight": col(lambda s: s.stats.straight),
    }
    out = {}
    for k, (dt, shape) in FIELDS.items():
        a = np.asarray(t[k])
        out[k] = a.reshape((len(samples),) + shape).astype(dt)
    return out


def concat(tables: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Concatenate tables along the sample axis and sort by ``index``."""
    out = {k: np.concatenate([t[k] for t in tables]) for k in FIELDS}
    order = np.argsort(out["index"], kind="stable")
    return {k: v[order] for k, v in out.items()}


def save_table(path: str, table: dict[str, np.ndarray]) -> None:
    """Validate and write a table atomically (compressed npz, no pickle)."""
    validate(table, path)
    arrays = dict(table, schema_version=np.int32(SCHEMA_VERSION))
    atomic_write(path, lambda f: np.savez_compressed(f, **arrays))


def save_json(path: str, obj: dict) -> None:
    """Write a JSON document atomically."""
    atomic_write(path, lambda f: f.write((json.dumps(obj, indent=1, sort_keys=False) + "\n").encode()))


def validate(t: dict[str, np.ndarray], path: str) -> None:
    """Raise `TableError` (one line, naming ``path``) if ``t`` breaks the schema."""
    missing = [k for k in FIELDS if k not in t]
    if missing:
        raise TableError(f"{path}: missing fields {missing}; regenerate it with python -m tasks.reorientation.generate")
    n = len(t["index"])
    for k, (dt, shape) in FIELDS.items():
        a = t[k]
        if a.shape != (n,) + shape or a.dtype != np.dtype(dt):
            raise TableError(f"{path}: field {k!r} is {a.dtype}{list(a.shape)}, expected {dt}{[n, *shape]}; "
                             f"regenerate it with python -m tasks.reorientation.generate")
    for k in ("initial_pose", "target_pose", "candidate_pose", "candidate_yaw"):
        if not np.all(np.isfinite(t[k])):
            raise TableError(f"{path}: field {k!r} has NaN/inf; regenerate it")
    if np.any(np.isnan(t["cost"])) or np.any(np.isfinite(t["cost"]) != t["passed"]):
        raise TableError(f"{path}: cost must be finite exactly where passed (inf elsewhere, no NaN); regenerate it")
    if np.any((t["reason"] == 0) != t["passed"]):
        raise TableError(f"{path}: reason 0 (passed) disagrees with 'passed'; regenerate it")
    if len(np.unique(t["index"])) != n:
        raise TableError(f"{path}: duplicate sample indices; delete it and regenerate")


def load_table(path: str) -> dict[str, np.ndarray]:
    """Load and validate a table (``allow_pickle=False``); any problem is a one-line `TableError`."""
    if not os.path.isfile(path):
        raise TableError(f"{path}: no such file; generate it with python -m tasks.reorientation.generate")
    try:
        with np.load(path, allow_pickle=False) as z:
            t = {k: z[k] for k in z.files}
    except Exception as e:  # zip/npy corruption shows up as many exception types
        raise TableError(f"{path}: unreadable ({type(e).__name__}: {str(e).splitlines()[0][:80]}); "
                         f"delete it and rerun the generator (it resumes)") from None
    v = t.pop("schema_version", None)
    if v is None or int(v) != SCHEMA_VERSION:
        raise TableError(f"{path}: schema_version {None if v is None else int(v)} != {SCHEMA_VERSION}; regenerate it")
    validate(t, path)
    return t


def load_split(split: str, folder: str = SHIPPED) -> tuple[dict[str, np.ndarray], dict]:
    """Load a shipped split and check it against ``manifest.json`` (sha256 and sample count)."""
    mpath = os.path.join(folder, "manifest.json")
    if not os.path.isfile(mpath):
        raise TableError(f"{mpath}: no manifest; generate the tables with python -m tasks.reorientation.generate")
    try:
        with open(mpath) as f:
            manifest = json.load(f)
    except json.JSONDecodeError as e:
        raise TableError(f"{mpath}: not valid JSON ({e.msg} at line {e.lineno}); regenerate the tables") from None
    entry = manifest.get("splits", {}).get(split)
    if entry is None:
        raise TableError(f"{mpath}: no split {split!r} (have {sorted(manifest.get('splits', {}))}); generate it")
    path = os.path.join(folder, f"{split}.npz")
    if not os.path.isfile(path) or file_sha256(path) != entry.get("sha256"):
        raise TableError(f"{path}: sha256 does not match {mpath}; the file changed after generation, regenerate it")
    t = load_table(path)
    if len(t["index"]) != entry.get("num_samples"):
        raise TableError(f"{path}: {len(t['index'])} samples but the manifest says {entry.get('num_samples')}")
    return t, manifest


def check_geometry(manifest: dict, where: str, object_hash: str | None = None, arm_hash: str | None = None,
                   allow: bool = False) -> list[str]:
    """Refuse tables made on other geometry than this checkout rebuilds: one-line `TableError`
    naming both hashes (the object set's, and the arm model's where ``arm_hash`` is given). With
    ``allow`` the mismatches are returned as warnings instead."""
    problems = []
    if object_hash is not None and manifest.get("object_set_hash") != object_hash:
        problems.append(f"object-set hash {str(manifest.get('object_set_hash'))[:12]} in the tables, "
                        f"{object_hash[:12]} from the meshes rebuilt here")
    stored_arm = manifest.get("parameters", {}).get("arm_model_sha256")
    if arm_hash is not None and stored_arm != arm_hash:
        problems.append(f"arm-model hash {str(stored_arm)[:12]} in the tables, {arm_hash[:12]} in "
                        "data/reorientation/arm_capsules.json")
    if problems and not allow:
        raise TableError(f"{where}: made on other geometry ({'; '.join(problems)}); install by "
                         "requirements.lock and regenerate, or pass --allow-other-geometry")
    return problems


def read_manifest(folder: str) -> dict:
    """``folder/manifest.json``, or a one-line `TableError`."""
    mpath = os.path.join(folder, "manifest.json")
    try:
        with open(mpath) as f:
            return json.load(f)
    except FileNotFoundError:
        raise TableError(f"{mpath}: no manifest; generate the tables with python -m tasks.reorientation.generate") from None
    except json.JSONDecodeError as e:
        raise TableError(f"{mpath}: not valid JSON ({e.msg} at line {e.lineno}); regenerate the tables") from None


# ------------------------------------------------------------------ plans (the certified motions of every passing candidate)
PLAN_FIELDS: dict[str, tuple[str, tuple[int, ...]]] = {
    "plan_index": ("int64", ()),            # [P] sample index (matches the table's ``index``)
    "plan_candidate": ("int8", ()),         # [P] candidate j
    "grasp_pose": ("float32", (2, 4, 4)),   # [P, 2, 4, 4] TCP pose in the object frame of grasp1, grasp2
    "seg_offset": ("int64", ()),            # [P, S + 1] offsets of the S segments into ``waypoints``
}
PLANS_SCHEMA_VERSION = 1


def plans_path(table_path: str) -> str:
    """The plans file beside a table: ``x/test.npz -> x/test.plans.npz``."""
    return table_path[:-4] + ".plans.npz" if table_path.endswith(".npz") else table_path + ".plans.npz"


def samples_to_plans(samples: list, num_segments: int) -> dict[str, np.ndarray]:
    """The plans of `feasibility.Sample` results: per passing candidate its ``num_segments``
    waypoint arrays, concatenated into ``waypoints [M, 6] float32`` with ``seg_offset``."""
    idx, cand, gp, offs, wps, n = [], [], [], [], [], 0
    for s in samples:
        for j, segs in s.plans or []:
            assert len(segs) == num_segments
            idx.append(s.index), cand.append(j), gp.append(s.grasp_poses[j])
            lens = [len(w) for w in segs]
            offs.append(n + np.concatenate([[0], np.cumsum(lens)]))
            wps.extend(segs)
            n += sum(lens)
    return {
        "plan_index": np.asarray(idx, np.int64),
        "plan_candidate": np.asarray(cand, np.int8),
        "grasp_pose": np.asarray(gp, np.float32).reshape(-1, 2, 4, 4),
        "seg_offset": np.asarray(offs, np.int64).reshape(-1, num_segments + 1),
        "waypoints": (np.concatenate(wps).astype(np.float32) if wps else np.zeros((0, 6), np.float32)),
    }


def validate_plans(p: dict[str, np.ndarray], path: str, table: dict | None = None) -> None:
    """Raise `TableError` (one line, naming ``path``) if plans ``p`` break the schema or, given the
    ``table``, do not match its passing candidates one to one."""
    for k in list(PLAN_FIELDS) + ["waypoints"]:
        if k not in p:
            raise TableError(f"{path}: missing field {k!r}; regenerate the tables")
    n = len(p["plan_index"])
    wp, off = p["waypoints"], p["seg_offset"]
    if wp.dtype != np.float32 or wp.ndim != 2 or wp.shape[1] != 6 or not np.all(np.isfinite(wp)):
        raise TableError(f"{path}: 'waypoints' must be finite float32 [M, 6]; regenerate the tables")
    if off.ndim != 2 or len(off) != n or len(p["plan_candidate"]) != n or p["grasp_pose"].shape != (n, 2, 4, 4):
        raise TableError(f"{path}: plan arrays disagree in length; regenerate the tables")
    if n and (np.any(np.diff(off, axis=1) < 1) or off.min() < 0 or off.max() > len(wp)):
        raise TableError(f"{path}: 'seg_offset' is not increasing within [0, {len(wp)}]; regenerate the tables")
    if table is not None:
        r, c = np.nonzero(table["passed"])
        want = set(zip(table["index"][r].tolist(), c.tolist()))
        have = set(zip(p["plan_index"].tolist(), p["plan_candidate"].tolist()))
        if want != have or len(have) != n:
            raise TableError(f"{path}: {n} plans for {len(want)} passing candidates (or not the same ones); "
                             f"regenerate the tables")


def concat_plans(plans: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Concatenate plans (shifting the offsets), sorted by (sample index, candidate)."""
    shift, parts = 0, []
    for p in plans:
        parts.append(dict(p, seg_offset=p["seg_offset"] + shift))
        shift += len(p["waypoints"])
    out = {k: np.concatenate([q[k] for q in parts]) for k in PLAN_FIELDS}
    wp = np.concatenate([q["waypoints"] for q in parts])
    order = np.lexsort((out["plan_candidate"], out["plan_index"]))
    out = {k: v[order] for k, v in out.items()}
    # re-pack the waypoints in the new order so offsets stay increasing
    segs = [wp[a:b] for a, b in zip(out["seg_offset"][:, 0], out["seg_offset"][:, -1])]
    base = np.concatenate([[0], np.cumsum([len(s) for s in segs])])[:-1]
    out["seg_offset"] = out["seg_offset"] - out["seg_offset"][:, :1] + base[:, None]
    out["waypoints"] = np.concatenate(segs) if segs else np.zeros((0, 6), np.float32)
    return out


def save_plans(path: str, plans: dict[str, np.ndarray]) -> None:
    """Validate and write plans atomically (compressed npz)."""
    validate_plans(plans, path)
    arrays = dict(plans, plans_schema_version=np.int32(PLANS_SCHEMA_VERSION))
    atomic_write(path, lambda f: np.savez_compressed(f, **arrays))


def load_plans(path: str, table: dict | None = None) -> dict[str, np.ndarray]:
    """Load and validate a plans file (against ``table`` if given); one-line `TableError`s."""
    if not os.path.isfile(path):
        raise TableError(f"{path}: no such file; regenerate the tables (the generator writes it beside them)")
    try:
        with np.load(path, allow_pickle=False) as z:
            p = {k: z[k] for k in z.files}
    except Exception as e:  # zip/npy corruption shows up as many exception types
        raise TableError(f"{path}: unreadable ({type(e).__name__}); regenerate the tables") from None
    v = p.pop("plans_schema_version", None)
    if v is None or int(v) != PLANS_SCHEMA_VERSION:
        raise TableError(f"{path}: plans_schema_version {None if v is None else int(v)} != {PLANS_SCHEMA_VERSION}")
    validate_plans(p, path, table)
    return p
