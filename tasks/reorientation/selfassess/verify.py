"""Re-certify stored plans independently of the planner: every state, FCL only, zero margin.

    python -m tasks.reorientation.verify --tables data/reorientation/tables [--split test] [--sample N]

For each stored plan (the `layout.SEGMENTS` waypoint arrays of a passing candidate, from
``<split>.plans.npz``) the straight joint edges between waypoints are stepped at ``--resolution``
(default 0.005 rad, max joint step) and every state is checked with FCL objects built here — not
the planner's NumPy checks or its `MeshChecker` — on the exact geometry with no margin: arm
capsules and gripper boxes vs the table top, the obstacles and each other; on free / approach
segments the arm and open gripper vs the object resting at its placement; on lift / carry
segments the object held by the stored grasp vs the obstacles, the arm links and the table (its
hull may dip `workcell.LIFT_TABLE_TOL` below z = 0 only on a lift / lowering). A violation is a
state in contact; the report lists each with the segment, the body pair and the penetration
depth FCL reports. Exit status 1 if there is any violation.

With ``--meshes DIR`` (a folder in the layout of ``../shared/reference/ur5``: base.stl ...
wrist3.stl, default_kinematics.yaml) the arm is the real UR5 collision meshes instead of the
planner's capsules (`MeshScene`; the forearm at both quoted elbow offsets), self contacts are
checked on every link pair ur5.srdf does not disable and between the gripper and every link but
wrist 3 (which carries it): a check of the plans that does not rest on the planner's arm model.
Tables whose object set (or, without ``--meshes``, arm model) differs from what this checkout
builds are refused unless ``--allow-other-geometry``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import fcl
import numpy as np

from fapl_jax.errors import UserError

from . import robot as rb
from . import workcell as wc
from .feasibility import dense
from .seeds import SPLIT_ID
from .layout import SEGMENTS
from .kinematics import fk_frames
from .objects import get_objects, object_set_hash
from .tables import SHIPPED, TableError, check_geometry, load_plans, load_table, plans_path, read_manifest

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

    def arm_bodies(self):
        return list(zip(rb.LINK_NAMES, self.links))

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


def _bvh(V: np.ndarray, F: np.ndarray) -> fcl.CollisionObject:
    m = fcl.BVHModel()
    m.beginModel(len(V), len(F))
    m.addSubModel(np.asarray(V, np.float64), np.asarray(F, np.int32))
    m.endModel()
    return fcl.CollisionObject(m)


class MeshScene(Scene):
    """`Scene` with the real UR5 link meshes (from a reference folder) in place of the capsules."""

    def __init__(self, folder: str):
        super().__init__()
        from . import arm_reference as ar
        self.mesh_links, self.mesh_names, self.mesh_body, self.mesh_T = [], [], [], []
        for b, e, C, m in ar.link_placements(folder):
            self.mesh_links.append(_bvh(m.vertices, m.faces))
            self.mesh_names.append(ar.LINK_NAMES[b] if e is None else f"forearm@{e:g}")
            self.mesh_body.append(b)
            self.mesh_T.append(C)
        link = [n.split("@")[0] for n in self.mesh_names]
        self.self_pairs = [(i, j) for i in range(len(link)) for j in range(len(link))
                           if (link[i], link[j]) in rb.SRDF_ENABLED]
        self.grip_links = [i for i, n in enumerate(link) if n != "wrist3"]

    def place_robot(self, F: np.ndarray) -> None:
        for o, b, T in zip(self.mesh_links, self.mesh_body, self.mesh_T):
            W = F[b] @ T
            o.setTransform(_tf(W[:3, :3], W[:3, 3]))
        R, gc = rb.gripper_frames(F[None])
        for g, o in enumerate(self.grip):
            o.setTransform(_tf(R[0], gc[0, g]))

    def robot_bodies(self):
        return list(zip(self.mesh_names, self.mesh_links)) + list(zip(rb.GRIPPER_NAMES, self.grip))

    def arm_bodies(self):
        return list(zip(self.mesh_names, self.mesh_links))

    def robot_contacts(self) -> list[tuple[str, str, float]]:
        out = []
        for name, o in self.robot_bodies():
            if name == "base":                                   # stands on the table
                continue
            out += [(name, en, d) for en, e in self.env.items() if (d := _depth(o, e)) is not None]
        pairs = [(self.mesh_names[i], self.mesh_links[i], self.mesh_names[j], self.mesh_links[j]) for i, j in self.self_pairs]
        pairs += [(self.mesh_names[k], self.mesh_links[k], gn, go) for k in self.grip_links
                  for gn, go in zip(rb.GRIPPER_NAMES, self.grip)]
        return out + [(na, nb, d) for na, a, nb, b in pairs if (d := _depth(a, b)) is not None]


def verify_plan(scene: Scene, obj: fcl.CollisionObject, hull: np.ndarray, plans: dict, p: int,
                poses: dict, resolution: float) -> list[dict]:
    """Violations of plan ``p`` (dicts: segment, state, bodies, depth); ``poses`` maps
    init / cand / target to object placements ``[4, 4]``."""
    off = plans["seg_offset"][p]
    G = plans["grasp_pose"][p].astype(np.float64)
    out = []
    for s, (_, kind, ctx, _) in enumerate(SEGMENTS):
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
                hits += [("object", ln, d) for ln, lo in scene.arm_bodies() if (d := _depth(obj, lo)) is not None]
                zmin = float((hull @ W[:3, :3].T + W[:3, 3])[:, 2].min())
                floor = -wc.LIFT_TABLE_TOL if kind == "lift" else 0.0
                if zmin < floor:
                    hits.append(("object", "table", -zmin))
            out += [{"segment": s, "kind": kind, "state": n, "bodies": [a, b], "depth_m": round(d, 5)}
                    for a, b, d in hits]
    return out


def verify(tables: str, split: str, sample: int | None, seed: int, resolution: float,
           objects_dir: str | None = None, meshes: str | None = None, allow_other: bool = False,
           show_progress: bool = False) -> dict:
    """Re-check the plans of one split (all, or ``sample`` of them drawn with ``seed``; more
    than the split holds is refused) on the capsules, or on the real link meshes of the folder
    ``meshes``; a report dict (``show_progress``: a bar over the plans on stderr)."""
    from fapl_jax.files import file_sha256
    from tasks.commands import checks as cc
    from tasks.commands import progress
    from tasks.commands.tool import checkout_relative

    path = os.path.join(tables, f"{split}.npz")
    try:
        manifest = read_manifest(tables)
        t = load_table(path)
        plans = load_plans(plans_path(path), t)
        objects = get_objects(objects_dir)
        warnings = check_geometry(manifest, tables, object_set_hash(objects), None if meshes else rb.ARM_MODEL_SHA256,
                                  allow=allow_other)
    except (TableError, FileNotFoundError, ValueError) as e:
        raise UserError(str(e)) from None
    P = len(plans["plan_index"])
    cc.at_most("--sample", sample, P, f"the {P} plans of the {split} split")
    chosen = np.arange(P) if sample is None else np.sort(np.random.default_rng(seed).choice(P, sample, replace=False))
    row = {int(i): r for r, i in enumerate(t["index"])}
    scene, cache = (Scene() if meshes is None else MeshScene(meshes)), {}
    t0 = time.time()
    violations, states = [], 0
    with progress.bar(len(chosen), f"verifying {split} plans", unit="plan", disable=not show_progress) as bar:
        for p in chosen:
            r = row[int(plans["plan_index"][p])]
            j = int(plans["plan_candidate"][p])
            oid = int(t["object_id"][r])
            if oid not in cache:
                m = objects[oid].mesh
                cache[oid] = (_bvh(m.vertices, m.faces), np.asarray(m.convex_hull.vertices))
            obj, hull = cache[oid]
            poses = {"init": t["initial_pose"][r].astype(np.float64), "cand": t["candidate_pose"][r, j].astype(np.float64),
                     "target": t["target_pose"][r].astype(np.float64)}
            for v in verify_plan(scene, obj, hull, plans, int(p), poses, resolution):
                violations.append(dict(v, sample=int(t["index"][r]), candidate=j))
            off = plans["seg_offset"][p]
            states += sum(len(dense(plans["waypoints"][off[s]:off[s + 1]].astype(np.float64), resolution))
                          for s in range(len(SEGMENTS)))
            bar.update(1)
    bad = sorted({(v["sample"], v["candidate"]) for v in violations})
    digest = {os.path.basename(f): file_sha256(f) for f in (path, plans_path(path))}
    return {"tables": checkout_relative(tables), "split": split, "sha256": digest, "sample_seed": seed,
            "arm": "capsules (data/reorientation/arm_capsules.json)" if meshes is None else
                   f"meshes in {checkout_relative(meshes)}",
            "geometry_warnings": warnings,
            "plans_total": P, "plans_checked": int(len(chosen)),
            "states_checked": int(states), "resolution_rad": resolution, "margin_m": 0.0,
            "plans_with_violations": len(bad), "violations": violations[:50],
            "max_depth_m": max([v["depth_m"] for v in violations], default=0.0),
            "seconds": round(time.time() - t0, 1)}


PROG = "python -m tasks.reorientation.verify"


def parse(argv):
    from tasks.commands.checks import OneLineParser, show_defaults
    from tasks.commands.tool import add_tool_flags

    p = OneLineParser(prog=PROG, description=__doc__.split("\n\n")[0])
    p.add_argument("--tables", default=SHIPPED, help="folder with <split>.npz + <split>.plans.npz")
    p.add_argument("--split", choices=sorted(SPLIT_ID), default="test")
    p.add_argument("--sample", type=int, default=None, help="check N plans drawn at random (default: all; at most the split's plans)")
    p.add_argument("--seed", type=int, default=0, help="seed of the --sample draw")
    p.add_argument("--resolution", type=float, default=0.005, help="max joint step (rad) between checked states, in (0, 0.05]")
    p.add_argument("--objects", default=None, help="the --objects folder the tables were generated with")
    p.add_argument("--meshes", default=None, help="check the real UR5 link meshes of this folder (the layout of "
                   "../shared/reference/ur5) instead of the planner's capsules")
    p.add_argument("--allow-other-geometry", action="store_true",
                   help="check tables whose object set / arm model differs from this checkout's (warned in the report)")
    p.add_argument("--json", default=None, help="also write the report here")
    add_tool_flags(p, writes="--json")
    show_defaults(p)
    return p.parse_args(argv)


def check_args(a) -> None:
    """Every flag, path and mesh before any plan is checked (one-line UserError)."""
    from tasks.commands import checks as cc

    from .arm_reference import LINK_FILES
    from .mesh_input import check_object_dir, check_reference

    cc.seed("--seed", a.seed)
    cc.at_least("--sample", a.sample, 1)
    if not (np.isfinite(a.resolution) and 0 < a.resolution <= 0.05):
        raise UserError(f"--resolution {a.resolution}: must be in (0, 0.05] rad")
    cc.input_dir("--tables", a.tables, (f"{a.split}.npz", f"{a.split}.plans.npz", "manifest.json"),
                 "pass a folder written by python -m tasks.reorientation.generate")
    cc.input_dir("--objects", a.objects, (), "pass the folder of .obj/.stl meshes the tables were made with")
    check_object_dir("--objects", a.objects)
    if a.meshes is not None:
        cc.input_dir("--meshes", a.meshes, LINK_FILES + ("default_kinematics.yaml",),
                     "pass a folder laid out like ../shared/reference/ur5")
        check_reference("--meshes", a.meshes)
    if a.json:
        cc.output_file("--json", a.json, a.force)


def _body(a) -> int:
    from fapl_jax.files import atomic_write_text

    check_args(a)
    rep = verify(a.tables, a.split, a.sample, a.seed, a.resolution, a.objects, a.meshes, a.allow_other_geometry,
                 show_progress=True)
    text = json.dumps(rep, indent=1)
    if a.json:
        atomic_write_text(a.json, text + "\n")
    print(text)
    return 1 if rep["plans_with_violations"] else 0


def main(argv=None) -> int:
    from tasks.commands.tool import run_tool

    a = parse(argv)
    return run_tool(PROG, lambda: _body(a), kept=lambda: "nothing was written (verify keeps no partial report)",
                    disk_hint=lambda: f"free disk space where --json {a.json} lives, or pass another --json",
                    debug=a.debug)


if __name__ == "__main__":
    sys.exit(main())
