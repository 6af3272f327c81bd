"""The workcell: UR5 on a table, fixed obstacles, a two-finger gripper, and the collision model.

World frame = robot base frame: the base stands on the table top (z = 0), the arm's zero posture and
the table workspace lie along -x. Obstacles are axis-aligned boxes. The arm is a chain of capsules
between consecutive DH frame origins, discretised into spheres (spacing <= radius) for
batched NumPy checks against the boxes, the table and the arm itself; the gripper is three
boxes (palm + two open fingers) and is sphere-covered for the same checks. Anything involving
an object mesh is checked with FCL (`MeshChecker`), whose collision objects are built once.
"""

from __future__ import annotations

from dataclasses import dataclass

import fcl
import numpy as np

from .kinematics import fk_frames

# ---------------------------------------------------------------- gripper (flange frame, z = approach, y = closing)
TCP_OFFSET = 0.143                    # flange -> tool centre point (between the finger pads)
GRIPPER_OPENING = 0.085
MAX_GRASP_WIDTH = 0.080
# (centre, half extents) of the palm and the two open fingers, flange frame
GRIPPER_BOXES = np.array([
    [[0.0, 0.0, 0.050], [0.027, 0.060, 0.050]],
    [[0.0, 0.0485, 0.1275], [0.011, 0.006, 0.0275]],
    [[0.0, -0.0485, 0.1275], [0.011, 0.006, 0.0275]],
])
T_FLANGE_TCP = np.eye(4)
T_FLANGE_TCP[2, 3] = TCP_OFFSET
T_TCP_FLANGE = np.linalg.inv(T_FLANGE_TCP)

HOME = np.array([0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0])

# ---------------------------------------------------------------- environment (axis-aligned boxes: lo, hi)
# The arm's zero posture points along -x, so the workspace lies at x < 0 ("in front" = -x).
TABLE = np.array([[-1.20, -1.20, -0.05], [1.20, 1.20, 0.0]])      # bigger than the reach (1.1 m)
OBSTACLES = {
    "back_wall": np.array([[-0.84, -0.75, 0.0], [-0.80, 0.75, 0.90]]),
    "shelf": np.array([[-0.80, -0.62, 0.27], [-0.50, -0.18, 0.29]]),
    "post": np.array([[-0.66, 0.30, 0.0], [-0.61, 0.35, 0.55]]),
    "bin_edge": np.array([[-0.62, 0.43, 0.0], [-0.18, 0.45, 0.10]]),
}
ENV_NAMES = ("table",) + tuple(OBSTACLES)
ENV_BOXES = np.stack([TABLE] + list(OBSTACLES.values()))          # [K, 2, 3]

# table spots for the reorientation candidates, ordered along an arc so neighbours are close
SPOTS = np.array([[-0.36, -0.46], [-0.60, -0.30], [-0.62, 0.02], [-0.52, 0.26], [-0.34, 0.53]])
# region for initial / target placements: radius and polar angle around the base (pi = straight ahead)
PLACE_RADIUS = (0.36, 0.66)
PLACE_ANGLE = (np.pi - 1.05, np.pi + 1.05)

# ---------------------------------------------------------------- arm capsules: (frame a, frame b, radius)
LINK_CAPSULES = (
    (1, 2, 0.060),    # upper arm: shoulder -> elbow
    (2, 3, 0.050),    # forearm: elbow -> wrist 1
    (3, 4, 0.045),    # wrist 1
    (4, 5, 0.045),    # wrist 2
    (5, 6, 0.040),    # wrist 3 -> flange
)
BASE_CAPSULE = (np.array([0.0, 0.0, 0.0]), np.array([0.0, 0.0, 0.10]), 0.075)
MARGIN = 0.003                         # added to every radius in sphere checks


LINK_LENGTHS = (0.425, 0.39225, 0.10915, 0.09465, 0.0823)     # |a2|, |a3|, d4, d5, d6


def _capsule_spheres():
    frame_a, frame_b, t, rad, group = [], [], [], [], []
    for g, ((a, b, r), L) in enumerate(zip(LINK_CAPSULES, LINK_LENGTHS)):
        n = int(np.ceil(L / r)) + 1          # spacing <= r: the spheres cover a capsule of radius >= 0.87 r
        for s in np.linspace(0.0, 1.0, n):
            frame_a.append(a), frame_b.append(b), t.append(s), rad.append(r), group.append(g)
    return np.array(frame_a), np.array(frame_b), np.array(t), np.array(rad), np.array(group)


def _gripper_spheres():
    """Sphere cover of the gripper boxes in the flange frame: (centres [S, 3], radii [S], box id [S])."""
    yy, zz = np.meshgrid([-0.033, 0.0, 0.033], [0.027, 0.05, 0.073], indexing="ij")
    palm = np.c_[np.zeros(yy.size), yy.ravel(), zz.ravel()]
    z = np.array([0.110, 0.124, 0.138, 0.150])
    fingers = [np.c_[np.zeros(4), np.full(4, s * 0.0485), z] for s in (1.0, -1.0)]
    cs = np.concatenate([palm] + fingers)
    rs = np.concatenate([np.full(len(palm), 0.027), np.full(8, 0.011)])
    ids = np.concatenate([np.zeros(len(palm), int), np.ones(4, int), np.full(4, 2)])
    return cs, rs, ids


_FA, _FB, _FT, _FR, _FG = _capsule_spheres()
_GC, _GR, _GI = _gripper_spheres()
ARM_SPHERE_RADII = _FR
GRIPPER_SPHERE_RADII = _GR
NUM_ARM_SPHERES = len(_FR)
SPHERE_RADII = np.concatenate([_FR, _GR]) + MARGIN               # [S]
# group per sphere: 0..4 = links, 5 = gripper
SPHERE_GROUP = np.concatenate([_FG, np.full(len(_GR), 5)])


def robot_spheres(q: np.ndarray, frames: np.ndarray | None = None) -> np.ndarray:
    """World centres ``[B, S, 3]`` of the arm + gripper spheres for ``q [B, 6]`` (radii: `SPHERE_RADII`)."""
    F = fk_frames(q) if frames is None else frames                  # [B, 7, 4, 4]
    o = F[..., :3, 3]
    arm = o[:, _FA] * (1 - _FT)[:, None] + o[:, _FB] * _FT[:, None]
    flange = F[:, 6]
    grip = np.einsum("bij,sj->bsi", flange[:, :3, :3], _GC) + flange[:, None, :3, 3]
    return np.concatenate([arm, grip], axis=1)


def spheres_vs_boxes(c: np.ndarray, r: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Whether any sphere hits any box: centres ``[B, S, 3]``, radii ``[S]``, boxes ``[K, 2, 3]`` -> ``[B]``."""
    if len(boxes) and np.array_equal(boxes[0], TABLE):
        # the table top: within its x-y extent (which covers the whole reach) it is the half-space z < 0
        return np.any(c[..., 2] < r, axis=1) | spheres_vs_boxes(c, r, boxes[1:])
    if not len(boxes):
        return np.zeros(len(c), bool)
    lo, hi = boxes[:, 0], boxes[:, 1]                                # [K, 3]
    d = np.maximum(np.maximum(lo - c[:, :, None], 0.0), c[:, :, None] - hi)   # [B, S, K, 3]
    return np.any(np.einsum("bski,bski->bsk", d, d) < (r * r)[None, :, None], axis=(1, 2))


# self-collision pairs: (sphere mask a, sphere mask b)
def _self_pairs():
    g = SPHERE_GROUP
    idx = np.arange(len(g))
    fore_end = (_FG == 1) & (_FT > 0.8)
    fore_end = np.concatenate([fore_end, np.zeros(len(_GR), bool)])
    pairs = [
        (idx[g == 0], idx[(g >= 3)]),                        # upper arm vs wrist 2, wrist 3, gripper
        (idx[(g == 1) & ~fore_end], idx[g == 5]),            # forearm vs gripper
    ]
    a = np.concatenate([np.repeat(p, len(q)) for p, q in pairs])
    b = np.concatenate([np.tile(q, len(p)) for p, q in pairs])
    return a, b


_SA, _SB = _self_pairs()
_SELF_R2 = (SPHERE_RADII[_SA] + SPHERE_RADII[_SB] - 2 * MARGIN) ** 2


def _base_hits(c: np.ndarray) -> np.ndarray:
    """Spheres of forearm/wrists/gripper hitting the base column ``[B]``."""
    a, b, rb = BASE_CAPSULE
    sel = SPHERE_GROUP >= 1
    cc = c[:, sel]
    t = np.clip((cc[..., 2] - a[2]) / (b[2] - a[2]), 0.0, 1.0)
    p = a + t[..., None] * (b - a)
    d2 = np.sum((cc - p) ** 2, axis=-1)
    return np.any(d2 < (SPHERE_RADII[sel] + rb) ** 2, axis=1)


def robot_env_collision(q: np.ndarray, frames: np.ndarray | None = None,
                        boxes: np.ndarray = ENV_BOXES, centres: np.ndarray | None = None) -> np.ndarray:
    """Arm + gripper vs table, obstacles and itself for ``q [B, 6]`` -> colliding ``[B]`` bool
    (``frames``/``centres`` from `fk_frames`/`robot_spheres` may be passed to avoid recomputing)."""
    c = robot_spheres(q, frames) if centres is None else centres
    hit = spheres_vs_boxes(c, SPHERE_RADII, boxes)
    d = c[:, _SA] - c[:, _SB]
    hit |= np.any(np.einsum("bpi,bpi->bp", d, d) < _SELF_R2, axis=1)
    return hit | _base_hits(c)


# ---------------------------------------------------------------- FCL helpers
def _tf(T: np.ndarray) -> fcl.Transform:
    return fcl.Transform(np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3]))


def _capsule_pose(p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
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


@dataclass
class MeshChecker:
    """FCL collision objects for one object mesh, the arm links, the gripper and the obstacles.

    Built once per object and reused: only transforms change per query.
    """

    vertices: np.ndarray          # [V, 3] object-frame convex-hull vertices (table test)
    radius: float                 # bounding-sphere radius about the object origin
    obj: fcl.CollisionObject
    links: list                   # [5] arm capsules
    grip: list                    # [3] gripper boxes
    env: list                     # [K] env boxes (index 0 = table)

    @staticmethod
    def build(mesh) -> "MeshChecker":
        bvh = fcl.BVHModel()
        bvh.beginModel(len(mesh.vertices), len(mesh.faces))
        bvh.addSubModel(np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int32))
        bvh.endModel()
        links = [fcl.CollisionObject(fcl.Capsule(r, L)) for (_, _, r), L in zip(LINK_CAPSULES, LINK_LENGTHS)]
        grip = [fcl.CollisionObject(fcl.Box(*(2 * h))) for (_, h) in GRIPPER_BOXES]
        env = []
        for lo, hi in ENV_BOXES:
            o = fcl.CollisionObject(fcl.Box(*(hi - lo)))
            o.setTransform(fcl.Transform(np.eye(3), (lo + hi) / 2))
            env.append(o)
        hull = mesh.convex_hull.vertices
        return MeshChecker(np.asarray(hull), float(np.linalg.norm(mesh.vertices, axis=1).max()),
                           fcl.CollisionObject(bvh), links, grip, env)

    def gripper_hits_object(self, G_flange: np.ndarray) -> bool:
        """Open gripper with flange at ``G_flange [4, 4]`` (object frame) vs the object at identity."""
        self.obj.setTransform(fcl.Transform())
        for (c, _), o in zip(GRIPPER_BOXES, self.grip):
            T = G_flange.copy()
            T[:3, 3] = G_flange[:3, :3] @ c + G_flange[:3, 3]
            o.setTransform(_tf(T))
            if _hit(o, self.obj):
                return True
        return False

    def _set_link(self, k: int, p0: np.ndarray, p1: np.ndarray) -> None:
        self.links[k].setTransform(_tf(_capsule_pose(p0, p1)))

    def arm_hits_object(self, q: np.ndarray, W: np.ndarray, gripper: bool = True,
                        frames: np.ndarray | None = None, centres: np.ndarray | None = None) -> np.ndarray:
        """Arm links (and the gripper if ``gripper``) vs the object resting at ``W [4, 4]``, per ``q [B, 6]``."""
        F = fk_frames(q) if frames is None else frames
        c = robot_spheres(q, F) if centres is None else centres
        near = np.sum((c - W[:3, 3]) ** 2, axis=-1) < (SPHERE_RADII + self.radius) ** 2     # [B, S]
        out = np.zeros(len(q), bool)
        if not near.any():
            return out
        self.obj.setTransform(_tf(W))
        for b in np.flatnonzero(near.any(axis=1)):
            groups = set(SPHERE_GROUP[near[b]].tolist())
            out[b] = self._check_groups(F[b], groups, gripper)
        return out

    def _check_groups(self, F: np.ndarray, groups: set, gripper: bool) -> bool:
        for g in sorted(groups):
            if g < 5:
                a, bb, _ = LINK_CAPSULES[g]
                self._set_link(g, F[a, :3, 3], F[bb, :3, 3])
                if _hit(self.links[g], self.obj):
                    return True
            elif gripper:
                for (cc, _), o in zip(GRIPPER_BOXES, self.grip):
                    T = F[6].copy()
                    T[:3, 3] = F[6, :3, :3] @ cc + F[6, :3, 3]
                    o.setTransform(_tf(T))
                    if _hit(o, self.obj):
                        return True
        return False

    def carried_hits(self, q: np.ndarray, G: np.ndarray, frames: np.ndarray | None = None,
                     table: bool = True, centres: np.ndarray | None = None) -> np.ndarray:
        """Object held by grasp ``G`` (TCP in object frame) vs env (+ table) and arm links, per ``q [B, 6]``."""
        F = fk_frames(q) if frames is None else frames
        W = F[:, 6] @ T_FLANGE_TCP @ np.linalg.inv(G)                         # [B, 4, 4] object poses
        out = np.zeros(len(q), bool)
        if table:
            z = np.einsum("bj,vj->bv", W[:, 2, :3], self.vertices) + W[:, 2, 3][:, None]
            out |= z.min(axis=1) < 0.002
        ctr = W[:, :3, 3]
        lo, hi = ENV_BOXES[1:, 0], ENV_BOXES[1:, 1]
        d = np.maximum(np.maximum(lo - ctr[:, None], 0.0), ctr[:, None] - hi)
        near_box = np.einsum("bki,bki->bk", d, d) < self.radius ** 2                 # [B, K-1]
        c = (robot_spheres(q, F) if centres is None else centres)[:, :NUM_ARM_SPHERES]
        near_link = (np.sum((c - ctr[:, None]) ** 2, -1) < (SPHERE_RADII[:NUM_ARM_SPHERES] + self.radius) ** 2)
        # the last wrist capsule touches the palm that holds the object: only forearm and the two wrists before it
        near_link &= (_FG < 4)[None]
        for b in np.flatnonzero(~out & (near_box.any(1) | near_link.any(1))):
            self.obj.setTransform(_tf(W[b]))
            if any(_hit(self.env[k + 1], self.obj) for k in np.flatnonzero(near_box[b])):
                out[b] = True
                continue
            for g in sorted(set(_FG[near_link[b]].tolist())):
                a, bb, _ = LINK_CAPSULES[g]
                self._set_link(g, F[b, a, :3, 3], F[b, bb, :3, 3])
                if _hit(self.links[g], self.obj):
                    out[b] = True
                    break
        return out


def object_env_collision(vertices: np.ndarray, W: np.ndarray, checker: MeshChecker) -> bool:
    """Object resting at ``W [4, 4]`` vs the obstacles (not the table it rests on)."""
    checker.obj.setTransform(_tf(W))
    ctr = W[:3, 3]
    for k, (lo, hi) in enumerate(ENV_BOXES[1:]):
        d = np.maximum(np.maximum(lo - ctr, 0.0), ctr - hi)
        if d @ d < checker.radius ** 2 and _hit(checker.env[k + 1], checker.obj):
            return True
    return False
