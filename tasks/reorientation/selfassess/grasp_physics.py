"""What the *closed* gripper does to a grasp: where each finger pad first touches the object,
whether the touched surface lies in the friction cone, whether the jaw closes where the plan
assumes, and whether the two pads hold the object against gravity.

The grasp model of `grasps` is a point contact on the line through the tool point; the real pads
are boxes (`robot.GRIPPER_BOXES`, 2.2 x 5.5 cm faces) that close along the closing axis and meet
the widest part of the object inside their footprint. Executed in MuJoCo, grasps whose pads land
on a slope (the bottle's shoulder above its neck) or close much wider than planned slip (issue
29: 63% of such bottle-neck grasps on the v3 train split). Everything here is in the grasp (TCP)
frame of `grasps` (y = closing axis, z = approach), per grasp, independent of the placement, and
uses only elementwise NumPy arithmetic (no BLAS: the decisions must not depend on the CPU).

First touch, exactly: a pad sweeping along -y over the footprint rectangle R (x, z) first meets
the surface point of largest y over the triangles' parts inside R. y is linear on a triangle, so
its maximum over the triangle clipped to R lies at a vertex of the clipped polygon: a triangle
vertex inside R, a crossing of a triangle edge with R's boundary, or a corner of R inside the
triangle. `pad_touch` evaluates those three candidate sets.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .robot import GRIPPER_BOXES, TCP_OFFSET

# The physics the executor (`physics.scene.Settings`) simulates and these checks assume.
FRICTION = 0.8                 # sliding friction coefficient of every contact
GRIP_FORCE = 40.0              # N: squeezing force of each finger
TORSIONAL = 0.005              # m: the executor's torsional friction length (x friction x force); not counted here
DENSITY = 700.0                # kg / m^3: object mass = density x mesh volume
GRAVITY = 9.81

# Checks of the closed grasp.
PAD_FRICTION_DEG = 20.0        # touched faces within this angle of the closing axis (the grasp sampler's cone)
TOUCH_TOL = 2e-4               # m: faces reaching this close to the first-touch depth form the contact patch
MAX_WIDTH_GAP = 0.008          # m: closed width at the pads vs the width on the closing line (tapered
                               # pyramids and cones close 4-10 mm wider and hold; the bottle's shoulder 9-22 mm)
MAX_SHIFT = 0.004              # m: the self-centring jaw pushes the object by half the pads' asymmetry
HOLD_SAFETY = 2.5              # gravity's force and torque must stay below 1 / HOLD_SAFETY of what friction gives
                               # (2.0 let bottle-neck grasps at demand / capacity 0.45-0.50 through: 58.8% held)

# The pad footprint in the TCP frame: the finger boxes' x and z extent (flange z minus TCP_OFFSET).
_FINGER = GRIPPER_BOXES[1]
PAD_HALF_X = float(_FINGER[1, 0])
PAD_Z = (float(_FINGER[0, 2] - _FINGER[1, 2] - TCP_OFFSET), float(_FINGER[0, 2] + _FINGER[1, 2] - TCP_OFFSET))
PAD_OPEN_Y = float(_FINGER[0, 1] - _FINGER[1, 1])          # inner face of an open finger


CHECKS_VERSION = 3              # bump when a formula here changes (the grasp cache is keyed by it)


def settings_key() -> tuple:
    """Every constant that changes which grasps pass (for the grasp cache's key)."""
    return (CHECKS_VERSION, FRICTION, GRIP_FORCE, TORSIONAL, DENSITY, PAD_FRICTION_DEG, TOUCH_TOL, MAX_WIDTH_GAP,
            MAX_SHIFT, HOLD_SAFETY, PAD_HALF_X, PAD_Z, PAD_OPEN_Y)


class PadTouch(NamedTuple):
    """One pad's first contact: ``depth`` = how far the pad's face is from the closing line when it
    touches (m, ``-inf`` if its footprint meets nothing), the patch's faces ``patch [F] bool``,
    and the patch's points ``points [K, 3]`` (TCP frame)."""

    depth: float
    patch: np.ndarray
    points: np.ndarray


def to_grasp_frame(x: np.ndarray, G: np.ndarray) -> np.ndarray:
    """Points ``x [..., 3]`` (object frame) in the TCP frame of grasp ``G [4, 4]``: R^T (x - c),
    summed in a fixed order."""
    d = x - G[:3, 3]
    R = G[:3, :3]
    return np.stack([d[..., 0] * R[0, k] + d[..., 1] * R[1, k] + d[..., 2] * R[2, k] for k in range(3)], axis=-1)


def _inside(x: np.ndarray, z: np.ndarray) -> np.ndarray:
    return (np.abs(x) <= PAD_HALF_X) & (z >= PAD_Z[0]) & (z <= PAD_Z[1])


def pad_touch(tri: np.ndarray, sign: float) -> PadTouch:
    """First touch of the pad on side ``sign`` (+1: the finger at +y closing along -y; -1 the
    other) on triangles ``tri [F, 3, 3]`` (TCP frame)."""
    u = sign * tri[..., 1]                                               # [F, 3]: height above the pad's path
    F = len(tri)
    cand_u, cand_f, cand_p = [], [], []

    def add(mask, uu, pts):
        f = np.nonzero(mask)
        cand_u.append(uu[mask])
        cand_f.append(f[0])
        cand_p.append(pts[mask])

    add(_inside(tri[..., 0], tri[..., 2]), u, tri)                        # triangle vertices inside R
    a, b = tri, np.roll(tri, -1, axis=1)                                  # edges a -> b, [F, 3, 3]
    for axis, other, values, half in ((0, 2, (-PAD_HALF_X, PAD_HALF_X), None), (2, 0, PAD_Z, PAD_HALF_X)):
        for v in values:
            den = b[..., axis] - a[..., axis]
            with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
                t = (v - a[..., axis]) / den
            ok = (den != 0) & (t >= 0) & (t <= 1)
            p = a + np.where(ok, t, 0.0)[..., None] * (b - a)
            w = p[..., other]
            ok &= (np.abs(w) <= half) if half is not None else ((w >= PAD_Z[0]) & (w <= PAD_Z[1]))
            add(ok, sign * p[..., 1], p)
    # corners of R inside a triangle's (x, z) projection: barycentric coordinates
    x0, z0 = tri[:, 0, 0], tri[:, 0, 2]
    e1x, e1z = tri[:, 1, 0] - x0, tri[:, 1, 2] - z0
    e2x, e2z = tri[:, 2, 0] - x0, tri[:, 2, 2] - z0
    det = e1x * e2z - e2x * e1z
    flat = np.abs(det) > 1e-12                                           # seen edge-on in (x, z): no corner inside
    safe = np.where(flat, det, 1.0)
    for cx in (-PAD_HALF_X, PAD_HALF_X):
        for cz in PAD_Z:
            l1 = ((cx - x0) * e2z - e2x * (cz - z0)) / safe
            l2 = (e1x * (cz - z0) - (cx - x0) * e1z) / safe
            ok = flat & (l1 >= 0) & (l2 >= 0) & (l1 + l2 <= 1)
            y = tri[:, 0, 1] + l1 * (tri[:, 1, 1] - tri[:, 0, 1]) + l2 * (tri[:, 2, 1] - tri[:, 0, 1])
            pts = np.stack([np.full(F, cx), y, np.full(F, cz)], axis=-1)
            add(ok, sign * y, pts)
    uu, ff, pp = np.concatenate(cand_u), np.concatenate(cand_f), np.concatenate(cand_p)
    front = uu <= PAD_OPEN_Y                                              # in front of the open pad, not behind it
    uu, ff, pp = uu[front], ff[front], pp[front]
    if not len(uu):
        return PadTouch(-np.inf, np.zeros(F, bool), np.zeros((0, 3)))
    top = float(uu.max())
    near = uu >= top - TOUCH_TOL
    patch = np.zeros(F, bool)
    patch[ff[near]] = True
    return PadTouch(top, patch, pp[near])


class ClosedGrasp(NamedTuple):
    """The closed-gripper verdict of one grasp and the numbers behind it."""

    ok: bool
    why: str                   # "" when ok, else the first failing check
    width_pads: float          # m: jaw width when both pads touch
    width_line: float          # m: the grasp's width on the closing line
    shift: float               # m: how far the self-centring jaw pushes the object along y
    worst_cos: float           # the worse pad's best-aligned touched face: cos(angle between its normal and the closing axis)
    torque_demand: float       # N m: gravity's worst-case torque about the closing axis
    torque_capacity: float     # N m: what friction of both pads can resist about it


def _line_width(tri: np.ndarray) -> float:
    """Width (m) of the object on the closing line (x = z = 0) between where it first meets each
    open pad's path (inf if the line misses it on either side)."""
    x0, z0 = tri[:, 0, 0], tri[:, 0, 2]
    e1x, e1z = tri[:, 1, 0] - x0, tri[:, 1, 2] - z0
    e2x, e2z = tri[:, 2, 0] - x0, tri[:, 2, 2] - z0
    det = e1x * e2z - e2x * e1z
    flat = np.abs(det) > 1e-12
    safe = np.where(flat, det, 1.0)
    l1 = (-x0 * e2z + e2x * z0) / safe
    l2 = (-e1x * z0 + x0 * e1z) / safe
    ok = flat & (l1 >= 0) & (l2 >= 0) & (l1 + l2 <= 1)
    y = (tri[:, 0, 1] + l1 * (tri[:, 1, 1] - tri[:, 0, 1]) + l2 * (tri[:, 2, 1] - tri[:, 0, 1]))[ok]
    top, bottom = y[y <= PAD_OPEN_Y], y[y >= -PAD_OPEN_Y]
    if not len(top) or not len(bottom):
        return np.inf
    return float(top.max() - bottom.min())


def _patch_radius(points: np.ndarray) -> float:
    """Effective friction radius (m) of a contact patch about its centroid, from its polygon points
    (the mean distance of the points from the centroid in x, z, times 2/3 as for a uniform disc)."""
    if len(points) < 2:
        return 0.0
    dx = points[:, 0] - points[:, 0].mean()
    dz = points[:, 2] - points[:, 2].mean()
    return float(2.0 / 3.0 * np.sqrt(dx * dx + dz * dz).mean())


def closed_grasp(tri_obj: np.ndarray, normals_obj: np.ndarray, com: np.ndarray, mass: float,
                 G: np.ndarray) -> ClosedGrasp:
    """Check grasp ``G [4, 4]`` (TCP in the object frame) with the object's triangles
    ``tri_obj [F, 3, 3]``, outward face normals ``normals_obj [F, 3]``, centre of mass ``com [3]``
    and ``mass`` (kg)."""
    tri = to_grasp_frame(tri_obj, G)
    R = G[:3, :3]
    ny = normals_obj[:, 0] * R[0, 1] + normals_obj[:, 1] * R[1, 1] + normals_obj[:, 2] * R[2, 1]   # [F]
    left, right = pad_touch(tri, 1.0), pad_touch(tri, -1.0)
    width_line = _line_width(tri)
    width = left.depth + right.depth
    shift = 0.5 * (left.depth - right.depth)
    worst = 1.0
    for touch, sign in ((left, 1.0), (right, -1.0)):
        facing = sign * ny[touch.patch]
        worst = min(worst, float(facing.max()) if len(facing) else -1.0)
    c = to_grasp_frame(com, G)
    lever = float(np.sqrt(c[0] * c[0] + c[2] * c[2]))                    # COM's distance from the closing axis
    demand = mass * GRAVITY * lever
    # only the patch's own lever counts: the simulator's torsional friction (TORSIONAL) held the v3
    # tables' mug-handle grasps (point-like contacts, 4x the demand) and they still slipped in it
    capacity = 2.0 * FRICTION * GRIP_FORCE * 0.5 * (_patch_radius(left.points) + _patch_radius(right.points))
    out = dict(width_pads=width, width_line=width_line, shift=shift, worst_cos=worst, torque_demand=demand,
               torque_capacity=capacity)
    if not (np.isfinite(left.depth) and np.isfinite(right.depth)):
        return ClosedGrasp(False, "pad_misses", **out)
    if worst < math.cos(math.radians(PAD_FRICTION_DEG)):
        return ClosedGrasp(False, "pad_on_slope", **out)
    if not np.isfinite(width_line) or abs(width - width_line) > MAX_WIDTH_GAP:
        return ClosedGrasp(False, "width", **out)
    if abs(shift) > MAX_SHIFT:
        return ClosedGrasp(False, "shift", **out)
    if HOLD_SAFETY * mass * GRAVITY > 2.0 * FRICTION * GRIP_FORCE or HOLD_SAFETY * demand > capacity:
        return ClosedGrasp(False, "gravity", **out)
    return ClosedGrasp(True, "", **out)


def closed_grasps_ok(mesh, G: np.ndarray) -> tuple[np.ndarray, list[ClosedGrasp]]:
    """`closed_grasp` of every grasp ``G [M, 4, 4]`` on a trimesh ``mesh`` -> ``(ok [M] bool, verdicts)``."""
    tri = np.asarray(mesh.triangles, np.float64)
    normals = np.asarray(mesh.face_normals, np.float64)
    com = np.asarray(mesh.center_mass, np.float64)
    mass = DENSITY * float(mesh.volume)
    verdicts = [closed_grasp(tri, normals, com, mass, g) for g in G]
    return np.array([v.ok for v in verdicts], bool), verdicts
