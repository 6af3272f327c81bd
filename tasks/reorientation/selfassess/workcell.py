"""The workcell: UR5 on a table, fixed obstacles, the gripper, and the collision models.

World frame = robot base frame: the base stands on the table top (z = 0), the arm's zero posture
and the table workspace lie along -x. Obstacles are axis-aligned boxes. The robot geometry
(capsules on the real UR5 links, exact gripper boxes) and its exact NumPy tests are in `robot`;
anything involving an object mesh is an FCL check (`MeshChecker`, collision objects built once),
behind a conservative bounding-sphere prefilter (the object's bounding sphere contains the mesh,
so "clear" there is clear in FCL; only "maybe" pairs reach FCL).

Two margins (`Margins`): the planner plans with `PLAN` and every passing plan is re-checked
densely with `CERT` (`feasibility.certify_motion`). ``body`` is the clearance of every robot body
from the obstacles, from an object (links; the carried object too) and between two robot bodies;
the open gripper vs the object it grasps and anything vs the table top have their own margins (a
grasp sits 3 mm above the table, between the fingers of the open gripper).
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass, field

import fcl
import numpy as np

from . import fastcheck as fc
from . import jitcheck as jc
from . import robot as rb
from .kinematics import fk_frames
from .robot import GRIPPER_BOXES, GRIPPER_OPENING, MAX_GRASP_WIDTH, TCP_OFFSET  # noqa: F401 (re-exported)

T_FLANGE_TCP = np.eye(4)
T_FLANGE_TCP[2, 3] = TCP_OFFSET
T_TCP_FLANGE = np.linalg.inv(T_FLANGE_TCP)

HOME = np.array([0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0])

# ---------------------------------------------------------------- environment (axis-aligned boxes: lo, hi)
# The arm's zero posture points along -x, so the workspace lies at x < 0 ("in front" = -x).
TABLE = np.array([[-1.20, -1.20, -0.05], [1.20, 1.20, 0.0]])      # bigger than the reach (1.1 m)
OBSTACLES = {
    "back_wall": np.array([[-0.90, -0.75, 0.0], [-0.86, 0.75, 0.90]]),
    "shelf": np.array([[-0.80, -0.62, 0.27], [-0.50, -0.18, 0.29]]),
    "post": np.array([[-0.72, 0.34, 0.0], [-0.67, 0.39, 0.55]]),
    "bin_edge": np.array([[-0.62, 0.56, 0.0], [-0.18, 0.58, 0.06]]),
}
ENV_NAMES = ("table",) + tuple(OBSTACLES)
ENV_BOXES = np.stack([TABLE] + list(OBSTACLES.values()))          # [K, 2, 3]

# table spots for the reorientation candidates, ordered along an arc so neighbours are close
SPOTS = np.array([[-0.40, -0.42], [-0.47, -0.22], [-0.52, 0.02], [-0.47, 0.24], [-0.36, 0.42]])
# region for initial / target placements: radius and polar angle around the base (pi = straight ahead)
PLACE_RADIUS = (0.36, 0.66)
PLACE_ANGLE = (np.pi - 1.05, np.pi + 1.05)


@dataclass(frozen=True)
class Margins:
    """Clearances (m) a state must keep: robot bodies vs obstacles, an object and each other
    (``body``), anything vs the table top (``table``), the open gripper vs the object it is about
    to grasp or has just released (``grip``)."""

    body: float
    table: float
    grip: float = 0.0


PLAN = Margins(body=0.010, table=0.002)
CERT = Margins(body=0.002, table=0.0)
LIFT_TABLE_TOL = 0.001        # a carried object leaving / reaching the table may dip this far below z = 0


# False: the planner's checks use `jitcheck` (the same answers, compiled: arm checks, FK and the
# mesh prefilter; NumPy where it cannot decide) and `fastcheck`'s segments (the same bits);
# True: the NumPy reference (`robot.robot_hits`, `robot.link_segments`, `kinematics.fk_frames`,
# `MeshChecker._near`'s own code); benchmarks/tables.py compares the two
REFERENCE_CHECKER = False


@contextmanager
def reference_checker(on: bool = True):
    """Run the block with the reference checker (``on``) or the fast one, then restore the setting."""
    global REFERENCE_CHECKER
    old, REFERENCE_CHECKER = REFERENCE_CHECKER, on
    try:
        yield
    finally:
        REFERENCE_CHECKER = old


def forward_frames(q: np.ndarray) -> np.ndarray:
    """FK frames ``[B, 7, 4, 4]`` of ``q [B, 6]``: `kinematics.fk_frames`, compiled unless the reference checker is on."""
    return (fk_frames if REFERENCE_CHECKER else jc.fk_frames)(q)


def _link_segments(F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return (rb.link_segments if REFERENCE_CHECKER else fc.link_segments)(F)


def robot_env_collision(q: np.ndarray, frames: np.ndarray | None = None, margins: Margins = PLAN,
                        boxes: np.ndarray | None = None) -> np.ndarray:
    """Arm + gripper vs table, obstacles (default all) and itself for ``q [B, 6]`` -> colliding ``[B]`` bool."""
    F = forward_frames(q) if frames is None else frames
    return (rb.robot_hits if REFERENCE_CHECKER else jc.robot_hits)(q, ENV_BOXES[1:] if boxes is None else boxes, margins.body, table=margins.table, F=F)


# ---------------------------------------------------------------- FCL helpers
def _tf(T: np.ndarray) -> fcl.Transform:
    return fcl.Transform(np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3]))


def capsule_pose(p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    """A pose whose z axis runs from ``p0`` to ``p1`` (``[3]`` each), origin at the midpoint."""
    z = p1 - p0
    n = np.linalg.norm(z)
    z = z / n if n > 1e-12 else np.array([0.0, 0.0, 1.0])
    x = np.cross(z, [1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, np.cross(z, x), z, (p0 + p1) / 2
    return T


_REQ = fcl.CollisionRequest()


def _hit(a: fcl.CollisionObject, b: fcl.CollisionObject) -> bool:
    return fcl.collide(a, b, _REQ, fcl.CollisionResult()) > 0


def link_lengths() -> np.ndarray:
    """Capsule segment lengths ``[L]`` (fixed by the geometry, any q)."""
    p0, p1 = rb.link_segments(fk_frames(HOME[None]))
    return np.linalg.norm(p1[0] - p0[0], axis=-1)


def _seg_point_d2(p0, p1, c) -> np.ndarray:
    """Squared distance of points ``c`` to segments ``p0-p1`` (broadcast ``[..., 3]``)."""
    d = p1 - p0
    t = np.clip(np.einsum("...i,...i", c - p0, d) / np.maximum(np.einsum("...i,...i", d, d), 1e-18), 0.0, 1.0)
    e = p0 + t[..., None] * d - c
    return np.einsum("...i,...i", e, e)


def _obb_point_d2(R, gc, h, c) -> np.ndarray:
    """Squared distance of points ``c [B, 3]`` to the gripper boxes (``R [B, 3, 3]``, ``gc [B, 3, 3]``, ``h [3, 3]``) -> ``[B, 3]``."""
    local = np.einsum("bji,bkj->bki", R, c[:, None] - gc)
    d = np.maximum(np.abs(local) - h[None], 0.0)
    return np.einsum("bki,bki->bk", d, d)


@dataclass
class MeshChecker:
    """FCL collision objects for one object mesh, the arm capsules and gripper boxes (grown by a
    `Margins`) and the obstacles (grown by ``body``, for the carried object). Built once per object
    and margin; only transforms change per query."""

    vertices: np.ndarray          # [V, 3] object-frame convex-hull vertices (table test)
    radius: float                 # bounding-sphere radius about the object origin
    margins: Margins
    obj: fcl.CollisionObject
    links: list                   # [L] arm capsules, radius + body margin
    grip: list                    # [3] gripper boxes grown by the grip margin
    grip_body: list               # [3] gripper boxes grown by the body margin
    env: list                     # [K] obstacle boxes grown by the body margin (index 0 = table, unused)
    # G.tobytes() -> inv(G): a sample's checks ask for the same few grasps thousands of times
    grasp_inverses: dict = field(default_factory=dict, repr=False)

    @staticmethod
    def build(mesh, margins: Margins = PLAN) -> "MeshChecker":
        bvh = fcl.BVHModel()
        bvh.beginModel(len(mesh.vertices), len(mesh.faces))
        bvh.addSubModel(np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int32))
        bvh.endModel()
        links = [fcl.CollisionObject(fcl.Capsule(r + margins.body, L)) for r, L in zip(rb.LINK_RADII, link_lengths())]
        grip = [fcl.CollisionObject(fcl.Box(*(2 * (h + margins.grip)))) for (_, h) in GRIPPER_BOXES]
        grip_body = [fcl.CollisionObject(fcl.Box(*(2 * (h + margins.body)))) for (_, h) in GRIPPER_BOXES]
        env = []
        for lo, hi in ENV_BOXES:
            o = fcl.CollisionObject(fcl.Box(*(hi - lo + 2 * margins.body)))
            o.setTransform(fcl.Transform(np.eye(3), (lo + hi) / 2))
            env.append(o)
        hull = mesh.convex_hull.vertices
        return MeshChecker(np.asarray(hull), float(np.linalg.norm(mesh.vertices, axis=1).max()), margins,
                           fcl.CollisionObject(bvh), links, grip, grip_body, env)

    def gripper_hits_object(self, G_flange: np.ndarray) -> bool:
        """Open gripper (grip margin) with flange at ``G_flange [4, 4]`` (object frame) vs the object at identity."""
        self.obj.setTransform(fcl.Transform())
        for (c, _), o in zip(GRIPPER_BOXES, self.grip):
            T = G_flange.copy()
            T[:3, 3] = G_flange[:3, :3] @ c + G_flange[:3, 3]
            o.setTransform(_tf(T))
            if _hit(o, self.obj):
                return True
        return False

    def _near(self, F: np.ndarray, ctr: np.ndarray, gripper_margin: float | None):
        """Conservative prefilter: links ``[B, L]`` and gripper boxes ``[B, 3]`` whose grown volume
        reaches the object's bounding sphere about ``ctr [B, 3]``."""
        rl = rb.LINK_RADII + self.margins.body + self.radius
        gh = None if gripper_margin is None else GRIPPER_BOXES[:, 1] + gripper_margin
        if not REFERENCE_CHECKER:
            got = jc.near(F, ctr, rl ** 2, gh, self.radius ** 2)
            if got is not None:
                return got
        p0, p1 = _link_segments(F)
        near_l = _seg_point_d2(p0, p1, ctr[:, None]) < rl ** 2
        if gh is None:
            return near_l, np.zeros((len(F), 3), bool), p0, p1
        R, gc = rb.gripper_frames(F)
        near_g = _obb_point_d2(R, gc, gh, ctr) < self.radius ** 2
        return near_l, near_g, p0, p1

    def _links_hit(self, p0, p1, ks) -> bool:
        for k in ks:
            self.links[k].setTransform(_tf(capsule_pose(p0[k], p1[k])))
            if _hit(self.links[k], self.obj):
                return True
        return False

    def arm_hits_object(self, q: np.ndarray, W: np.ndarray, gripper: bool = True,
                        frames: np.ndarray | None = None) -> np.ndarray:
        """Arm links (and the gripper, with the grip margin, if ``gripper``) vs the object resting
        at ``W [4, 4]``, per ``q [B, 6]`` -> ``[B]`` bool."""
        F = forward_frames(q) if frames is None else frames
        near_l, near_g, p0, p1 = self._near(F, np.broadcast_to(W[:3, 3], (len(F), 3)),
                                            self.margins.grip if gripper else None)
        out = np.zeros(len(F), bool)
        cand = np.flatnonzero(near_l.any(1) | near_g.any(1))
        if not len(cand):
            return out
        self.obj.setTransform(_tf(W))
        R, gc = rb.gripper_frames(F[cand])
        for n, b in enumerate(cand):
            if self._links_hit(p0[b], p1[b], np.flatnonzero(near_l[b])):
                out[b] = True
                continue
            for g in np.flatnonzero(near_g[b]):
                self.grip[g].setTransform(fcl.Transform(np.ascontiguousarray(R[n]), np.ascontiguousarray(gc[n, g])))
                if _hit(self.grip[g], self.obj):
                    out[b] = True
                    break
        return out

    def _carried_prefilter(self, F: np.ndarray, G: np.ndarray, table: float | None):
        """Object poses ``W [B, 4, 4]`` held by grasp ``G`` at frames ``F``, ``low [B]`` (a hull
        vertex below ``table``; all False if None) and ``near_box [B, K-1]`` (its bounding sphere
        reaches obstacle k + 1, grown by the body margin)."""
        key = G.tobytes()
        if key not in self.grasp_inverses:
            self.grasp_inverses[key] = np.linalg.inv(G)
        lo, hi = ENV_BOXES[1:, 0] - self.margins.body, ENV_BOXES[1:, 1] + self.margins.body
        if not REFERENCE_CHECKER:
            got = jc.carried(F, T_FLANGE_TCP, self.grasp_inverses[key],
                             None if table is None else self.vertices, table or 0.0, lo, hi,
                             self.radius ** 2)
            if got is not None:
                return got
        W = F[:, 6] @ T_FLANGE_TCP @ self.grasp_inverses[key]                # [B, 4, 4] object poses
        low = np.zeros(len(F), bool)
        if table is not None:
            z = np.einsum("bj,vj->bv", W[:, 2, :3], self.vertices) + W[:, 2, 3][:, None]
            low = z.min(axis=1) < table
        ctr = W[:, :3, 3]
        d = np.maximum(np.maximum(lo - ctr[:, None], 0.0), ctr[:, None] - hi)
        return W, low, np.einsum("bki,bki->bk", d, d) < self.radius ** 2

    def carried_hits(self, q: np.ndarray, G: np.ndarray, frames: np.ndarray | None = None,
                     table: float | None = 0.0) -> np.ndarray:
        """Object held by grasp ``G`` (TCP in object frame) vs the obstacles and the arm links (body
        margin) and, unless ``table`` is None, the table top (its lowest hull vertex below ``table``),
        per ``q [B, 6]``. The gripper holding it is not checked against it."""
        F = forward_frames(q) if frames is None else frames
        W, out, near_box = self._carried_prefilter(F, G, table)
        near_l, _, p0, p1 = self._near(F, W[:, :3, 3], None)
        for b in np.flatnonzero(~out & (near_box.any(1) | near_l.any(1))):
            self.obj.setTransform(_tf(W[b]))
            if any(_hit(self.env[k + 1], self.obj) for k in np.flatnonzero(near_box[b])):
                out[b] = True
            elif self._links_hit(p0[b], p1[b], np.flatnonzero(near_l[b])):
                out[b] = True
        return out


def object_env_collision(vertices: np.ndarray, W: np.ndarray, checker: MeshChecker) -> bool:
    """Object resting at ``W [4, 4]`` vs the obstacles grown by the checker's body margin (not the table)."""
    checker.obj.setTransform(_tf(W))
    ctr = W[:3, 3]
    m = checker.margins.body
    for k, (lo, hi) in enumerate(ENV_BOXES[1:]):
        d = np.maximum(np.maximum(lo - m - ctr, 0.0), ctr - hi - m)
        if d @ d < checker.radius ** 2 and _hit(checker.env[k + 1], checker.obj):
            return True
    return False
