"""The self-assessment of one sample: a pure job ``run_sample(seed, i, ...)``.

A sample = an object, an initial and a target placement (different stable poses) for which
the direct pick-and-place is infeasible, and 25 candidate reorientation placements. The two
stable poses are drawn among the pairs that one regrasp can connect at the grasp level (some
stable pose shares a gripper-table-valid grasp with each: `ObjectData.bridge`), and candidates
use only stable poses with at least one such grasp: a pair no regrasp can connect, or a pose the
gripper cannot pick at all, would make a candidate fail whatever the workcell. Candidate
``j`` lies at table spot ``j // 5`` with the ``j % 5``-th (stable pose, yaw) combination of the
sample; combinations are sorted by (pose, yaw) and the spots run along an arc, so neighbouring
indices are similar placements. Candidate ``j`` passes iff some grasp g1 works at the initial
placement and at ``j``, some g2 at ``j`` and at the target (pre-grasp, grasp and lift all have a
collision-free IK solution on one branch, and the straight approach / lift between them is
collision-free), and the planner finds the four free motions

    home -> pre-grasp(initial, g1)             (object resting at the initial placement)
    lift(initial, g1) -> lift(j, g1)           (object carried)
    pre-grasp(j, g1) -> pre-grasp(j, g2)       (object resting at j)
    lift(j, g2) -> lift(target, g2)            (object carried)

and the whole plan (`SEGMENTS`, as the float32 waypoints the plans file stores) passes the
dense re-check `certify_motion` (0.005 rad, `workcell.CERT` margins). Cost = total joint-space
length (rad) of all motions including approach, lift and placing segments; inf when the
candidate fails. Everything random comes from ``(seed, split, i)``; sample i uses object i mod n.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field

import numpy as np

from fapl_jax.files import atomic_write

from . import jitcheck as jc
from . import seeds
from . import workcell as wc
from .grasps import PREGRASP, grasp_settings_hash, object_grasps, pose_grasp_ok
from .layout import (COLLISION, COMBOS_PER_SPOT, NO_COMMON_GRASP, NO_IK, NO_PLAN, NUM_CANDIDATES,  # noqa: F401
                     NUM_SEGMENTS, NUM_SPOTS, PASSED, PLACEMENT, REASON_NAMES, REASONS, SEGMENTS, UNCERTIFIED)
from .objects import ObjectModel, object_set_hash
from .planning import PlannerConfig, PlanStats, interpolate, path_length, plan
from .stable_poses import stable_poses

LIFT = 0.10                      # lift height above the placement (m)
MAX_JUMP = 1.2                   # max joint change (rad) between pre-grasp / grasp / lift on one branch
MAX_G1, MAX_G2 = 3, 3            # grasps tried per side before a candidate fails with NO_PLAN
MAX_DRAWS = 200                  # draws of (object, placements) before a sample gives up
DRAWS_PER_OBJECT = 12            # draws of one object before the sample moves on to the next object

CERT_RESOLUTION = 0.005          # max joint step (rad) of the dense re-check of a passing plan



@dataclass
class ObjectData:
    """Everything per object that does not depend on a sample (built once per process)."""

    model: ObjectModel
    checker: wc.MeshChecker      # planner margins
    cert_checker: wc.MeshChecker  # certification margins
    S: np.ndarray                # [P, 4, 4] stable poses
    prob: np.ndarray             # [P]
    G: np.ndarray                # [Gn, 4, 4] grasps (TCP in object frame)
    pose_ok: np.ndarray          # [P, Gn] bool: usable at that stable pose whatever x, y, yaw

    @property
    def graspable(self) -> np.ndarray:
        """``[P]`` bool: stable poses with at least one usable grasp."""
        return self.pose_ok.any(axis=1)

    @property
    def bridge(self) -> np.ndarray:
        """``[P, P]`` bool: (a, b), a != b, that one regrasp can connect at the grasp level: some
        stable pose c shares a usable grasp with a and one with b (c = a or b allowed)."""
        share = (self.pose_ok.astype(np.int32) @ self.pose_ok.T.astype(np.int32)) > 0     # [P, P]
        out = (share.astype(np.int32) @ share.astype(np.int32)) > 0
        np.fill_diagonal(out, False)
        return out


def _grasps_cached(model: ObjectModel, checker: wc.MeshChecker, cache_dir: str | None) -> np.ndarray:
    """`object_grasps`, read from / written to ``cache_dir`` when given (keyed by geometry + settings)."""
    if cache_dir is None:
        return object_grasps(model.name, model.mesh, checker)
    key = object_set_hash([model])[:16] + "-" + grasp_settings_hash()[:8]
    path = os.path.join(cache_dir, f"grasps-{model.name}-{key}.npy")
    if os.path.isfile(path):
        try:
            G = np.load(path, allow_pickle=False)
            if G.ndim == 3 and G.shape[1:] == (4, 4) and len(G) and np.all(np.isfinite(G)):
                return G
        except (ValueError, OSError):
            pass                                   # corrupted cache entry: rebuild it below
    G = object_grasps(model.name, model.mesh, checker)
    atomic_write(path, lambda f: np.save(f, G))
    return G


def object_data(model: ObjectModel, arm: wc.ArmChecker = wc.COMPILED, cache_dir: str | None = None) -> ObjectData:
    """Build the `ObjectData` of a model, checked by ``arm``, its grasp set cached in ``cache_dir``."""
    checker = wc.MeshChecker.build(model.mesh, wc.PLAN, arm)
    S, prob = stable_poses(model.mesh)
    # grasps as the plans file stores them (float32), so certification sees exactly them
    G = _grasps_cached(model, checker, cache_dir).astype(np.float32).astype(np.float64)
    pose_ok = np.stack([pose_grasp_ok(s, G) for s in S])
    return ObjectData(model, checker, wc.MeshChecker.build(model.mesh, wc.CERT, arm), S, prob, G, pose_ok)


@dataclass
class ObjectStore:
    """The object models of a run and their `ObjectData`, built on first use and kept: one store
    per process (a worker's), passed to `run_sample` (there is no module-level cache). Reads like
    the list of models (``len``, ``store[k]``)."""

    models: list
    cache_dir: str | None = None            # where grasp sets are cached as .npy (None: not cached)
    arm: wc.ArmChecker = wc.COMPILED
    built: dict = field(default_factory=dict, repr=False)

    def __len__(self) -> int:
        return len(self.models)

    def __getitem__(self, k: int) -> ObjectModel:
        return self.models[k]

    def data(self, k: int) -> ObjectData:
        """The `ObjectData` of model ``k`` (built once)."""
        if k not in self.built:
            self.built[k] = object_data(self.models[k], self.arm, self.cache_dir)
        return self.built[k]


def placement(S: np.ndarray, x: float, y: float, yaw: float) -> np.ndarray:
    """World pose ``[4, 4]`` of an object at stable pose ``S`` placed at (x, y) with ``yaw``."""
    c, s = math.cos(yaw), math.sin(yaw)
    T = np.array([[c, -s, 0, x], [s, c, 0, y], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=np.float64)
    return jc.matmul(T, S).astype(np.float32).astype(np.float64)  # as the table stores it


# ------------------------------------------------------------------ key configurations per (placement, grasp)
@dataclass
class KeyConfigs:
    """Per grasp at one placement: ``stage [Gn]`` (0 unusable or not needed, 1 no IK, 2 every branch
    collides, 3 ok, -1 a branch passed the NumPy checks and awaits FCL), the chosen branch's
    ``q [Gn, 3, 6]`` (pre-grasp, grasp, lift), every branch ``qs [Gn, 3, 8, 6]``, the branches
    still possible ``alive [Gn, 8]`` and the preference order ``order [Gn, 8]``."""

    stage: np.ndarray
    q: np.ndarray
    qs: np.ndarray
    alive: np.ndarray
    order: np.ndarray
    numpy_ok: np.ndarray         # [Gn, 8] branches that passed the NumPy checks


def _tcp_poses(W: np.ndarray, G: np.ndarray) -> np.ndarray:
    """Pre-grasp, grasp and lift TCP poses ``[Gn, 3, 4, 4]`` for grasps ``G`` at placement ``W``."""
    grasp = jc.matmul(W, G)
    pre = grasp.copy()
    pre[:, :3, 3] -= PREGRASP * grasp[:, :3, 2]
    lift = grasp.copy()
    lift[:, 2, 3] += LIFT
    return np.stack([pre, grasp, lift], axis=1)


def key_configs(od: ObjectData, W: np.ndarray, pose: int, need: np.ndarray | None = None) -> KeyConfigs:
    """IK and the NumPy collision checks for the grasps ``need [Gn] bool`` (default: all usable) at
    placement ``W`` (stable pose ``pose``). Branches are tried in order of the pre-grasp's distance
    to home, in batched rounds, until each grasp has a branch that passes or none is left."""
    Gn = len(od.G)
    need = od.pose_ok[pose] if need is None else (need & od.pose_ok[pose])
    use = np.flatnonzero(need)                                         # IK only where the grasp is needed
    stage = np.where(need, 1, 0)
    qs = np.zeros((Gn, 3, 8, 6))
    ok = np.zeros((Gn, 3, 8), bool)
    if len(use):
        qu, oku = od.checker.arm.ik(jc.matmul(_tcp_poses(W, od.G[use]), wc.T_TCP_FLANGE).reshape(-1, 4, 4))
        qs[use], ok[use] = qu.reshape(len(use), 3, 8, 6), oku.reshape(len(use), 3, 8)
    alive = ok.all(axis=1)
    alive &= np.max(np.abs(qs[:, 0] - qs[:, 1]), -1) < MAX_JUMP
    alive &= np.max(np.abs(qs[:, 2] - qs[:, 1]), -1) < MAX_JUMP
    alive &= need[:, None]
    stage = np.where(alive.any(1), 2, stage)
    order = np.argsort(np.linalg.norm(qs[:, 0] - wc.HOME, axis=-1), axis=1, kind="stable")
    numpy_ok = np.zeros((Gn, 8), bool)
    todo = np.flatnonzero(alive.any(1))
    while len(todo):
        # first alive branch of each grasp still to do, in preference order
        ranked = np.take_along_axis(alive[todo], order[todo], axis=1)
        b = order[todo, np.argmax(ranked, axis=1)]
        hit = _key_config_hits(qs[todo, :, b], od.checker.arm)
        numpy_ok[todo[~hit], b[~hit]] = True
        alive[todo[hit], b[hit]] = False
        todo = todo[hit]
        todo = todo[alive[todo].any(1)]
    stage = np.where(numpy_ok.any(1), -1, stage)
    return KeyConfigs(stage, np.zeros((Gn, 3, 6)), qs, alive, order, numpy_ok)


def _key_config_hits(q3: np.ndarray, arm: wc.ArmChecker) -> np.ndarray:
    """Planner-margin checks of branches ``q3 [B, 3, 6]`` (pre-grasp, grasp, lift) against the
    table, the obstacles and the arm itself ``[B]``."""
    n = len(q3)
    hit = wc.robot_env_collision(q3.reshape(-1, 6), margins=wc.PLAN, arm=arm)
    return hit.reshape(n, 3).any(axis=1)


def _validity(mesh_hits, margins: wc.Margins, arm: wc.ArmChecker):
    """A batched validity ``q [B, 6] -> [B]``: the exact NumPy robot checks, then ``mesh_hits(q, F)``
    (FCL, with FK frames ``F``) on the states that passed them."""
    def valid(q: np.ndarray) -> np.ndarray:
        F = arm.frames(q)
        ok = ~wc.robot_env_collision(q, F, margins, arm=arm)
        if ok.any():
            idx = np.flatnonzero(ok)
            ok[idx] = ~mesh_hits(q[idx], F[idx])
        return ok
    return valid


def _free_valid(od: ObjectData, W: np.ndarray, checker=None):
    """Validity of free motions (gripper empty) with the object resting at ``W``."""
    ch = checker or od.checker
    return _validity(lambda q, F: ch.arm_hits_object(q, W, gripper=True, frames=F), ch.margins, ch.arm)


def _carry_valid(od: ObjectData, g: int, table: float | None = 0.002, checker=None):
    """Validity of motions carrying the object by grasp ``g`` (``table``: its least height, None = unchecked)."""
    ch = checker or od.checker
    return _validity(lambda q, F: ch.carried_hits(q, od.G[g], frames=F, table=table), ch.margins, ch.arm)


def _approach_ok(od: ObjectData, W: np.ndarray, g: int, qg: np.ndarray) -> bool:
    """Planner-margin checks of one branch ``qg [3, 6]``: pre-grasp -> grasp with the object resting
    at ``W`` (arm and gripper vs it), grasp -> lift carrying it (it may touch the table as it leaves)."""
    if not np.all(_free_valid(od, W)(interpolate(qg[0], qg[1]))):
        return False
    lift = interpolate(qg[1], qg[2])
    ok = _carry_valid(od, g, table=-wc.LIFT_TABLE_TOL)(lift)
    return bool(np.all(ok) and np.all(_carry_valid(od, g)(lift[-1:])))


def resolve(od: ObjectData, kc: KeyConfigs, W: np.ndarray, g: int) -> bool:
    """Finish the checks of grasp ``g`` at a placement (FCL, lazily; the first good branch is kept)."""
    if kc.stage[g] != -1:
        return kc.stage[g] == 3
    for b in kc.order[g]:
        if not kc.alive[g, b]:
            continue
        if not kc.numpy_ok[g, b] and _key_config_hits(kc.qs[g, :, b][None], od.checker.arm)[0]:
            kc.alive[g, b] = False
            continue
        if _approach_ok(od, W, g, kc.qs[g, :, b]):
            kc.stage[g], kc.q[g] = 3, kc.qs[g, :, b]
            return True
        kc.alive[g, b] = False
    kc.stage[g] = 2
    return False


def _segments_length(q: np.ndarray) -> float:
    """Length of pre-grasp -> grasp -> lift ``q [3, 6]``."""
    return float(np.linalg.norm(q[1] - q[0], axis=-1) + np.linalg.norm(q[2] - q[1], axis=-1))


# ------------------------------------------------------------------ one sample
@dataclass
class Sample:
    """Result of one job (arrays per candidate have length 25)."""

    object_id: int
    init_pose: int
    target_pose: int
    initial: np.ndarray          # [4, 4]
    target: np.ndarray           # [4, 4]
    cand_pose_idx: np.ndarray    # [25] int
    cand_yaw: np.ndarray         # [25]
    candidate: np.ndarray        # [25, 4, 4]
    passed: np.ndarray           # [25] bool
    cost: np.ndarray             # [25] float (inf where failed)
    reason: np.ndarray           # [25] int
    grasp1: np.ndarray           # [25] int (-1 where failed)
    grasp2: np.ndarray           # [25] int
    direct_passed: bool
    direct_reason: int
    draws: int                   # draws rejected (direct feasible / colliding) + 1
    stats: PlanStats
    seconds: float               # CPU seconds of the job
    index: int = -1
    plans: list = None           # [(candidate j, [NUM_SEGMENTS] waypoint arrays [K, 6] float32)] of passing candidates
    grasp_poses: np.ndarray = None   # [25, 2, 4, 4] float32 TCP-in-object poses of grasp1/grasp2 (junk where -1)


class _Job:
    """Planning context of one sample: caches of key configurations and motions, query seeds."""

    def __init__(self, od: ObjectData, base_seed: int, cfg: PlannerConfig):
        self.od, self.cfg, self.stats = od, cfg, PlanStats()
        self.base_seed = base_seed                 # `seeds.draw_seed`
        self.kc: dict = {}
        self.motions: dict = {}
        self.cert: dict = {}
        self.init_pose = self.target_pose = -1

    def keys(self, name, W, pose) -> KeyConfigs:
        """Key configurations of a placement; a candidate only needs the grasps it can share with
        the initial or the target pose."""
        if name not in self.kc:
            need = None
            if name[0] == "cand":
                need = self.od.pose_ok[self.init_pose] | self.od.pose_ok[self.target_pose]
            self.kc[name] = key_configs(self.od, W, pose, need)
        return self.kc[name]

    def motion(self, key, valid, q0, q1) -> np.ndarray | None:
        """Planned path ``[K, 6]`` (None if no plan) of a cached motion ``key``."""
        if key not in self.motions:
            self.motions[key] = plan(valid, q0, q1, seeds.query_seed(self.base_seed, key), self.cfg, self.stats)
        return self.motions[key]

    def certified(self, key, path: np.ndarray, kind: str, ctx) -> bool:
        """Dense CERT-margin check of one motion (cached by ``key``); see `certify_motion`."""
        if key not in self.cert:
            self.cert[key] = certify_motion(self.od, path, kind, ctx)
            self.stats.extra.setdefault("cert_fail", []).append(int(not self.cert[key]))
        return self.cert[key]


def _usable(job: _Job, a: tuple, b: tuple, want: int = max(MAX_G1, MAX_G2)) -> tuple[np.ndarray, int]:
    """Grasps that pass all key-configuration checks at placements ``a`` and ``b`` (each (name, W, pose)),
    ordered by joint distance, and the failure reason if there is none."""
    od = job.od
    both = od.pose_ok[a[2]] & od.pose_ok[b[2]]
    if not both.any():
        return np.zeros(0, int), NO_COMMON_GRASP
    ka, kb = job.keys(*a), job.keys(*b)
    reach = (ka.stage != 1) & (ka.stage != 0) & (kb.stage != 1) & (kb.stage != 0)
    if not reach.any():
        return np.zeros(0, int), NO_IK
    pending = np.flatnonzero(both & (ka.stage != 2) & (kb.stage != 2))
    if not len(pending):
        return np.zeros(0, int), COLLISION
    # order by the distance between the preferred candidate branches' lift configurations
    qa = ka.qs[pending, 2, np.argmax(ka.numpy_ok[pending], axis=1)]
    qb = kb.qs[pending, 2, np.argmax(kb.numpy_ok[pending], axis=1)]
    pending = pending[np.argsort(np.linalg.norm(qa - qb, axis=-1), kind="stable")]
    good = []
    for g in pending:
        if resolve(od, ka, a[1], g) and resolve(od, kb, b[1], g):
            good.append(g)
            if len(good) >= want:
                break
    if not good:
        return np.zeros(0, int), COLLISION
    good = np.array(good)
    d = np.linalg.norm(ka.q[good, 2] - kb.q[good, 2], axis=-1)
    return good[np.argsort(d, kind="stable")], PASSED


def certify_motion(od: ObjectData, path: np.ndarray, kind: str, ctx) -> bool:
    """Re-check a motion ``path [K, 6]`` (straight joint edges between waypoints) at
    `CERT_RESOLUTION` with the `workcell.CERT` margins: free / approach with the object resting
    at ``ctx`` (a pose ``[4, 4]``), lift / carry holding it by grasp index ``ctx``."""
    q = dense(path, CERT_RESOLUTION)
    ch = od.cert_checker
    if kind in ("free", "approach"):
        return bool(np.all(_free_valid(od, ctx, ch)(q)))
    table = -wc.LIFT_TABLE_TOL if kind == "lift" else wc.CERT.table
    return bool(np.all(_carry_valid(od, ctx, table, ch)(q)))


def dense(path: np.ndarray, resolution: float) -> np.ndarray:
    """All states ``[n, 6]`` of a waypoint path ``[K, 6]``, no joint stepping more than ``resolution``."""
    if len(path) == 1:
        return path
    return np.concatenate([interpolate(a, b, resolution)[:-1] for a, b in zip(path[:-1], path[1:])] + [path[-1:]])


def _side(job: _Job, src: tuple, dst: tuple, g: int, start_key, start_q) -> list | None:
    """Paths of start -> pre(src) -> grasp -> lift -> carry -> lift(dst) -> grasp(dst) with grasp ``g``
    as ``[(key, path)]`` (5 motions), or None if a free motion has no plan."""
    od = job.od
    ks, kd = job.keys(*src), job.keys(*dst)
    key_a = (start_key, ("pre", src[0], g))
    a = job.motion(key_a, _free_valid(od, src[1]), start_q, ks.q[g, 0])
    if a is None:
        return None
    key_c = (("lift", src[0], g), ("lift", dst[0], g))
    c = job.motion(key_c, _carry_valid(od, g), ks.q[g, 2], kd.q[g, 2])
    if c is None:
        return None
    return [(key_a, a), (("appr", src[0], g), ks.q[g, :2]), (("up", src[0], g), ks.q[g, 1:]),
            (key_c, c), (("down", dst[0], g), kd.q[g, [2, 1]])]


def direct(job: _Job, init: tuple, tgt: tuple) -> tuple[bool, int]:
    """Whether the direct pick-and-place initial -> target is possible as far as its key
    configurations go (one grasp usable at both placements: IK, collision-free pre-grasp / grasp /
    lift, approach and lift), and the failure reason. Its free motions are not planned: a draw
    with such a grasp is rejected either way (planning failures are rare: 0.02% of the
    candidate failures of the v1 tables), and planning them cost half the generator's time."""
    good, reason = _usable(job, init, tgt, want=1)
    return (True, PASSED) if len(good) else (False, reason)


def _round32(path: np.ndarray) -> np.ndarray:
    """Waypoints as stored in the plans file (float32), back in float64: certification sees exactly them."""
    return np.asarray(path, np.float32).astype(np.float64)


def candidate(job: _Job, init: tuple, cand: tuple, tgt: tuple) -> tuple[float, int, int, int, list | None]:
    """(cost, reason, g1, g2, plan) of one reorientation candidate; the plan (the `SEGMENTS`
    waypoint arrays, float32) has passed `certify_motion` motion by motion."""
    od = job.od
    if wc.object_env_collision(od.checker.vertices, cand[1], od.checker):
        return np.inf, PLACEMENT, -1, -1, None
    g1s, r1 = _usable(job, init, cand)
    g2s, r2 = (_usable(job, cand, tgt) if len(g1s) else (np.zeros(0, int), PASSED))
    if not len(g1s) or not len(g2s):
        return np.inf, (r1 if not len(g1s) else r2), -1, -1, None
    kc, kt = job.keys(*cand), job.keys(*tgt)
    uncertified = False
    for g1 in g1s[:MAX_G1]:
        first = _side(job, init, cand, g1, "home", wc.HOME)
        if first is None:
            continue
        for g2 in g2s[:MAX_G2]:
            key_r = (("pre", cand[0], g1), ("pre", cand[0], g2))
            regrasp = kc.q[g1, :1][[0, 0]] if g2 == g1 else job.motion(
                key_r, _free_valid(od, cand[1]), kc.q[g1, 0], kc.q[g2, 0])
            if regrasp is None:
                continue
            key_s = (("lift", cand[0], g2), ("lift", tgt[0], g2))
            second = job.motion(key_s, _carry_valid(od, g2), kc.q[g2, 2], kt.q[g2, 2])
            if second is None:
                continue
            motions = first + [(("appr", cand[0], g1), kc.q[g1, [1, 0]]), (key_r, regrasp),
                               (("appr", cand[0], g2), kc.q[g2, :2]), (("up", cand[0], g2), kc.q[g2, 1:]),
                               (key_s, second), (("down", tgt[0], g2), kt.q[g2, [2, 1]])]
            ctx = {"init": init[1], "cand": cand[1], 1: int(g1), 2: int(g2)}
            paths = [_round32(p) for _, p in motions]
            if all(job.certified((key, kind), p, kind, ctx[c])
                   for (key, _), p, (_, kind, c, _) in zip(motions, paths, SEGMENTS)):
                total = float(sum(path_length(p) for _, p in motions))
                return total, PASSED, int(g1), int(g2), [p.astype(np.float32) for p in paths]
            uncertified = True
    return np.inf, (UNCERTIFIED if uncertified else NO_PLAN), -1, -1, None


CANDIDATE_COMBOS = ("spread", "near")
"""How a sample's 5 (stable pose, yaw) combinations are drawn: ``spread`` (the default: each
pose's yaws evenly around the circle) or ``near`` (issue 32's near-duplicate variant: the same
draws, then combos 1 and 3 replaced by combos 0 and 2 turned by `NEAR_YAW_DEG`, so two pairs of
candidates per spot differ by a few degrees of yaw and are planned independently)."""
NEAR_YAW_DEG = 5.0


def candidate_combos(rng: np.random.Generator, prob: np.ndarray,
                     allowed: np.ndarray | None = None, combos: str = "spread") -> tuple[np.ndarray, np.ndarray]:
    """The 5 (stable pose, yaw) combinations of a sample, sorted by (pose, yaw): ``([5] int, [5])``,
    drawn among the stable poses ``allowed [P]`` (default all) with probabilities ``prob``;
    ``combos`` one of `CANDIDATE_COMBOS` (both take the same draws from ``rng``)."""
    if allowed is not None:
        idx = np.flatnonzero(allowed)
        poses, yaws = candidate_combos(rng, prob[idx] / prob[idx].sum(), combos=combos)
        return idx[poses], yaws
    P = len(prob)
    if P >= COMBOS_PER_SPOT:
        poses = np.sort(rng.choice(P, COMBOS_PER_SPOT, replace=False, p=prob))
        counts = np.ones(COMBOS_PER_SPOT, int)
    else:
        poses = np.arange(P)
        counts = np.ones(P, int)
        for k in range(COMBOS_PER_SPOT - P):
            counts[np.argsort(-prob, kind="stable")[k % P]] += 1
    yaw0 = rng.uniform(0, 2 * np.pi)
    pose_out, yaw_out = [], []
    for p, m in zip(poses, counts):
        for r in range(m):
            pose_out.append(p)
            yaw_out.append(np.mod(yaw0 + 2 * np.pi * r / m, 2 * np.pi))
    pose_out, yaw_out = np.array(pose_out), np.array(yaw_out)
    if combos == "near":
        for k in (1, 3):
            pose_out[k] = pose_out[k - 1]
            yaw_out[k] = np.mod(yaw_out[k - 1] + np.deg2rad(NEAR_YAW_DEG), 2 * np.pi)
    elif combos != "spread":
        raise ValueError(f"candidate combos {combos!r}: use one of {CANDIDATE_COMBOS}")
    order = np.lexsort((yaw_out, pose_out))
    return pose_out[order], yaw_out[order]


def draw_pose_pair(rng: np.random.Generator, od: ObjectData) -> tuple[int, int] | None:
    """(initial, target) stable poses, P(a, b) proportional to prob[a] prob[b] over the `bridge`
    pairs; None if the object has none (the sample moves on to the next object)."""
    w = (od.prob[:, None] * od.prob[None, :]) * od.bridge
    if not w.any():
        return None
    k = rng.choice(w.size, p=(w / w.sum()).ravel())
    return divmod(int(k), len(od.prob))


def _draw_placement(rng, od: ObjectData, pose: int) -> np.ndarray | None:
    r = rng.uniform(*wc.PLACE_RADIUS)
    a = rng.uniform(*wc.PLACE_ANGLE)
    W = placement(od.S[pose], r * math.cos(a), r * math.sin(a), rng.uniform(0, 2 * np.pi))
    return None if wc.object_env_collision(od.checker.vertices, W, od.checker) else W


def run_sample(seed: int, index: int, objects: ObjectStore | list[ObjectModel], cfg: PlannerConfig | None = None,
               planner_seed: int = 0, split: int = 0, arm: wc.ArmChecker | None = None,
               combos: str = "spread") -> Sample:
    """The pure job of sample ``index`` of split ``split`` (`seeds.SPLIT_ID`): draws from
    ``(seed, split, index)``, plans with ``planner_seed`` (every seed: `seeds`), checks the arm
    with ``arm`` (default: the store's, `workcell.COMPILED`, the producer; `workcell.REFERENCE`
    for benchmarks), draws its candidates by ``combos`` (`CANDIDATE_COMBOS`). Pass an
    `ObjectStore` to keep the objects' data between calls."""
    cfg = cfg or PlannerConfig()
    store = objects if isinstance(objects, ObjectStore) else ObjectStore(list(objects))
    if arm is not None and arm is not store.arm:
        store = ObjectStore(store.models, store.cache_dir, arm)
    t0 = time.process_time()
    rng = seeds.sample_rng(seed, split, index)
    stats = PlanStats()
    for draw in range(1, MAX_DRAWS + 1):
        # object i mod n (uniform); one that keeps giving feasible direct moves hands over to the next
        oid = (index + (draw - 1) // DRAWS_PER_OBJECT) % len(objects)
        od = store.data(oid)
        pair = draw_pose_pair(rng, od)
        if pair is None:
            continue
        pi, pt = pair
        Wi, Wt = _draw_placement(rng, od, pi), _draw_placement(rng, od, pt)
        poses, yaws = candidate_combos(rng, od.prob, od.graspable, combos)
        if Wi is None or Wt is None:
            continue
        job = _Job(od, seeds.draw_seed(seed, split, index, draw, planner_seed), cfg)
        init, tgt = ("init", Wi, int(pi)), ("target", Wt, int(pt))
        job.init_pose, job.target_pose = int(pi), int(pt)
        ok, dreason = direct(job, init, tgt)
        if ok:
            _add(stats, job.stats)
            continue
        cost = np.full(NUM_CANDIDATES, np.inf)
        reason = np.zeros(NUM_CANDIDATES, int)
        grasp = -np.ones((NUM_CANDIDATES, 2), int)
        cands = np.zeros((NUM_CANDIDATES, 4, 4))
        plans = []
        for j in range(NUM_CANDIDATES):
            s, k = divmod(j, COMBOS_PER_SPOT)
            cands[j] = placement(od.S[poses[k]], *wc.SPOTS[s], yaws[k])
            c, r, g1, g2, path = candidate(job, init, (("cand", j), cands[j], int(poses[k])), tgt)
            cost[j], reason[j], grasp[j] = c, r, (g1, g2)
            if path is not None:
                plans.append((j, path))
        _add(stats, job.stats)
        return Sample(oid, int(pi), int(pt), Wi, Wt, np.tile(poses, NUM_SPOTS), np.tile(yaws, NUM_SPOTS), cands,
                      reason == PASSED, cost, reason, grasp[:, 0], grasp[:, 1], False, int(dreason), draw,
                      stats, time.process_time() - t0, index, plans,
                      od.G[np.maximum(grasp, 0)].astype(np.float32))
    raise RuntimeError(f"sample {index}: no (object, placements) with an infeasible direct pick-and-place "
                       f"in {MAX_DRAWS} draws; check the workcell layout")


def _add(into: PlanStats, new: PlanStats) -> None:
    """Add the counters of ``new`` into ``into``."""
    for f in ("straight", "ompl_calls", "ompl_solved", "guard_hits", "seconds_ompl"):
        setattr(into, f, getattr(into, f) + getattr(new, f))
    for k, v in new.extra.items():
        into.extra.setdefault(k, []).extend(v)
