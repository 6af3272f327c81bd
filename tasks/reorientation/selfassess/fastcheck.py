"""The arm + gripper collision answers of `robot.robot_hits`, bit for bit, in far fewer NumPy calls.

Since `jitcheck` (compiled) answers the planner's calls, this module answers the rare call that
`jitcheck` leaves undecided (a distance within rounding bands of its threshold) and gives the
capsule end points of the NumPy path.

Speed trick module (issue 20): the planner asks `robot_hits` ~2,500 times per sample, mostly with
10-200 states, so NumPy's per-call cost dominates; `np.einsum` alone took a third of it. Measured
(`python benchmarks/tables.py`, same samples, both checkers in one run, loaded 2-core machine):
built-in objects, test samples 0-9: 3.94 -> 2.75 CPU-s per sample (1.43x; 1.2-1.8x per sample);
the 16,364-face scan (`--scan`), samples 0-3: 3.04 -> 1.99 (1.53x). This module alone replays the
checker calls of 4 samples 1.8x faster than `robot.robot_hits`.

Why the answers are identical, not just close: every number a decision reads is computed with the
same floating-point operations in the same order as in `robot`. ``np.einsum`` over three terms adds
its SIMD lanes as ``(a0 + a2) + a1`` on contiguous operands (`_dot3`) and left to right on strided
ones (`_dot3_seq`: the transposed gripper rotation); elementwise ops are exact per element
whatever the batch; the table test's BLAS product, whose rounding depends on the batch size, is
the very same call on the very same batch. The decisions combine by OR, so the order of the
tests and which states skip which test do not change a result. Comparisons (and `np.array_equal`)
do not see the sign of a zero, the only bit that can differ. tests/reorientation/test_fastcheck.py
checks every intermediate bitwise against `robot`.
"""

from __future__ import annotations

import numpy as np

from . import robot as rb
from .kinematics import fk_frames

L = rb.NUM_LINKS
_BODY2 = np.concatenate([rb.LINK_BODY, rb.LINK_BODY])           # [2L] body of p0 (first L), then of p1
_P = np.concatenate([rb._P0, rb._P1])                           # [2L, 3] end points in the body frames
_PX, _PY, _PZ = _P[:, 0:1], _P[:, 1:2], _P[:, 2:3]              # [2L, 1]
_G0 = rb.GRIPPER_BOXES[:, 0]                                    # [3, 3] box centres, flange frame
_GH = rb.GRIPPER_BOXES[:, 1]                                    # [3, 3] box half extents
_GHT = rb.GRIPPER_BOXES[:, 1].T                                 # the operand robot's table test multiplies by
_NB = np.flatnonzero(rb._NOT_BASE)
_R2 = rb.LINK_RADII ** 2
_PA, _PB, _GL = rb._PA, rb._PB, rb._GL
# the 9 cross-product axes world_i x box_j of the separating-axis test, as index arrays [3, 3]
_I = np.arange(3)[:, None] + np.zeros(3, int)
_J = _I.T
_I1, _I2, _J1, _J2 = (_I + 1) % 3, (_I + 2) % 3, (_J + 1) % 3, (_J + 2) % 3


def _dot3(x, y) -> np.ndarray:
    """``einsum('...i,...i')`` of contiguous ``[..., 3]`` operands, in its order ``(0 + 2) + 1`` -> ``[...]``."""
    return (x[..., 0] * y[..., 0] + x[..., 2] * y[..., 2]) + x[..., 1] * y[..., 1]


def _clip01(x) -> np.ndarray:
    return np.minimum(np.maximum(x, 0.0), 1.0)


def segments(F: np.ndarray) -> np.ndarray:
    """Capsule end points ``[B, 2L, 3]`` (``[:, :L]`` = `robot.link_segments`' p0, ``[:, L:]`` = p1)
    for FK frames ``F [B, 7, 4, 4]``: the einsum of `robot.link_segments` in its order."""
    Fb = F[:, _BODY2, :3]                                          # [B, 2L, 3, 4]
    return (Fb[..., 0] * _PX + Fb[..., 2] * _PZ) + Fb[..., 1] * _PY + Fb[..., 3]


def link_segments(F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`robot.link_segments`: ``(p0, p1) [B, L, 3]`` for ``F [B, 7, 4, 4]``."""
    p = segments(F)
    return p[:, :L], p[:, L:]


def gripper(F: np.ndarray, gh: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flange rotation ``R [B, 3, 3]`` (a view of ``F``), box centres ``gc [B, 3, 3]`` (`robot.gripper_frames`)
    and world half extents ``ext [B, 3, 3]`` of the boxes with half extents ``gh [3, 3]`` (`robot.robot_aabbs`)."""
    R = F[:, 6, :3, :3]
    Rb, A = R[:, None], np.abs(R)[:, None]                         # [B, 1, 3, 3]: k broadcasts
    gc = (Rb[..., 0] * _G0[:, 0:1] + Rb[..., 2] * _G0[:, 2:3]) + Rb[..., 1] * _G0[:, 1:2]
    ext = (A[..., 0] * gh[:, 0:1] + A[..., 2] * gh[:, 2:3]) + A[..., 1] * gh[:, 1:2]
    return R, gc + F[:, None, 6, :3, 3], ext


def seg_seg_dist2(p0, p1, q0, q1) -> np.ndarray:
    """`robot.seg_seg_dist2` (same operations and order) for contiguous ``[n, 3]`` operands -> ``[n]``."""
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a, e, f, c, b = _dot3(d1, d1), _dot3(d2, d2), _dot3(d2, r), _dot3(d1, r), _dot3(d1, d2)
    den = a * e - b * b
    big = den > 1e-14
    s = np.where(big, _clip01((b * f - c * e) / np.where(big, den, 1.0)), 0.0)
    t = (b * s + f) / np.where(e > 1e-14, e, 1.0)
    sa = np.where(a > 1e-14, a, 1.0)
    s = np.where(t < 0.0, _clip01(-c / sa), s)
    s = np.where(t > 1.0, _clip01((b - c) / sa), s)
    t = _clip01(t)
    diff = (p0 + s[:, None] * d1) - (q0 + t[:, None] * d2)
    return _dot3(diff, diff)


def seg_box_dist2(p0, p1, lo, hi) -> np.ndarray:
    """`robot.seg_box_dist2` (same operations and order) for ``[n, 3]`` operands -> ``[n]``."""
    d = p1 - p0
    safe = np.where(np.abs(d) > 1e-15, d, 1e-15)
    n = len(d)
    ts = np.empty((n, 8))
    ts[:, 0], ts[:, 7] = 0.0, 1.0
    ts[:, 1:4], ts[:, 4:7] = (lo - p0) / safe, (hi - p0) / safe
    ts[:, 1:7] = _clip01(ts[:, 1:7])
    ts.sort(axis=-1)
    ta, tb = ts[:, :-1], ts[:, 1:]
    tm = 0.5 * (ta + tb)
    p0_, d_, lo_, hi_ = p0[:, None], d[:, None], lo[:, None], hi[:, None]
    pm = p0_ + tm[..., None] * d_                                  # [n, 7, 3]
    below, above = pm < lo_, pm > hi_
    act = below | above
    a0 = np.where(act, p0_ - np.where(below, lo_, np.where(above, hi_, 0.0)), 0.0)
    a1 = np.where(act, d_, 0.0)
    m = a0 * a1
    num = -((m[..., 0] + m[..., 1]) + m[..., 2])
    m = a1 * a1
    den = (m[..., 0] + m[..., 1]) + m[..., 2]
    ok = den > 1e-18
    cand = np.empty((n, 15))
    cand[:, :7] = np.minimum(np.maximum(np.where(ok, num / np.where(ok, den, 1.0), tm), ta), tb)
    cand[:, 7:] = ts
    pts = p0_ + cand[..., None] * d_                               # [n, 15, 3]
    g = np.maximum(np.maximum(lo_ - pts, 0.0), pts - hi_)
    return np.min(_dot3(g, g), axis=-1)


def obb_aabb_overlap(R, c, h, lo, hi) -> np.ndarray:
    """`robot.obb_aabb_overlap` (same operations and order; the 9 cross axes at once) for
    ``R [n, 3, 3]`` (contiguous), ``c, h, lo, hi [n, 3]`` -> ``[n]`` bool."""
    cb, hb = 0.5 * (lo + hi), 0.5 * (hi - lo)
    t = cb - c
    A = np.abs(R) + 1e-12
    sep = np.any(np.abs(t) > hb + ((A[..., 0] * h[:, None, 0] + A[..., 2] * h[:, None, 2]) + A[..., 1] * h[:, None, 1]), -1)
    tl = (R[:, 0] * t[:, 0:1] + R[:, 1] * t[:, 1:2]) + R[:, 2] * t[:, 2:3]
    sep |= np.any(np.abs(tl) > h + ((A[:, 0] * hb[:, 0:1] + A[:, 1] * hb[:, 1:2]) + A[:, 2] * hb[:, 2:3]), -1)
    ra = hb[:, _I1] * A[:, _I2, _J] + hb[:, _I2] * A[:, _I1, _J]   # [n, 3, 3]
    rb_ = h[:, _J1] * A[:, _I, _J2] + h[:, _J2] * A[:, _I, _J1]
    tt = np.abs(t[:, _I2] * R[:, _I1, _J] - t[:, _I1] * R[:, _I2, _J])
    sep |= np.any(tt > ra + rb_, axis=(-2, -1))
    return ~sep


# Squared-distance band (m^2) around r^2 where only the exact test decides. `robot.seg_box_dist2`
# returns the squared distance of a point of the segment (so never below the true minimum by more
# than rounding, ~1e-15) and at most ~2e-9 above it (a piece whose active direction is under 1e-9
# is evaluated at its midpoint); a bound outside this band decides as the exact test would.
BAND = 1e-7


def _point_box_d2(p, lo, hi) -> np.ndarray:
    g = np.maximum(np.maximum(lo - p, 0.0), p - hi)
    return _dot3(g, g)


def seg_box_hits(p0, p1, lo, hi, r2) -> np.ndarray:
    """``seg_box_dist2(p0, p1, lo, hi) < r2`` for ``[n, 3]`` segments and boxes, ``r2 [n]`` -> ``[n]``
    bool, with the exact test only where cheap bounds leave it open: the segment's end or mid
    point within the radius (an upper bound) says hit, the gap between the segment's bounding box
    and the box beyond it (a lower bound) says clear, each only outside `BAND`."""
    ub = np.minimum(np.minimum(_point_box_d2(p0, lo, hi), _point_box_d2(p1, lo, hi)),
                    _point_box_d2(0.5 * (p0 + p1), lo, hi))
    g = np.maximum(np.maximum(lo - np.maximum(p0, p1), 0.0), np.minimum(p0, p1) - hi)
    hit = ub < r2 - BAND
    todo = np.flatnonzero(~hit & (_dot3(g, g) <= r2 + BAND))
    if len(todo):
        hit[todo] = seg_box_dist2(p0[todo], p1[todo], lo[todo], hi[todo]) < r2[todo]
    return hit


def overlaps(lo, hi, env_boxes, live) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The AABB prefilters of `robot.robot_hits`, for the states ``live [B]``: robot bodies ``lo, hi
    [B, L + 3, 3]`` vs the obstacles ``[K, 2, 3]`` -> ``[B, L + 3, K]``, the self pairs -> ``[B, P]``
    and the gripper boxes vs the links -> ``[B, 3, G]`` (one all-pairs test, axis by axis)."""
    n = lo.shape[1]
    LO, HI = np.empty((len(lo), n + len(env_boxes), 3)), np.empty((len(lo), n + len(env_boxes), 3))
    LO[:, :n], LO[:, n:], HI[:, :n], HI[:, n:] = lo, env_boxes[:, 0], hi, env_boxes[:, 1]   # [B, L + 3 + K, 3]
    m = live[:, None, None]
    for i in range(3):
        m = m & (lo[:, :, None, i] <= HI[:, None, :, i]) & (LO[:, None, :, i] <= hi[:, :, None, i])
    return m[:, :, L + 3:], m[:, _PA, _PB], m[:, L:, _GL]


def robot_hits(q: np.ndarray, env_boxes: np.ndarray, margin: float, table: float | None = 0.0,
               F: np.ndarray | None = None) -> np.ndarray:
    """`robot.robot_hits` (same signature, same answers): ``q [B, 6]`` -> colliding ``[B]`` bool.

    The same AABB prefilters select the same pairs for the same exact tests; each kind of test
    runs once over all its pairs (capsule vs obstacle and link vs gripper box share one
    segment-box call) on the states the table test left."""
    F = fk_frames(q) if F is None else F
    p = segments(F)
    p0, p1 = p[:, :L], p[:, L:]
    r = rb.LINK_RADII + margin
    gh = _GH + margin
    R, gc, ext = gripper(F, gh)
    mn = np.minimum(p0, p1)
    lo = np.concatenate([mn - r[:, None], gc - ext], 1)          # [B, L + 3, 3]
    hi = np.concatenate([np.maximum(p0, p1) + r[:, None], gc + ext], 1)
    hit = np.zeros(len(F), bool)
    if table is not None:
        zb = gc[..., 2] - np.abs(R[:, 2]) @ _GHT                   # robot's BLAS call, same batch
        hit = ((mn[:, _NB, 2] - rb.LINK_RADII[_NB]).min(1) < table) | (zb.min(1) < table)
    ov_env, ov_self, ov_grip = overlaps(lo, hi, env_boxes, ~hit)
    b, k, e = np.nonzero(ov_env)
    g = k >= L
    if g.any():                                                  # gripper box vs obstacle
        bb, kk, ee = b[g], k[g] - L, e[g]
        hit[bb[obb_aabb_overlap(R[bb], gc[bb, kk], gh[kk], env_boxes[ee, 0], env_boxes[ee, 1])]] = True
    b, k, e = b[~g], k[~g], e[~g]                                 # capsule vs obstacle: segment-box
    sb = [p0[b, k], p1[b, k], env_boxes[e, 0], env_boxes[e, 1], b, k]
    b, k = np.nonzero(ov_self)
    if len(b):
        i, j = _PA[k], _PB[k]
        hit[b[seg_seg_dist2(p0[b, i], p1[b, i], p0[b, j], p1[b, j]) < (r[i] + r[j] - margin) ** 2]] = True
    b, g, k = np.nonzero(ov_grip)                                 # link vs gripper box, in the box frame
    if len(b):
        link, Rn, c = _GL[k], R[b], gc[b, g]
        s = [p0[b, link] - c, p1[b, link] - c]
        s = [(Rn[:, 0] * v[:, 0:1] + Rn[:, 1] * v[:, 1:2]) + Rn[:, 2] * v[:, 2:3] for v in s]   # robot's strided einsum
        sb = [np.concatenate(x) for x in zip(sb, (s[0], s[1], -gh[g], gh[g], b, L + link))]
    if len(sb[4]):
        r2 = np.concatenate([r ** 2, _R2])                        # obstacles: grown radius; gripper: link radius
        hit[sb[4][seg_box_hits(*sb[:4], r2[sb[5]])]] = True
    return hit
