"""The planner's geometric checks compiled with Numba: `robot.robot_hits`, forward kinematics, the
mesh checks' bounding-sphere prefilter and the carried object's prefilter (`carried`), each
deciding only where the answer is certain.

Speed trick module (issue 20): the planner asks these ~2,000-3,000 times per sample with 1-200
states, and NumPy's per-call overhead was most of the cost even in `fastcheck` (~0.6 ms a call);
one compiled loop over the states answers in microseconds. Measured saving: see
`python benchmarks/tables.py` (the reference NumPy checker and this one on the same samples in
one run, arrays asserted equal) and tasks/reorientation/README.md; the user-visible command
`python -m tasks.reorientation.generate --split test --num-samples 24 --workers 1` went from
2.40 to 0.68 CPU-s per sample against the previous commit's `fastcheck` (identical tables);
`carried` took the compiled side of `benchmarks/tables.py` from 0.352 to 0.274 CPU-s per
train sample and from 0.566 to 0.464 on the 16k-face scan (quiet).

Why the answers are the reference's: every test a decision reads (table height, capsule vs box,
box vs box, capsule vs capsule, link vs gripper box, point vs capsule or box) is computed by the
same formula, and compared with its threshold only outside a band far wider than the rounding
of either code: a value inside its band marks the state *undecided*, and a call with any
undecided state is answered by the NumPy path instead (`fastcheck.robot_hits`, the reference's
bits; `workcell.MeshChecker._near`'s own code). The bounding-box prefilters are loosened by
`SLACK`, so they never skip a pair the reference tests; a pair the reference skips has a distance
at least its threshold, so here it can only be clear or undecided. Hits combine by OR, so the
order of the tests does not matter. Values handed on (FK frames, capsule end points, carried
object poses) are NumPy's bits, by the same operations in the same order. The geometry is passed as arguments, not read
as globals: Numba's on-disk cache would freeze globals.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit, types
from numba.extending import intrinsic

from . import fastcheck as fc
from . import kinematics as kin
from . import robot as rb

BAND = fc.BAND            # m^2, around squared-distance thresholds (see `fastcheck.BAND`)
LIN_BAND = 1e-9           # m, around the table heights
REL_BAND = 1e-9           # relative, around the separating-axis inequalities (`_obb_aabb`)
SLACK = 1e-9              # m, loosening of the bounding-box prefilters
NEAR_BAND = 1e-10         # m^2, around the bounding-sphere prefilter of the mesh checks (`near`)
HIT, CLEAR, UNDECIDED = 1, 0, 2


class Geometry(NamedTuple):
    """The arm model as the kernels take it (arguments, in this order: see the module docstring)."""

    body: np.ndarray        # [L] int64: the DH frame each capsule moves with
    P0: np.ndarray          # [L, 3] capsule end points in their body frames
    P1: np.ndarray
    radii: np.ndarray       # [L]
    not_base: np.ndarray    # [L] bool: capsules in the table test
    gbox: np.ndarray        # [3, 2, 3] gripper boxes (centre, half extents), flange frame
    PA: np.ndarray          # [P] int64: self pairs
    PB: np.ndarray
    GL: np.ndarray          # [G] int64: links checked against the gripper boxes


GEOMETRY = Geometry(rb.LINK_BODY.astype(np.int64), np.ascontiguousarray(rb._P0), np.ascontiguousarray(rb._P1),
                    rb.LINK_RADII.copy(), rb._NOT_BASE.copy(), np.ascontiguousarray(rb.GRIPPER_BOXES),
                    rb._PA.astype(np.int64), rb._PB.astype(np.int64), rb._GL.astype(np.int64))


@intrinsic
def _fma(typingctx, a, b, c):
    """``a * b + c`` rounded once (LLVM's fma), as the BLAS kernel behind NumPy's 4x4 matmul computes."""
    def codegen(context, builder, signature, args):
        return builder.fma(*args)
    return types.float64(types.float64, types.float64, types.float64), codegen


@njit(cache=True, nogil=True)
def _mat4(A, B, out):
    """``out = A @ B`` (4 x 4) as NumPy's matmul: its BLAS kernel's fma chain over k = 0..3."""
    for r in range(4):
        for c in range(4):
            acc = _fma(A[r, 0], B[0, c], 0.0)
            acc = _fma(A[r, 1], B[1, c], acc)
            acc = _fma(A[r, 2], B[2, c], acc)
            out[r, c] = _fma(A[r, 3], B[3, c], acc)


@njit(cache=True, nogil=True)
def _fk(q, a, d, alpha):
    B = q.shape[0]
    ca, sa = np.cos(alpha), np.sin(alpha)
    out = np.zeros((B, 7, 4, 4))
    T = np.zeros((4, 4))
    T[3, 3] = 1.0
    for b in range(B):
        for i in range(4):
            out[b, 0, i, i] = 1.0
        for j in range(6):
            ct, st = np.cos(q[b, j]), np.sin(q[b, j])
            T[0, 0], T[0, 1], T[0, 2], T[0, 3] = ct, -st * ca[j], st * sa[j], a[j] * ct
            T[1, 0], T[1, 1], T[1, 2], T[1, 3] = st, ct * ca[j], -ct * sa[j], a[j] * st
            T[2, 1], T[2, 2], T[2, 3] = sa[j], ca[j], d[j]
            _mat4(out[b, j], T, out[b, j + 1])
    return out


_FK_EXACT: bool | None = None      # whether `_fk` gives NumPy's bits here (probed on first use)


def fk_exact() -> bool:
    """Whether the compiled FK equals `kinematics.fk_frames` byte for byte on 64 probe states
    (random, exact zeros, right angles). It rests on how this machine's BLAS kernel sums a 4x4
    product and on the C library's cos / sin; elsewhere `fk_frames` falls back to NumPy."""
    global _FK_EXACT
    if _FK_EXACT is None:
        q = np.random.default_rng(0).uniform(-np.pi, np.pi, (64, 6))
        q[:8], q[8:16, 1::2] = 0.0, -np.pi / 2
        _FK_EXACT = _fk(q, kin.A, kin.D, kin.ALPHA).tobytes() == kin.fk_frames(q).tobytes()
    return _FK_EXACT


def fk_frames(q: np.ndarray) -> np.ndarray:
    """`kinematics.fk_frames` bit for bit (zero signs too), compiled: ``q [B, 6]`` -> ``[B, 7, 4, 4]``.
    NumPy's stacked 4x4 matmul runs its BLAS kernel's fused multiply-add chain over k = 0..3, and
    its cos / sin are the C library's, which Numba calls too; where a probe says otherwise
    (`fk_exact`), this is NumPy's own FK (tests/reorientation/test_jitcheck.py)."""
    if not fk_exact():
        return kin.fk_frames(q)
    q = np.ascontiguousarray(q, dtype=np.float64)
    return _fk(q.reshape(-1, 6), kin.A, kin.D, kin.ALPHA).reshape(q.shape[:-1] + (7, 4, 4))


@njit(cache=True, nogil=True)
def _classify(d, thr, band):
    """HIT if ``d < thr`` beyond the band, CLEAR if ``d >= thr`` beyond it, else UNDECIDED."""
    if d < thr - band:
        return HIT
    if d < thr + band:
        return UNDECIDED
    return CLEAR


@njit(cache=True, nogil=True)
def _boxes_apart(alo, ahi, blo, bhi):
    for i in range(3):
        if alo[i] > bhi[i] + SLACK or blo[i] > ahi[i] + SLACK:
            return True
    return False


@njit(cache=True, nogil=True)
def _point_box_d2(p0, c, d, lo, hi):
    """Squared distance of the point ``p0 + c d`` to the box ``[lo, hi]``."""
    s = 0.0
    for i in range(3):
        x = p0[i] + c * d[i]
        g = max(max(lo[i] - x, 0.0), x - hi[i])
        s += g * g
    return s


@njit(cache=True, nogil=True)
def _seg_box_d2(p0, p1, lo, hi, w):
    """`robot.seg_box_dist2` for one segment and box: the minimum over <= 7 pieces of one quadratic
    each (``w``: scratch of 11 floats)."""
    d, ts = w[:3], w[3:11]
    for i in range(3):
        d[i] = p1[i] - p0[i]
    ts[0], ts[7] = 0.0, 1.0
    for i in range(3):
        s = d[i] if abs(d[i]) > 1e-15 else 1e-15
        ts[1 + i] = min(max((lo[i] - p0[i]) / s, 0.0), 1.0)
        ts[4 + i] = min(max((hi[i] - p0[i]) / s, 0.0), 1.0)
    for i in range(1, 7):                           # insertion sort of the six cuts
        x, j = ts[i], i - 1
        while j >= 1 and ts[j] > x:
            ts[j + 1] = ts[j]
            j -= 1
        ts[j + 1] = x
    best = _point_box_d2(p0, 0.0, d, lo, hi)
    for k in range(7):
        ta, tb = ts[k], ts[k + 1]
        tm = 0.5 * (ta + tb)
        num, den = 0.0, 0.0
        for i in range(3):
            pm = p0[i] + tm * d[i]
            if pm < lo[i]:
                num -= (p0[i] - lo[i]) * d[i]
                den += d[i] * d[i]
            elif pm > hi[i]:
                num -= (p0[i] - hi[i]) * d[i]
                den += d[i] * d[i]
        t = min(max(num / den if den > 1e-18 else tm, ta), tb)
        best = min(best, _point_box_d2(p0, t, d, lo, hi), _point_box_d2(p0, tb, d, lo, hi))
    return best


@njit(cache=True, nogil=True)
def _seg_seg_d2(p0, p1, q0, q1):
    """`robot.seg_seg_dist2` (Ericson 5.1.9) for one pair of segments."""
    a = e = f = c = b = 0.0
    for i in range(3):
        d1, d2, r = p1[i] - p0[i], q1[i] - q0[i], p0[i] - q0[i]
        a, e, f, c, b = a + d1 * d1, e + d2 * d2, f + d2 * r, c + d1 * r, b + d1 * d2
    den = a * e - b * b
    s = min(max((b * f - c * e) / den, 0.0), 1.0) if den > 1e-14 else 0.0
    t = (b * s + f) / (e if e > 1e-14 else 1.0)
    sa = a if a > 1e-14 else 1.0
    if t < 0.0:
        s = min(max(-c / sa, 0.0), 1.0)
    elif t > 1.0:
        s = min(max((b - c) / sa, 0.0), 1.0)
    t = min(max(t, 0.0), 1.0)
    out = 0.0
    for i in range(3):
        g = (p0[i] + s * (p1[i] - p0[i])) - (q0[i] + t * (q1[i] - q0[i]))
        out += g * g
    return out


@njit(cache=True, nogil=True)
def _obb_aabb(R, c, h, lo, hi):
    """`robot.obb_aabb_overlap` with a band: HIT (overlap), CLEAR (a separating axis) or UNDECIDED.

    Axis by axis, |projection| - radius is compared with 0 within `REL_BAND` times the magnitude
    of its terms (positions included, for the rounding of ``t``): relative, because at an
    axis-aligned gripper the cross axes degenerate to ~1e-16 vs the reference's 1e-12 padding."""
    cb, hb = 0.5 * (lo + hi), 0.5 * (hi - lo)
    t, m = cb - c, np.abs(cb) + np.abs(c)           # m: the scale of t's rounding
    A = np.abs(R) + 1e-12
    undecided = False
    for n in range(15):
        if n < 3:                                   # world axis i
            i = n
            x, r = abs(t[i]), hb[i] + (A[i, 0] * h[0] + A[i, 1] * h[1] + A[i, 2] * h[2])
            scale = m[i] + r
        elif n < 6:                                 # box axis i
            i = n - 3
            x = abs(R[0, i] * t[0] + R[1, i] * t[1] + R[2, i] * t[2])
            r = h[i] + (A[0, i] * hb[0] + A[1, i] * hb[1] + A[2, i] * hb[2])
            scale = A[0, i] * m[0] + A[1, i] * m[1] + A[2, i] * m[2] + r
        else:                                       # world_i x box_j
            i, j = (n - 6) // 3, (n - 6) % 3
            i1, i2, j1, j2 = (i + 1) % 3, (i + 2) % 3, (j + 1) % 3, (j + 2) % 3
            x = abs(t[i2] * R[i1, j] - t[i1] * R[i2, j])
            r = (hb[i1] * A[i2, j] + hb[i2] * A[i1, j]) + (h[j1] * A[i, j2] + h[j2] * A[i, j1])
            scale = A[i1, j] * m[i2] + A[i2, j] * m[i1] + r
        band = REL_BAND * scale
        if x - r > band:
            return CLEAR
        if x - r >= -band:
            undecided = True
    return UNDECIDED if undecided else HIT


@njit(cache=True, nogil=True)
def _merge(state, res):
    return HIT if (state == HIT or res == HIT) else max(state, res)


@njit(cache=True, nogil=True)
def _segments(F, body, P0, P1, p0, p1):
    """Capsule end points into ``p0, p1 [L, 3]`` for one state's frames ``F [7, 4, 4]``, in
    `fastcheck.segments`' order of operations (its bits: `near` returns them)."""
    for k in range(len(body)):
        T = F[body[k]]
        for i in range(3):
            p0[k, i] = ((T[i, 0] * P0[k, 0] + T[i, 2] * P0[k, 2]) + T[i, 1] * P0[k, 1]) + T[i, 3]
            p1[k, i] = ((T[i, 0] * P1[k, 0] + T[i, 2] * P1[k, 2]) + T[i, 1] * P1[k, 1]) + T[i, 3]


@njit(cache=True, nogil=True)
def _gripper(F, gbox, gh, gc, lo, hi):
    """Gripper box centres ``gc [3, 3]`` and world AABBs (half extents ``gh [3, 3]``) into ``lo, hi [3, 3]``."""
    for g in range(3):
        for i in range(3):
            gc[g, i] = F[6, i, 0] * gbox[g, 0, 0] + F[6, i, 1] * gbox[g, 0, 1] + F[6, i, 2] * gbox[g, 0, 2] + F[6, i, 3]
            ext = abs(F[6, i, 0]) * gh[g, 0] + abs(F[6, i, 1]) * gh[g, 1] + abs(F[6, i, 2]) * gh[g, 2]
            lo[g, i], hi[g, i] = gc[g, i] - ext, gc[g, i] + ext


@njit(cache=True, nogil=True)
def _to_box_frame(R, c, p, out):
    """``out = R[:3, :3]^T (p - c)``: a point in the frame of a gripper box centred at ``c``."""
    for i in range(3):
        out[i] = R[0, i] * (p[0] - c[0]) + R[1, i] * (p[1] - c[1]) + R[2, i] * (p[2] - c[2])


@njit(cache=True, nogil=True)
def _state(F, env, margin, table, use_table, body, radii, not_base, gbox, PA, PB, GL, p0, p1, lo, hi, gc, gh, w):
    """One state's answer for its FK frames ``F [7, 4, 4]`` (capsule ends ``p0, p1`` filled; the
    rest scratch): HIT, CLEAR or UNDECIDED."""
    L, K = len(body), len(env)
    R = F[6]                                        # the flange rotation is R[:3, :3]
    for k in range(L):
        for i in range(3):
            lo[k, i] = min(p0[k, i], p1[k, i]) - (radii[k] + margin)
            hi[k, i] = max(p0[k, i], p1[k, i]) + (radii[k] + margin)
    _gripper(F, gbox, gh, gc, lo[L:], hi[L:])
    st = CLEAR
    if use_table:
        for k in range(L):
            if not_base[k]:
                st = _merge(st, _classify(min(p0[k, 2], p1[k, 2]) - radii[k], table, LIN_BAND))
        for g in range(3):
            z = gc[g, 2] - (abs(R[2, 0]) * gbox[g, 1, 0] + abs(R[2, 1]) * gbox[g, 1, 1] + abs(R[2, 2]) * gbox[g, 1, 2])
            st = _merge(st, _classify(z, table, LIN_BAND))
    for e in range(K):
        for k in range(L + 3):
            if st == HIT:
                return HIT
            if _boxes_apart(lo[k], hi[k], env[e, 0], env[e, 1]):
                continue
            if k < L:
                rk = radii[k] + margin
                st = _merge(st, _classify(_seg_box_d2(p0[k], p1[k], env[e, 0], env[e, 1], w), rk * rk, BAND))
            else:
                st = _merge(st, _obb_aabb(R, gc[k - L], gh[k - L], env[e, 0], env[e, 1]))
    for n in range(len(PA)):
        i, j = PA[n], PB[n]
        if st == HIT:
            return HIT
        if not _boxes_apart(lo[i], hi[i], lo[j], hi[j]):
            thr = radii[i] + radii[j] + margin
            st = _merge(st, _classify(_seg_seg_d2(p0[i], p1[i], p0[j], p1[j]), thr * thr, BAND))
    s0, s1, nh = w[11:14], w[14:17], w[17:20]
    for g in range(3):
        for i in range(3):
            nh[i] = -gh[g, i]
        for link in GL:
            if st == HIT:
                return HIT
            if _boxes_apart(lo[link], hi[link], lo[L + g], hi[L + g]):
                continue
            _to_box_frame(R, gc[g], p0[link], s0)    # the segment in the box frame
            _to_box_frame(R, gc[g], p1[link], s1)
            st = _merge(st, _classify(_seg_box_d2(s0, s1, nh, gh[g], w), radii[link] ** 2, BAND))
    return st


@njit(cache=True, nogil=True)
def _states(F, env, margin, table, use_table, body, P0, P1, radii, not_base, gbox, PA, PB, GL):
    L = len(body)
    out = np.empty(len(F), np.int8)
    p0, p1, lo, hi = np.empty((L, 3)), np.empty((L, 3)), np.empty((L + 3, 3)), np.empty((L + 3, 3))
    gc, gh, w = np.empty((3, 3)), gbox[:, 1] + margin, np.empty(20)
    for b in range(len(F)):
        _segments(F[b], body, P0, P1, p0, p1)
        out[b] = _state(F[b], env, margin, table, use_table, body, radii, not_base, gbox, PA, PB, GL,
                        p0, p1, lo, hi, gc, gh, w)
    return out


@njit(cache=True, nogil=True)
def _near_states(F, ctr, body, P0, P1, rl2, gbox, gh, rad2, with_grip, p0, p1, near_l, near_g):
    """`workcell.MeshChecker._near` into ``p0, p1 [B, L, 3]``, ``near_l [B, L]``, ``near_g [B, 3]``;
    False (outputs incomplete) as soon as a distance is within `NEAR_BAND` of its threshold."""
    gc, lo, hi, w = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3)), np.empty(3)
    for b in range(len(F)):
        _segments(F[b], body, P0, P1, p0[b], p1[b])
        c = ctr[b]
        for k in range(len(body)):
            dd = cd = 0.0
            for i in range(3):
                d = p1[b, k, i] - p0[b, k, i]
                dd, cd = dd + d * d, cd + (c[i] - p0[b, k, i]) * d
            t = min(max(cd / max(dd, 1e-18), 0.0), 1.0)
            e2 = 0.0
            for i in range(3):
                e = p0[b, k, i] + t * (p1[b, k, i] - p0[b, k, i]) - c[i]
                e2 += e * e
            v = _classify(e2, rl2[k], NEAR_BAND)
            if v == UNDECIDED:
                return False
            near_l[b, k] = v == HIT
        if with_grip:
            _gripper(F[b], gbox, gh, gc, lo, hi)
            for g in range(3):
                _to_box_frame(F[b, 6], gc[g], c, w)    # the centre in the box frame
                d2 = 0.0
                for i in range(3):
                    x = max(abs(w[i]) - gh[g, i], 0.0)
                    d2 += x * x
                v = _classify(d2, rad2, NEAR_BAND)
                if v == UNDECIDED:
                    return False
                near_g[b, g] = v == HIT
    return True


def near(F: np.ndarray, ctr: np.ndarray, rl2: np.ndarray, gh: np.ndarray | None, rad2: float):
    """`workcell.MeshChecker._near`'s answer ``(near_l [B, L], near_g [B, 3], p0, p1 [B, L, 3])`` for
    frames ``F [B, 7, 4, 4]`` and object centres ``ctr [B, 3]`` (links within ``sqrt(rl2) [L]``,
    gripper boxes of half extents ``gh [3, 3]`` (None: not asked) within ``sqrt(rad2)``), or None
    where a distance is too close to its threshold to decide; ``p0, p1`` are `fastcheck`'s bits."""
    F = np.ascontiguousarray(F, dtype=np.float64)
    B, L = len(F), rb.NUM_LINKS
    p0, p1, near_l, near_g = np.empty((B, L, 3)), np.empty((B, L, 3)), np.empty((B, L), bool), np.zeros((B, 3), bool)
    G = GEOMETRY
    ok = _near_states(F, np.ascontiguousarray(ctr, dtype=np.float64), G.body, G.P0, G.P1, rl2, G.gbox,
                      np.zeros((3, 3)) if gh is None else np.ascontiguousarray(gh, dtype=np.float64),
                      float(rad2), gh is not None, p0, p1, near_l, near_g)
    return (near_l, near_g, p0, p1) if ok else None


@njit(cache=True, nogil=True)
def _carried_states(F, T, Ginv, verts, table, use_table, lo, hi, rad2, W, low, near_box):
    """`workcell.MeshChecker.carried_hits`'s prefilter into ``W [B, 4, 4]`` (object poses
    ``(F[:, 6] @ T) @ Ginv``), ``low [B]`` (a hull vertex below ``table``) and ``near_box [B, K]``
    (the bounding sphere reaches box k); False as soon as a value is within its band."""
    tmp = np.empty((4, 4))
    for b in range(len(F)):
        _mat4(F[b, 6], T, tmp)
        _mat4(tmp, Ginv, W[b])
        if use_table:
            zmin = np.inf
            for v in range(len(verts)):
                z = W[b, 2, 0] * verts[v, 0] + W[b, 2, 1] * verts[v, 1] + W[b, 2, 2] * verts[v, 2]
                zmin = min(zmin, z + W[b, 2, 3])
            s = _classify(zmin, table, LIN_BAND)
            if s == UNDECIDED:
                return False
            low[b] = s == HIT
        for k in range(len(lo)):
            d2 = 0.0
            for i in range(3):
                x = max(max(lo[k, i] - W[b, i, 3], 0.0), W[b, i, 3] - hi[k, i])
                d2 += x * x
            s = _classify(d2, rad2, NEAR_BAND)
            if s == UNDECIDED:
                return False
            near_box[b, k] = s == HIT
    return True


_CARRIED_EXACT: bool | None = None   # whether `_mat4` gives NumPy's matmul bits here (probed)


def _carried_exact() -> bool:
    """Whether ``(F @ T) @ Ginv`` compiled equals NumPy's byte for byte on 64 probe frames."""
    global _CARRIED_EXACT
    if _CARRIED_EXACT is None:
        rng = np.random.default_rng(1)
        F = fk_frames(rng.uniform(-np.pi, np.pi, (64, 6)))
        T, G = np.eye(4), np.linalg.qr(rng.normal(size=(4, 4)))[0]
        T[2, 3] = 0.15
        W = np.empty((64, 4, 4))
        _carried_states(F, T, G, np.zeros((0, 3)), 0.0, False, np.zeros((0, 3)), np.zeros((0, 3)),
                        0.0, W, np.zeros(64, bool), np.zeros((64, 0), bool))
        _CARRIED_EXACT = W.tobytes() == (F[:, 6] @ T @ G).tobytes()
    return _CARRIED_EXACT


def carried(F: np.ndarray, T: np.ndarray, Ginv: np.ndarray, verts: np.ndarray | None,
            table: float, lo: np.ndarray, hi: np.ndarray, rad2: float):
    """`workcell.MeshChecker.carried_hits`'s prefilter: ``(W [B, 4, 4], low [B], near_box [B, K])``
    for frames ``F [B, 7, 4, 4]``, the flange-to-TCP ``T`` and inverse grasp ``Ginv`` ([4, 4]),
    the hull ``verts [V, 3]`` (None: no table test) and boxes ``lo, hi [K, 3]`` grown already;
    ``W`` is NumPy's ``F[:, 6] @ T @ Ginv`` bit for bit. None where a value is too close to its
    threshold to decide, or where this machine's matmul rounds otherwise (`_carried_exact`)."""
    if not _carried_exact():
        return None
    B, K = len(F), len(lo)
    W, low, near_box = np.empty((B, 4, 4)), np.zeros(B, bool), np.empty((B, K), bool)
    ok = _carried_states(np.ascontiguousarray(F, dtype=np.float64), T, Ginv,
                         np.zeros((0, 3)) if verts is None else verts, float(table),
                         verts is not None, lo, hi, float(rad2), W, low, near_box)
    return (W, low, near_box) if ok else None


def classify(F: np.ndarray, env_boxes: np.ndarray, margin: float, table: float | None = 0.0) -> np.ndarray:
    """Per state of FK frames ``F [B, 7, 4, 4]``: `HIT`, `CLEAR` or `UNDECIDED` -> ``[B]`` int8."""
    env = np.ascontiguousarray(env_boxes, dtype=np.float64).reshape(-1, 2, 3)
    return _states(np.ascontiguousarray(F, dtype=np.float64), env, float(margin),
                   0.0 if table is None else float(table), table is not None, *GEOMETRY)


def robot_hits(q: np.ndarray, env_boxes: np.ndarray, margin: float, table: float | None = 0.0,
               F: np.ndarray | None = None) -> np.ndarray:
    """`robot.robot_hits` (same signature, same answers): ``q [B, 6]`` -> colliding ``[B]`` bool."""
    F = fk_frames(q) if F is None else F
    c = classify(F, env_boxes, margin, table)
    if (c == UNDECIDED).any():
        return fc.robot_hits(q, env_boxes, margin, table, F)
    return c == HIT


def warm() -> None:
    """Compile (or load from Numba's on-disk cache) every kernel here, on one home state."""
    q = np.array([[0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0]])
    F = fk_frames(q)
    classify(F, np.zeros((1, 2, 3)), 0.0, 0.0)
    near(F, F[:, 6, :3, 3], np.ones(rb.NUM_LINKS), rb.GRIPPER_BOXES[:, 1], 1.0)
    carried(F, np.eye(4), np.eye(4), np.zeros((1, 3)), 0.0, np.zeros((1, 3)), np.ones((1, 3)), 1.0)
