"""Convex decomposition of an object mesh by greedy plane cuts (manifold3d), for MuJoCo contact.

MuJoCo collides a mesh geom as its convex hull, so a non-convex object (tube, mug, brackets,
u-channel) needs convex pieces. `convex_pieces` cuts the mesh recursively: a piece whose hull
exceeds its volume by at most ``rel_tol`` (relative) or ``abs_tol`` (m^3) is kept; otherwise
it is split by the candidate plane (the piece's own face planes, largest faces first, each
offset by 1 um to either side) that minimises the summed hull excess of the two halves. Deterministic (no randomness); the pieces
partition the solid, so their volumes add up to the object's.
"""

from __future__ import annotations

import manifold3d as mf
import numpy as np
import trimesh
from scipy.spatial import ConvexHull, QhullError

REL_TOL = 0.02          # hull volume may exceed a piece's volume by 2% ...
ABS_TOL = 2e-8          # ... or by 0.02 cm^3
MAX_PIECES = 48
MAX_PLANES = 64         # candidate planes tried per cut
EPS = 1e-6              # cuts are offset this far (m) from the face plane they come from


def _to_manifold(mesh: trimesh.Trimesh) -> mf.Manifold:
    return mf.Manifold(mf.Mesh(vert_properties=np.asarray(mesh.vertices, np.float32),
                               tri_verts=np.asarray(mesh.faces, np.uint32)))


def _points(m: mf.Manifold) -> np.ndarray:
    """The vertices ``[V, 3]`` a manifold's triangles use (a split can leave unused ones behind)."""
    mesh = m.to_mesh()
    v, f = np.asarray(mesh.vert_properties)[:, :3].astype(np.float64), np.asarray(mesh.tri_verts)
    return v[np.unique(f)] if len(f) else np.zeros((0, 3))


def _hull_volume(pts: np.ndarray) -> float:
    if len(pts) < 4:
        return 0.0
    try:
        return float(ConvexHull(pts).volume)
    except QhullError:                       # flat sliver
        return 0.0


def _volumes(m: mf.Manifold) -> tuple[float, float]:
    """(volume, hull volume) of a manifold."""
    return float(m.volume()), _hull_volume(_points(m))


def _planes(m: mf.Manifold) -> list[tuple[np.ndarray, float]]:
    """Distinct face planes ``(normal [3], offset)`` of a manifold, largest total face area first."""
    mesh = m.to_mesh()
    v, f = np.asarray(mesh.vert_properties)[:, :3].astype(np.float64), np.asarray(mesh.tri_verts)
    tri = v[f]
    cr = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = np.linalg.norm(cr, axis=1)
    good = area > 1e-12
    n = cr[good] / area[good, None]
    d = np.einsum("fi,fi->f", n, tri[good, 0])
    key = np.round(np.c_[n * 1e3, d * 1e5]).astype(np.int64)
    uniq, inv = np.unique(key, axis=0, return_inverse=True)
    tot = np.bincount(inv.ravel(), weights=area[good])
    order = np.argsort(-tot, kind="stable")[:MAX_PLANES]
    out = []
    for k in order:
        sel = np.flatnonzero(inv.ravel() == k)[0]
        out.append((n[sel], float(d[sel])))
    return out


def _excess(m: mf.Manifold) -> float:
    v, h = _volumes(m)
    return max(h - v, 0.0)


def _ok(m: mf.Manifold, rel_tol: float, abs_tol: float) -> bool:
    v, h = _volumes(m)
    return h - v <= max(rel_tol * v, abs_tol)


def convex_pieces(mesh: trimesh.Trimesh, rel_tol: float = REL_TOL, abs_tol: float = ABS_TOL) -> list[np.ndarray]:
    """Vertices ``[V_k, 3]`` (float64, object frame) of the nearly convex pieces of a watertight mesh."""
    todo, done = [_to_manifold(mesh)], []
    while todo:
        m = todo.pop(0)
        if _ok(m, rel_tol, abs_tol) or len(done) + len(todo) + 1 >= MAX_PIECES:
            done.append(m)
            continue
        best = None
        vol = float(m.volume())
        for n, d0 in _planes(m):
            for d in (d0 - EPS, d0 + EPS):   # exactly on a face plane, a cut leaves zero-volume sheets
                a, b = m.split_by_plane(n.tolist(), d)
                va, vb = float(a.volume()), float(b.volume())
                if min(va, vb) < 1e-4 * vol:
                    continue
                score = _excess(a) + _excess(b)
                if best is None or score < best[0] - 1e-15:
                    best = (score, a, b)
        if best is None:
            done.append(m)
            continue
        todo += [p for p in best[1:] if float(p.volume()) > 0]
    out = []
    for m in done:
        pts = _points(m)
        out.append(pts[ConvexHull(pts).vertices])
    return out
