"""Re-certify stored plans independently of the planner: every state, FCL only, zero margin.

    python -m tasks.reorientation.verify --tables data/reorientation/tables [--split test] [--sample N]

For each stored plan (the `feasibility.SEGMENTS` waypoint arrays of a passing candidate, from
``<split>.plans.npz``) the straight joint edges between waypoints are stepped at ``--resolution``
(default 0.005 rad, max joint step) and every state is checked with FCL objects built here — not
the planner's NumPy checks or its `MeshChecker` — on the exact geometry with no margin: arm
capsules and gripper boxes vs the table top, the obstacles and each other; on free / approach
segments the arm and open gripper vs the object resting at its placement; on lift / carry
segments the object held by the stored grasp vs the obstacles, the arm links and the table (its
hull may dip `workcell.LIFT_TABLE_TOL` below z = 0 only on a lift / lowering). A violation is a
state in contact; the report lists each with the segment, the body pair and the penetration
depth FCL reports. Exit status 1 if there is any violation.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import fcl
import numpy as np

from . import robot as rb
from . import workcell as wc
from .feasibility import SEGMENTS, dense
from .kinematics import fk_frames
from .objects import get_objects
from .tables import TableError, load_plans, load_table, plans_path

_REQ = fcl.CollisionRequest(num_max_contacts=1, enable_contact=True)


def _depth(a: fcl.CollisionObject, b: fcl.CollisionObject) -> float | None:
    """Penetration depth (m) if ``a`` and ``b`` touch, else None."""
    res = fcl.CollisionResult()
    if fcl.collide(a, b, _REQ, res) == 0:
        return None
    return float(max([c.penetration_depth for c in res.contacts], default=0.0))


def _tf(R: np.ndarray, t: np.ndarray) -> fcl.Transform:
    return fcl.Transform(np.ascontiguousarray(R), np.ascontiguousarray(t))


class Scene:
    """FCL bodies of the robot, the obstacles and the table (a box under z = 0), built once."""

    def __init__(self):
        self.lengths = wc.link_lengths()
        self.links = [fcl.CollisionObject(fcl.Capsule(r, L)) for r, L in zip(rb.LINK_RADII, self.lengths)]
        self.grip = [fcl.CollisionObject(fcl.Box(*(2 * h))) for _, h in wc.GRIPPER_BOXES]
        self.env = {}
        for name, (lo, hi) in zip(wc.ENV_NAMES, wc.ENV_BOXES):
            o = fcl.CollisionObject(fcl.Box(*(hi - lo)))
            o.setTransform(_tf(np.eye(3), (lo + hi) / 2))
            self.env[name] = o

    def place_robot(self, F: np.ndarray) -> None:
        """Move the robot bodies to FK frames ``F [7, 4, 4]``."""
        p0, p1 = rb.link_segments(F[None])
        for k, o in enumerate(self.links):
            T = wc.capsule_pose(p0[0, k], p1[0, k])
            o.setTransform(_tf(T[:3, :3], T[:3, 3]))
        R, gc = rb.gripper_frames(F[None])
        for g, o in enumerate(self.grip):
            o.setTransform(_tf(R[0], gc[0, g]))

    def robot_bodies(self):
        return [(n, o) for n, o in zip(rb.LINK_NAMES, self.links)] + list(zip(rb.GRIPPER_NAMES, self.grip))

    def robot_contacts(self) -> list[tuple[str, str, float]]:
        """(body, body, depth) of every robot contact with the table, obstacles or itself."""
        out = []
        bodies = self.robot_bodies()
        for name, o in bodies[1:]:                              # the base stands on the table
            for env_name, e in self.env.items():
                d = _depth(o, e)
                if d is not None:
                    out.append((name, env_name, d))
        pairs = [(rb.LINK_NAMES[i], self.links[i], rb.LINK_NAMES[j], self.links[j]) for i, j in rb.SELF_LINK_PAIRS]
        pairs += [(rb.LINK_NAMES[k], self.links[k], gn, go) for k in rb.SELF_GRIPPER_LINKS
                  for gn, go in zip(rb.GRIPPER_NAMES, self.grip)]
        for na, a, nb, b in pairs:
            d = _depth(a, b)
            if d is not None:
                out.append((na, nb, d))
        return out


def verify_plan(scene: Scene, obj: fcl.CollisionObject, hull: np.ndarray, plans: dict, p: int,
                poses: dict, resolution: float) -> list[dict]:
    """Violations of plan ``p`` (dicts: segment, state, bodies, depth); ``poses`` maps
    init / cand / target to object placements ``[4, 4]``."""
    off = plans["seg_offset"][p]
    G = plans["grasp_pose"][p].astype(np.float64)
    out = []
    for s, (kind, ctx) in enumerate(SEGMENTS):
        q = dense(plans["waypoints"][off[s]:off[s + 1]].astype(np.float64), resolution)
        F = fk_frames(q)
        for n in range(len(q)):
            scene.place_robot(F[n])
            hits = scene.robot_contacts()
            if kind in ("free", "approach"):
                W = poses[ctx]
                obj.setTransform(_tf(W[:3, :3], W[:3, 3]))
                hits += [(b, "object", d) for b, o in scene.robot_bodies() if (d := _depth(o, obj)) is not None]
            else:
                W = F[n, 6] @ wc.T_FLANGE_TCP @ np.linalg.inv(G[ctx - 1])
                obj.setTransform(_tf(W[:3, :3], W[:3, 3]))
                hits += [("object", en, d) for en, e in scene.env.items() if en != "table"
                         and (d := _depth(obj, e)) is not None]
                hits += [("object", ln, d) for ln, lo in zip(rb.LINK_NAMES, scene.links)
                         if (d := _depth(obj, lo)) is not None]
                zmin = float((hull @ W[:3, :3].T + W[:3, 3])[:, 2].min())
                floor = -wc.LIFT_TABLE_TOL if kind == "lift" else 0.0
                if zmin < floor:
                    hits.append(("object", "table", -zmin))
            out += [{"segment": s, "kind": kind, "state": n, "bodies": [a, b], "depth_m": round(d, 5)}
                    for a, b, d in hits]
    return out


def verify(tables: str, split: str, sample: int | None, seed: int, resolution: float,
           objects_dir: str | None = None) -> dict:
    """Re-check the plans of one split (all, or ``sample`` of them drawn with ``seed``); a report dict."""
    path = os.path.join(tables, f"{split}.npz")
    t = load_table(path)
    plans = load_plans(plans_path(path), t)
    objects = get_objects(objects_dir)
    P = len(plans["plan_index"])
    chosen = np.arange(P) if sample is None or sample >= P else np.sort(
        np.random.default_rng(seed).choice(P, sample, replace=False))
    row = {int(i): r for r, i in enumerate(t["index"])}
    scene, cache = Scene(), {}
    t0 = time.time()
    violations, states = [], 0
    for p in chosen:
        r = row[int(plans["plan_index"][p])]
        j = int(plans["plan_candidate"][p])
        oid = int(t["object_id"][r])
        if oid not in cache:
            m = objects[oid].mesh
            bvh = fcl.BVHModel()
            bvh.beginModel(len(m.vertices), len(m.faces))
            bvh.addSubModel(np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int32))
            bvh.endModel()
            cache[oid] = (fcl.CollisionObject(bvh), np.asarray(m.convex_hull.vertices))
        obj, hull = cache[oid]
        poses = {"init": t["initial_pose"][r].astype(np.float64), "cand": t["candidate_pose"][r, j].astype(np.float64),
                 "target": t["target_pose"][r].astype(np.float64)}
        for v in verify_plan(scene, obj, hull, plans, int(p), poses, resolution):
            violations.append(dict(v, sample=int(t["index"][r]), candidate=j))
        off = plans["seg_offset"][p]
        states += sum(len(dense(plans["waypoints"][off[s]:off[s + 1]].astype(np.float64), resolution))
                      for s in range(len(SEGMENTS)))
    bad = sorted({(v["sample"], v["candidate"]) for v in violations})
    import hashlib
    digest = {os.path.basename(f): hashlib.sha256(open(f, "rb").read()).hexdigest() for f in (path, plans_path(path))}
    return {"tables": tables, "split": split, "sha256": digest, "sample_seed": seed,
            "plans_total": P, "plans_checked": int(len(chosen)),
            "states_checked": int(states), "resolution_rad": resolution, "margin_m": 0.0,
            "plans_with_violations": len(bad), "violations": violations[:50],
            "max_depth_m": max([v["depth_m"] for v in violations], default=0.0),
            "seconds": round(time.time() - t0, 1)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m tasks.reorientation.verify", description=__doc__.split("\n\n")[0])
    p.add_argument("--tables", default="data/reorientation/tables", help="folder with <split>.npz + <split>.plans.npz")
    p.add_argument("--split", choices=["train", "test"], default="test")
    p.add_argument("--sample", type=int, default=None, help="check N plans drawn at random (default: all)")
    p.add_argument("--seed", type=int, default=0, help="seed of the --sample draw")
    p.add_argument("--resolution", type=float, default=0.005, help="max joint step (rad) between checked states")
    p.add_argument("--objects", default=None, help="the --objects folder the tables were generated with")
    p.add_argument("--json", default=None, help="also write the report here")
    a = p.parse_args(argv)
    if a.sample is not None and a.sample < 1:
        p.error(f"--sample must be >= 1 (got {a.sample})")
    if not 0 < a.resolution <= 0.05:
        p.error(f"--resolution must be in (0, 0.05] rad (got {a.resolution})")
    try:
        rep = verify(a.tables, a.split, a.sample, a.seed, a.resolution, a.objects)
    except (TableError, FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    text = json.dumps(rep, indent=1)
    print(text)
    if a.json:
        from fapl_jax.artifacts import atomic_write
        atomic_write(a.json, lambda f: f.write((text + "\n").encode()))
    return 1 if rep["plans_with_violations"] else 0


if __name__ == "__main__":
    sys.exit(main())
