"""A split's stored plans in MuJoCo: the input checks, the plan draw, workers, the report.

`load_inputs` refuses plans made from other geometry (one-line `UserError`): the table and the
plans file must match the sha256 in the tables' manifest, and the object meshes built here and
the arm model of `robot` the manifest's ``object_set_hash`` and ``arm_model_sha256``
(`tables.check_geometry`; ``--allow-other-geometry`` turns that into a warning). `execute_plans` runs plans over ``workers`` processes (each builds the MuJoCo
model of an object once per `Settings`); outcomes do not depend on the worker count (each plan
starts from a reset model). `summarize` builds the JSON report.
"""

from __future__ import annotations

import contextlib
import json
import os
import time
from collections import Counter

import numpy as np

from fapl_jax.errors import UserError
from fapl_jax.files import atomic_write_bytes

from . import scene as sc
from fapl_jax.files import file_sha256 as sha256  # noqa: F401 (batch.sha256, one hash for all)
from .run import REASONS, PlanInput

OUTCOMES_SCHEMA = "fapl-jax/reorientation-physics/1"
PALM_TIGHT = 0.001          # m: a planned palm-object clearance below this at a grasp is "tight"


def load_inputs(tables: str, split: str, objects_dir: str | None = None, allow_other_geometry: bool = False) -> dict:
    """The table, plans, manifest and object models of a split, checked against each other and
    against this checkout's geometry (`tables.check_geometry`: object set and arm model hashes;
    with ``allow_other_geometry`` a mismatch is a warning in ``geometry_warnings``)."""
    from ..selfassess import robot as rb
    from ..selfassess.objects import get_objects, object_set_hash
    from ..selfassess.tables import TableError, check_geometry, load_plans, load_split, plans_path
    try:
        table, manifest = load_split(split, tables)
        path = os.path.join(tables, f"{split}.npz")
        ppath = plans_path(path)
        entry = manifest["splits"][split]
        if not os.path.isfile(ppath):
            raise UserError(f"{ppath}: no plans file beside the table; regenerate the tables")
        psha = sha256(ppath)
        if entry.get("plans_sha256") not in (None, psha):
            raise UserError(f"{ppath}: sha256 does not match {tables}/manifest.json; the plans changed after "
                            f"generation, regenerate the tables")
        plans = load_plans(ppath, table)
        objects = get_objects(objects_dir)
    except TableError as e:
        raise UserError(f"--tables {tables}: {e}") from None
    except (FileNotFoundError, ValueError) as e:
        raise UserError(f"--objects: {e}") from None
    h = object_set_hash(objects)
    try:
        warnings = check_geometry(manifest, f"--tables {tables}", h, rb.ARM_MODEL_SHA256, allow_other_geometry)
    except TableError as e:
        raise UserError(str(e)) from None
    return {"table": table, "plans": plans, "manifest": manifest, "objects": objects,
            "sha256": {f"{split}.npz": entry["sha256"], f"{split}.plans.npz": psha}, "object_set_hash": h,
            "arm_model_sha256": rb.ARM_MODEL_SHA256, "geometry_warnings": warnings}


def choose(n_plans: int, sample: int | None, seed: int) -> np.ndarray:
    """Plan indices to execute, sorted: all, or ``sample`` drawn without replacement by ``seed``."""
    if sample is None or sample >= n_plans:
        return np.arange(n_plans)
    return np.sort(np.random.default_rng(seed).choice(n_plans, sample, replace=False))


def plan_input(inp: dict, p: int) -> tuple[int, PlanInput, dict]:
    """(object id, `PlanInput`, identity) of plan ``p``."""
    t, P = inp["table"], inp["plans"]
    r = int(np.flatnonzero(t["index"] == P["plan_index"][p])[0])
    j = int(P["plan_candidate"][p])
    off = P["seg_offset"][p]
    segs = [P["waypoints"][off[s]:off[s + 1]].astype(np.float64) for s in range(len(off) - 1)]
    f = lambda a: np.asarray(a, np.float64)  # noqa: E731
    pi = PlanInput(f(t["initial_pose"][r]), f(t["candidate_pose"][r, j]), f(t["target_pose"][r]),
                   f(P["grasp_pose"][p]), segs)
    oid = int(t["object_id"][r])
    return oid, pi, {"plan": int(p), "sample": int(t["index"][r]), "candidate": j, "object_id": oid}


# ---------------------------------------------------------------- workers
def _pieces(obj, cache: dict) -> list:
    """The convex decomposition of an object (`decompose.convex_pieces`), built once per ``cache``."""
    from .decompose import convex_pieces
    pk = ("pieces", obj.name)
    if pk not in cache:
        cache[pk] = convex_pieces(obj.mesh)
    return cache[pk]


def _symmetry(obj, cache: dict):
    """The rotational symmetry of an object (`symmetry.derive`), derived once per ``cache``."""
    from .symmetry import derive
    key = ("symmetry", obj.name)
    if key not in cache:
        cache[key] = derive(obj.mesh)
    return cache[key]


def _sim(obj, st: sc.Settings, cache: dict | None = None):
    """The `run.Sim` of an object under settings; ``cache`` (a worker's state) keeps each
    object's decomposition, symmetry and model for the plans that follow."""
    from .run import Sim
    cache = {} if cache is None else cache
    key = (obj.name, st)
    if key not in cache:
        cache[key] = Sim(obj.mesh, _pieces(obj, cache), st, _symmetry(obj, cache))
    return cache[key]


def _job(cache: dict, args) -> dict:
    obj, plan, ident, st = args
    from .run import execute
    out = execute(_sim(obj, st, cache), plan)
    return dict(ident, object=obj.name, **out)


def warnings_to_stderr() -> None:
    """MuJoCo's warnings in this process go to stderr, one line each, instead of into a
    MUJOCO_LOG.TXT in the working directory."""
    import sys

    import mujoco
    mujoco.set_mju_user_warning(lambda msg: print(f"warning: MuJoCo: {msg}", file=sys.stderr))


def worker_state() -> dict:
    """A worker's state: its model cache (empty), with `warnings_to_stderr`."""
    warnings_to_stderr()
    return {}


def runner(workers: int):
    """The plan runner of ``workers`` processes (`tasks.commands.workers`; this process for
    one); each worker's state is its model cache. Close it (``with``) to stop and reap them."""
    from tasks.commands import workers as wk
    return wk.start(workers, worker_state, (), _job)


def execute_plans(inp: dict, chosen: np.ndarray, st: sc.Settings, workers: int = 1, pool=None,
                  on_done=None) -> list[dict]:
    """Outcomes (one dict per plan, in ``chosen`` order) of the chosen plans under settings ``st``
    (over ``pool``, a `runner`, when given: its workers keep their models from earlier calls);
    ``on_done()`` after each plan (a progress bar)."""
    jobs = []
    for p in chosen:
        oid, pi, ident = plan_input(inp, int(p))
        jobs.append((inp["objects"][oid], pi, ident, st))
    # group by object so a worker builds few models; results are put back in order
    order = sorted(range(len(jobs)), key=lambda k: (jobs[k][2]["object_id"], k))
    out = [None] * len(jobs)
    with contextlib.ExitStack() as stack:
        run = pool if pool is not None else stack.enter_context(runner(workers))
        for k, r in run.map_unordered([jobs[k] for k in order]):
            out[order[k]] = r
            if on_done is not None:
                on_done()
    return out


def execute_resumable(inp: dict, chosen: np.ndarray, st: sc.Settings, workers: int, progress: str,
                      header: dict, chunk: int = 64, log=print, on_done=None) -> list[dict]:
    """`execute_plans` in chunks of ``chunk`` plans, each chunk's outcomes appended (one JSON
    line per plan, fsynced) to ``progress``; a rerun with the same ``header`` (tables, settings,
    plans) skips what is there, so an interrupted split loses at most one chunk. A torn last
    line is dropped; another header or a line that is not a valid outcome of one of these
    plans is refused (delete the file to restart)."""
    done = read_progress(progress, header, chosen)
    if not done:
        atomic_write_bytes(progress, (json.dumps({"header": header}) + "\n").encode())
    todo = [int(p) for p in chosen if int(p) not in done]
    if done:
        log(f"resuming: {len(done)} of {len(chosen)} plans already in {progress}")
    if not todo:
        return [done[int(p)] for p in chosen]
    with runner(workers) as pool:   # one pool for every chunk: models built once
        for start in range(0, len(todo), chunk):
            outs = execute_plans(inp, np.asarray(todo[start:start + chunk]), st, workers, pool, on_done)
            with open(progress, "a") as f:
                f.writelines(json.dumps(o) + "\n" for o in outs)
                f.flush()
                os.fsync(f.fileno())
            done.update({int(o["plan"]): o for o in outs})
            log(f"executed {len(done)} / {len(chosen)} plans")
    return [done[int(p)] for p in chosen]


_NUMBER = (int, float)
OUTCOME_FIELDS = {"plan": int, "sample": int, "candidate": int, "object_id": int, "object": str,
                  "success": bool, "reason": str, "event": (dict, type(None)), "grasps": list,
                  "planned_palm_clearance_m": list, "sim_seconds": _NUMBER, "cpu_seconds": _NUMBER}
"""The fields of an outcome line (`run.execute` plus the plan's identity) and their types."""


def outcome_problem(o, plans: set[int] | None = None) -> str | None:
    """What is wrong with one outcome read back (a field missing or of another type, a reason
    not in `REASONS`, success not matching it, a plan not among ``plans``), else None."""
    if not isinstance(o, dict):
        return f"a {type(o).__name__}, not an outcome object"
    for name, kind in OUTCOME_FIELDS.items():
        if name not in o:
            return f"no field {name!r}"
        value = o[name]
        if not isinstance(value, kind) or (kind in (int, _NUMBER) and isinstance(value, bool)):
            return f"field {name!r} is {value!r}, not of the outcome's type"
    if o["reason"] not in REASONS:
        return f"reason {o['reason']!r} is not one of {', '.join(REASONS)}"
    if o["success"] != (o["reason"] == "success"):
        return f"success {o['success']} contradicts reason {o['reason']!r}"
    if not all(isinstance(x, _NUMBER) and not isinstance(x, bool) for x in o["planned_palm_clearance_m"]):
        return "planned_palm_clearance_m holds a non-number"
    if plans is not None and o["plan"] not in plans:
        return f"plan {o['plan']} is not one of the plans this run executes"
    return None


def read_progress(path: str, header: dict, chosen=None) -> dict[int, dict]:
    """Outcomes by plan from a progress file written under ``header`` (empty if none); every
    line's fields and types are checked (`outcome_problem`)."""
    if not os.path.isfile(path):
        return {}
    with open(path) as f:
        lines = f.read().split("\n")
    fix = f"delete {path} to start the split again"
    try:
        first = json.loads(lines[0])["header"]
    except (ValueError, KeyError, TypeError):
        raise UserError(f"{path}: not a progress file of this command; {fix}") from None
    if first != json.loads(json.dumps(header)):
        raise UserError(f"{path}: written for other tables, settings or plans; {fix}")
    plans = None if chosen is None else {int(p) for p in chosen}
    done = {}
    for k, line in enumerate(lines[1:], start=2):
        if not line:
            continue
        try:
            o = json.loads(line)
        except ValueError:
            if k == len(lines):  # the torn tail of an interrupted append
                break
            raise UserError(f"{path}: line {k} is not JSON; {fix}") from None
        problem = outcome_problem(o, plans)
        if problem:
            raise UserError(f"{path}: line {k} is not an outcome of this run ({problem}); {fix}")
        done[o["plan"]] = o
    return done


# ---------------------------------------------------------------- report
def _quantiles(x: list) -> dict | None:
    x = np.asarray([v for v in x if v is not None], float)
    if not len(x):
        return None
    return {"n": int(len(x)), "mean": round(float(x.mean()), 5), "median": round(float(np.median(x)), 5),
            "p90": round(float(np.quantile(x, 0.9)), 5), "max": round(float(x.max()), 5)}


def grasp_closure(outcomes: list[dict]) -> dict:
    """Finger closure vs the grasp model over every grasp closed: width error (measured - expected, m)
    and each finger's contact offset from the expected contact point (m)."""
    g = [x for o in outcomes for x in o["grasps"]]
    werr = [x["width_measured_m"] - x["width_expected_m"] for x in g if x["width_expected_m"] is not None]
    off = [x[k] for x in g for k in ("offset_left_m", "offset_right_m") if x[k] is not None]
    no_contact = sum(1 for x in g for k in ("contacts_left", "contacts_right") if x[k] == 0)
    return {"grasps_closed": len(g), "width_error_m": _quantiles(werr), "abs_width_error_m": _quantiles(np.abs(werr).tolist()),
            "contact_offset_m": _quantiles(off), "fingers_without_contact": int(no_contact)}


def summarize(outcomes: list[dict], object_names: list[str]) -> dict:
    """The report: agreement K / N, reasons, per object, grasp closure, CPU."""
    n = len(outcomes)
    k = sum(o["success"] for o in outcomes)
    reasons = Counter(o["reason"] for o in outcomes)
    per = {}
    for name in object_names:
        os_ = [o for o in outcomes if o["object"] == name]
        if os_:
            c = Counter(o["reason"] for o in os_)
            per[name] = {"plans": len(os_), "succeeded": int(c["success"]),
                         "reasons": {r: int(c[r]) for r in REASONS if c[r]}}
    contacts = Counter("-".join(sorted(o["event"]["bodies"])) for o in outcomes if o["reason"] == "unplanned_contact")
    cpu = float(sum(o["cpu_seconds"] for o in outcomes))
    tight = [o for o in outcomes if min(o["planned_palm_clearance_m"]) < PALM_TIGHT]
    return {"plans": n, "succeeded": int(k), "agreement": (k / n) if n else None,
            "reasons": {r: int(reasons[r]) for r in REASONS},
            "per_object": per, "unplanned_contact_pairs": dict(contacts.most_common()),
            "grasp_closure": grasp_closure(outcomes),
            "palm_clearance": {"threshold_m": PALM_TIGHT, "plans_below": len(tight),
                               "succeeded_below": int(sum(o["success"] for o in tight)),
                               "unplanned_contact_below": int(sum(o["reason"] == "unplanned_contact" for o in tight)),
                               "unplanned_contact_total": int(reasons["unplanned_contact"])},
            "target_error_of_successes": {"pos_m": _quantiles([o.get("target_pos_m") for o in outcomes if o["success"]]),
                                          "rot_deg": _quantiles([o.get("target_rot_deg") for o in outcomes if o["success"]])},
            "sim_seconds_total": round(float(sum(o["sim_seconds"] for o in outcomes)), 1),
            "cpu_seconds_total": round(cpu, 1), "executions_per_cpu_second": (round(n / cpu, 4) if cpu else None)}


def outcome_arrays(inp: dict, chosen: np.ndarray, outcomes: list[dict]) -> dict[str, np.ndarray]:
    """The shipped outcomes as arrays: ``plan_index``, ``plan_candidate`` [P] (sample, candidate),
    ``executed``, ``success`` [P] bool, ``reason`` [P] int8 (index into `run.REASONS`; -1 not executed)."""
    P = inp["plans"]
    n = len(P["plan_index"])
    executed = np.zeros(n, bool)
    success = np.zeros(n, bool)
    reason = np.full(n, -1, np.int8)
    for p, o in zip(chosen, outcomes):
        executed[p], success[p], reason[p] = True, o["success"], REASONS.index(o["reason"])
    return {"plan_index": P["plan_index"].astype(np.int64), "plan_candidate": P["plan_candidate"].astype(np.int8),
            "executed": executed, "success": success, "reason": reason}


def write_json(path: str, obj: dict) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=1) + "\n").encode())


def write_outcomes(path: str, arrays: dict[str, np.ndarray]) -> None:
    import io
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())


def now() -> float:
    return time.time()
