"""Generate the reorientation self-assessment tables: sharded, resumable, deterministic, parallel.

    python -m tasks.reorientation.generate --split train --num-samples 3048 --workers 2 --seed 0

Shards of `--shard-size` consecutive samples are written atomically to ``--out`` (default
``runs/reorientation/<split>-seed<S>``); a restart skips the shards already there, so killing
and restarting continues the run. Sample ``i`` depends only on (seed, split, i), so the tables
do not depend on the worker count or on restarts. When every shard exists they are merged into
``<final-dir>/<split>.npz`` and ``<final-dir>/manifest.json`` is updated; ``--merge-partial``
merges whatever shards exist (the manifest then says how many samples were generated out of how
many requested, and how to resume).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import sys
import time


from fapl_jax.errors import UserError

from . import feasibility as fz
from . import grasp_physics as gp
from . import shards as _shards
from . import robot as rb
from . import workcell as wc
from .grasps import MAX_APPROACH_UP, NUM_GRASPS, grasp_settings_hash
from .stable_poses import MIN_SUPPORT_MARGIN
from .objects import get_objects, object_set_hash
from .seeds import DEFAULT_SIZES, SPLIT_ID
from .planning import RESOLUTION, PlannerConfig
from .stats import table_stats
from .tables import (TableError, concat, concat_plans, load_plans, load_table, plans_path, samples_to_plans,
                     samples_to_table, save_json, save_plans, save_table)

GENERATOR_VERSION = "4.1"


def parse_args(argv=None) -> argparse.Namespace:
    from tasks.commands.checks import OneLineParser, show_defaults

    p = OneLineParser(prog="python -m tasks.reorientation.generate", description=__doc__.split("\n\n")[0])
    p.add_argument("--split", choices=sorted(SPLIT_ID), required=True)
    p.add_argument("--num-samples", type=int, default=None, help="default: 3048 train, 207 test (paper sizes)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--out", default=None, help="shard folder (default runs/reorientation/<split>-seed<S>)")
    p.add_argument("--final-dir", default=os.path.join("runs", "reorientation", "tables"),
                   help="where the merged split goes (the shipped tables in data/ need --force)")
    p.add_argument("--force", action="store_true",
                   help="allow writing into data/ and replacing a split the final dir already holds")
    p.add_argument("--shard-size", type=int, default=8)
    p.add_argument("--planner", choices=["rrtconnect", "rrt"], default="rrtconnect")
    p.add_argument("--planner-seed", type=int, default=0)
    p.add_argument("--max-edge-checks", type=int, default=PlannerConfig.max_edge_checks)
    p.add_argument("--candidates", choices=fz.CANDIDATE_COMBOS, default="spread",
                   help="how each spot's 5 (stable pose, yaw) combinations are drawn: spread (yaws "
                        "around the circle) or near (the same draws, two pairs of combos per spot "
                        f"{fz.NEAR_YAW_DEG:g} degrees of yaw apart: issue 32's near-duplicate variant)")
    p.add_argument("--objects", default=None, help="folder of .obj/.stl meshes instead of the 21 built-in models")
    p.add_argument("--cache", default=None, help="grasp-set cache folder (default <out>/cache); content-addressed")
    p.add_argument("--no-merge", action="store_true", help="only write shards")
    p.add_argument("--merge-partial", action="store_true", help="merge the shards that exist, even if some are missing")
    p.add_argument("--max-shards", type=int, default=None, help="stop after this many new shards (for tests)")
    p.add_argument("--backend", choices=["local", "ray"], default="local",
                   help="local process pool, or one Ray task per shard (needs the [ray] extra; see ray_backend)")
    p.add_argument("--ray-address", default=None,
                   help="Ray cluster to join (e.g. HEAD_IP:6379); default: start a local one with --workers CPUs")
    p.add_argument("--ray-max-retries", type=int, default=3, help="retries of a shard whose Ray task dies or raises")

    p.add_argument("--debug", action="store_true", help="print the full traceback when the generator's code fails")
    show_defaults(p)
    a = p.parse_args(argv)
    a.argv = list(sys.argv[1:] if argv is None else argv)
    if a.num_samples is None:
        a.num_samples = DEFAULT_SIZES[a.split]
    if a.out is None:
        near = "" if a.candidates == "spread" else f"-{a.candidates}"
        a.out = os.path.join("runs", "reorientation", f"{a.split}-seed{a.seed}{near}")
    return a


def check_args(a: argparse.Namespace) -> None:
    """Every flag and path before any planning (one-line UserError, exit 2)."""
    from tasks.commands import checks as cc

    for name in ("num_samples", "workers", "shard_size", "max_edge_checks"):
        cc.at_least(f"--{name.replace('_', '-')}", getattr(a, name), 1)
    cc.seed("--seed", a.seed)
    cc.seed("--planner-seed", a.planner_seed)
    if a.backend == "local" or a.ray_address is None:     # processes (or a local cluster's CPUs) here
        cc.workers("--workers", a.workers, -(-a.num_samples // a.shard_size), "shards")
    cc.at_least("--max-shards", a.max_shards, 1)
    cc.at_least("--ray-max-retries", a.ray_max_retries, 0)
    if a.backend != "ray" and a.ray_address is not None:
        raise UserError("--ray-address needs --backend ray")
    if a.backend == "ray":
        from .ray_backend import check_flags
        check_flags(a)          # Ray importable, --ray-address answering
    import importlib.util
    try:                                       # OMPL is imported lazily, in the workers
        ompl_found = importlib.util.find_spec("ompl") is not None
    except ModuleNotFoundError:                # an import hook that refuses it (the light-install test's)
        ompl_found = False
    if not ompl_found:
        from tasks.reorientation.entry import missing_extra
        raise UserError(missing_extra("generate", "ompl", "tables"))
    cc.input_dir("--objects", a.objects, (), "pass a folder of .obj/.stl meshes")
    from .mesh_input import check_object_dir
    check_object_dir("--objects", a.objects)
    for flag, value in (("--out", a.out), ("--cache", a.cache), ("--final-dir", a.final_dir)):
        if value is not None:
            cc.output_dir(flag, value, a.force)
    held = _final_combos(a.final_dir)
    if not a.no_merge and held is not None and held != a.candidates:
        raise UserError(f"--final-dir {a.final_dir}: holds splits drawn with --candidates {held}, "
                        f"this run draws {a.candidates}: choose another --final-dir")
    if not a.no_merge and not a.force:
        done = _merged_splits(a.final_dir)
        if a.split in done:
            raise UserError(f"--final-dir {a.final_dir}: already holds the {a.split} split "
                            f"({done[a.split]} samples); pass --force to replace it (built "
                            "beside it and swapped in at the end) or choose another --final-dir")


def _final_manifest(final_dir: str) -> dict | None:
    """A final folder's manifest.json (None: none, or not readable as one)."""
    try:
        with open(os.path.join(final_dir, "manifest.json")) as f:
            m = json.load(f)
        return m if isinstance(m, dict) else None
    except (OSError, ValueError):
        return None


def _final_combos(final_dir: str) -> str | None:
    """The --candidates of the splits a final folder holds (None: no manifest)."""
    m = _final_manifest(final_dir)
    if m is None:
        return None
    par = m.get("parameters")
    return par.get("candidate_combos", "spread") if isinstance(par, dict) else "spread"


def _merged_splits(final_dir: str) -> dict[str, int]:
    """{split: num_samples} of the splits a final folder's manifest lists."""
    splits = (_final_manifest(final_dir) or {}).get("splits")
    if not isinstance(splits, dict):
        return {}
    return {k: v.get("num_samples") for k, v in splits.items() if isinstance(v, dict)}


def _objects(a: argparse.Namespace) -> list:
    """The object models of --objects (the built-in set without it); a bad folder is one line."""
    try:
        return get_objects(a.objects)
    except (FileNotFoundError, ValueError) as e:
        raise UserError(str(e)) from None


def run_config(a: argparse.Namespace, objects) -> dict:
    """Everything that decides the content of the shards (checked on resume)."""
    return {
        "generator_version": GENERATOR_VERSION, "split": a.split, "seed": a.seed, "num_samples": a.num_samples,
        "shard_size": a.shard_size, "planner": a.planner, "planner_seed": a.planner_seed,
        "max_edge_checks": a.max_edge_checks, "object_set_hash": object_set_hash(objects),
        "grasp_settings_hash": grasp_settings_hash(),
        # only where not the default, so shard folders started before the flag still resume
        **({} if a.candidates == "spread" else {"candidate_combos": a.candidates}),
    }


# ------------------------------------------------------------------ workers (`shards`: the worker value, shard I/O)
shard_path = _shards.shard_path


class _BarTicks:
    """The in-process worker's ``tick``: moves the progress bar (pool workers put on a queue)."""

    def __init__(self, bar):
        self.bar = bar

    def put(self, _sample: int) -> None:
        self.bar.update(1)


def _setup(init: tuple, ticks) -> _shards.ShardWorker:
    """A worker process's state: its `shards.ShardWorker` (``ticks.put(i)`` per sample)."""
    return _shards.shard_worker(*init, tick=ticks.put)


def _run_shard(worker: _shards.ShardWorker, job: tuple[int, int, int, str]) -> tuple[int, int, float]:
    k, start, stop, out = job
    samples = _shards.shard_samples(worker, start, stop)
    _shards.write_shard(shard_path(out, k), samples_to_table(samples), samples_to_plans(samples, fz.NUM_SEGMENTS))
    return k, stop - start, float(sum(s.seconds for s in samples))


def existing_shards(out: str, num_shards: int) -> set[int]:
    """Shard ids with a file present (validity is checked at merge time)."""
    return {k for k in range(num_shards) if os.path.isfile(shard_path(out, k))}


def _load_or_start_run(a, objects) -> dict:
    os.makedirs(a.out, exist_ok=True)
    path = os.path.join(a.out, "run.json")
    cfg = run_config(a, objects)
    if os.path.isfile(path):
        try:
            with open(path) as f:
                run = json.load(f)
        except json.JSONDecodeError:
            raise UserError(f"{path} is not valid JSON; delete it (shards are kept) and rerun") from None
        for key, val in cfg.items():
            if run.get("config", {}).get(key) != val:
                raise UserError(f"--out {a.out} was started with {key}={run.get('config', {}).get(key)!r}, "
                                f"now {val!r}; use the same flags or a new --out")
        return run
    run = {"config": cfg, "wall_seconds": 0.0, "sessions": []}
    save_json(path, run)
    return run


def generate(a: argparse.Namespace) -> dict:
    """Run (or resume) the shard jobs; returns the run record."""
    objects = _objects(a)
    run = _load_or_start_run(a, objects)
    num_shards = -(-a.num_samples // a.shard_size)
    done = existing_shards(a.out, num_shards)
    todo = [k for k in range(num_shards) if k not in done]
    if a.max_shards is not None:
        todo = todo[: a.max_shards]
    jobs = [(k, k * a.shard_size, min((k + 1) * a.shard_size, a.num_samples), a.out) for k in todo]
    cache = a.cache or os.path.join(a.out, "cache")
    cfg_kwargs = {"name": a.planner, "max_edge_checks": a.max_edge_checks}
    init = (a.objects, cache, cfg_kwargs, a.seed, SPLIT_ID[a.split], a.planner_seed, a.candidates)
    t0 = time.time()
    from tqdm import tqdm
    bar = tqdm(total=a.num_samples, initial=sum(min((k + 1) * a.shard_size, a.num_samples) - k * a.shard_size
                                                for k in done), desc=f"{a.split} samples", unit="sample", smoothing=0.1,
               file=sys.stderr)
    session = {"started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "workers": a.workers,
               "shards": 0, "cpu_seconds": 0.0}
    run["sessions"].append(session)

    def record(res):
        session["shards"] += 1
        session["cpu_seconds"] += res[2]
        session["wall_seconds"] = time.time() - t0
        run["wall_seconds_total"] = run["wall_seconds"] + session["wall_seconds"]
        save_json(os.path.join(a.out, "run.json"), run)

    with bar:   # closed before any message of a stop or a failure
        if jobs and a.backend == "ray":
            from .ray_backend import run_shards
            session["backend"] = "ray"
            session["failed_shards"] = run_shards(a, jobs, init, bar, record, session)
        elif jobs:
            _run_local(a, jobs, init, bar, record)
    run["wall_seconds"] = run["wall_seconds"] + (time.time() - t0)
    run.pop("wall_seconds_total", None)
    save_json(os.path.join(a.out, "run.json"), run)
    return run


def _run_local(a: argparse.Namespace, jobs: list, init: tuple, bar, record) -> None:
    """The shard jobs over ``--workers`` processes (`tasks.commands.workers`; this process for
    one), recording each finished shard; every worker is stopped and reaped on the way out."""
    from tasks.commands import workers as wk

    n = min(a.workers, len(jobs))
    if n <= 1:
        with wk.start(1, _setup, (init, _BarTicks(bar)), _run_shard) as run:
            for _, res in run.map_unordered(jobs):
                record(res)
        return
    import threading

    ticks = mp.get_context("spawn").Queue()
    mover = threading.Thread(target=lambda: [bar.update(1) for _ in iter(ticks.get, None)], daemon=True)
    mover.start()
    try:
        with wk.start(n, _setup, (init, ticks), _run_shard) as run:
            for _, res in run.map_unordered(jobs):
                record(res)
    finally:
        ticks.put(None)
        mover.join(timeout=5)


def merge(a: argparse.Namespace, run: dict, partial: bool) -> str | None:
    """Merge the shards into ``<final-dir>/<split>.npz`` and update the manifest; returns its path."""
    objects = _objects(a)
    num_shards = -(-a.num_samples // a.shard_size)
    have = sorted(existing_shards(a.out, num_shards))
    if len(have) < num_shards and not partial:
        print(f"{len(have)}/{num_shards} shards in {a.out}; not merging (rerun to resume, or pass --merge-partial)")
        return None
    if not have:
        raise UserError(f"no shards in {a.out}; run the generator first")
    tables, plans = [], []
    for k in have:
        try:
            tables.append(load_table(shard_path(a.out, k)))
            plans.append(load_plans(plans_path(shard_path(a.out, k)), tables[-1]))
        except TableError as e:
            raise UserError(f"{e} (delete that shard and rerun to regenerate it)") from None
    t = concat(tables)
    path = os.path.join(a.final_dir, f"{a.split}.npz")
    save_table(path, t)
    save_plans(plans_path(path), concat_plans(plans))

    from fapl_jax.files import file_sha256 as sha

    digest = sha(path)
    mpath = os.path.join(a.final_dir, "manifest.json")
    manifest = {}
    if os.path.isfile(mpath):
        try:
            with open(mpath) as f:
                manifest = json.load(f)
        except json.JSONDecodeError:
            manifest = {}
    complete = len(t["index"]) == a.num_samples
    from tasks.commands.tool import checkout_relative, command_line

    cmd = command_line(PROG, a.argv, PATH_FLAGS)
    shard_dir = checkout_relative(a.out)
    entry = {
        "file": f"{a.split}.npz", "sha256": digest, "num_samples": int(len(t["index"])),
        "plans_file": os.path.basename(plans_path(path)), "plans_sha256": sha(plans_path(path)),
        "num_samples_requested": a.num_samples, "complete": bool(complete),
        "seed": a.seed, "split_id": SPLIT_ID[a.split], "planner": a.planner, "planner_seed": a.planner_seed,
        "max_edge_checks": a.max_edge_checks, "shard_size": a.shard_size,
        "command": cmd, "shard_dir": shard_dir,
        "wall_seconds": round(run["wall_seconds"], 1),
        "sessions": run["sessions"],
        "stats": table_stats(t),
    }
    if not complete:
        entry["resume"] = (f"python -m tasks.reorientation.generate --split {a.split} --num-samples {a.num_samples} "
                           f"--seed {a.seed} --workers 2 --out {shard_dir}  (needs the shard folder; without it, "
                           f"regenerating from scratch gives the same samples)")
    manifest.update({
        "schema_version": 1, "generator_version": GENERATOR_VERSION,
        "object_names": [o.name for o in objects], "object_set_hash": object_set_hash(objects),
        "objects_source": ("built-in (tasks/reorientation/selfassess/objects.py)" if a.objects is None
                           else checkout_relative(a.objects)),
        "reason_codes": {str(k): v for k, v in fz.REASONS.items()},
        "candidate_layout": "j = spot * 5 + combo; spots along an arc (workcell.SPOTS), combos sorted by (stable pose, yaw)",
        "parameters": {
            "num_candidates": fz.NUM_CANDIDATES, "grasps_per_object": NUM_GRASPS, "lift_m": fz.LIFT,
            "candidate_combos": a.candidates,
            **({"near_yaw_deg": fz.NEAR_YAW_DEG} if a.candidates == "near" else {}),
            "edge_resolution_rad": RESOLUTION, "max_g1": fz.MAX_G1, "max_g2": fz.MAX_G2,
            "spots": wc.SPOTS.tolist(), "obstacles": {k: v.tolist() for k, v in wc.OBSTACLES.items()},
            "collision_model": ("capsules enclosing the official UR5 collision meshes (data/reorientation/"
                                "arm_capsules.json, python -m tasks.reorientation.fit_arm), exact gripper boxes, "
                                "object mesh (FCL); see selfassess/robot.py"),
            "arm_model_sha256": rb.ARM_MODEL_SHA256,
            "link_radii_m": dict(zip(rb.LINK_NAMES, rb.LINK_RADII.tolist())),
            "plan_margins_m": {k: getattr(wc.PLAN, k) for k in wc.PLAN.__dataclass_fields__},
            "cert_margins_m": {k: getattr(wc.CERT, k) for k in wc.CERT.__dataclass_fields__},
            "cert_resolution_rad": fz.CERT_RESOLUTION, "lift_table_tolerance_m": wc.LIFT_TABLE_TOL,
            "min_support_margin_m": MIN_SUPPORT_MARGIN, "max_approach_up": MAX_APPROACH_UP,
            "closed_grasp": {k: getattr(gp, k) for k in ("FRICTION", "GRIP_FORCE", "TORSIONAL", "DENSITY",
                                                         "PAD_FRICTION_DEG", "TOUCH_TOL", "MAX_WIDTH_GAP",
                                                         "MAX_SHIFT", "HOLD_SAFETY")},
            "seeds": "selfassess/seeds.py: rows from (seed, split_id, index); planner queries by their motion key",
            "objects": "sample i uses object i mod 21 (uniform)",
            "plans": "<split>.plans.npz: float32 waypoints of the SEGMENTS of every passing candidate",
            "cost": "total joint-space length (rad) of all motions; inf if the candidate fails",
        },
        "versions": _versions(),
    })
    manifest.setdefault("splits", {})[a.split] = entry
    save_json(mpath, manifest)
    return path


def _versions() -> dict:
    import importlib.metadata as md
    out = {"python": platform.python_version()}
    for pkg in ("numpy", "trimesh", "manifold3d", "python-fcl", "ompl", "scipy", "numba"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = None
    return out


PROG = "python -m tasks.reorientation.generate"
PATH_FLAGS = ("--out", "--final-dir", "--objects", "--cache")


def _body(a: argparse.Namespace) -> int:
    """Check, generate the shards under the --out lock, merge; the exit status."""
    from tasks.commands import run_lock
    from tasks.commands.staging import staged_folder

    check_args(a)
    with run_lock.hold(a.out, "--out", a.out) as lock:      # one writer per shard folder
        try:
            run = generate(a)
        finally:
            run_lock.release_file(lock)
    failed = run["sessions"][-1].get("failed_shards", [])
    if failed:
        from .ray_backend import format_failure
        print("\n".join(format_failure(f) for f in failed), file=sys.stderr)
    num_shards = -(-a.num_samples // a.shard_size)
    have = len(existing_shards(a.out, num_shards))
    if not a.no_merge and have < num_shards and not a.merge_partial:
        print(f"{have}/{num_shards} shards in {a.out}; not merging (rerun to resume, or pass --merge-partial)")
    elif not a.no_merge:
        final = a.final_dir
        with staged_folder(final, "--final-dir") as work:  # the old tables stay whole until the swap
            a.final_dir = str(work)
            try:
                path = merge(a, run, a.merge_partial)
            finally:
                a.final_dir = final
        if path:
            print(f"wrote {os.path.join(final, os.path.basename(path))} and {os.path.join(final, 'manifest.json')}")
    return 1 if failed else 0


def _kept(a: argparse.Namespace) -> str:
    """What a stopped run left, and how to go on."""
    num_shards = -(-a.num_samples // a.shard_size)
    have = len(existing_shards(a.out, num_shards)) if os.path.isdir(a.out) else 0
    if not have:
        return f"no shard was finished; {a.final_dir} is as it was"
    return (f"{have}/{num_shards} finished shards are kept in {a.out} and {a.final_dir} is as it was: "
            "the same command continues from them")


def main(argv=None) -> int:
    from tasks.commands.tool import run_tool

    a = parse_args(argv)
    return run_tool(PROG, lambda: _body(a), kept=lambda: _kept(a),
                    disk_hint=lambda: f"free disk space where --out {a.out} and --final-dir {a.final_dir} live, "
                                      "or pass folders on another disk",
                    debug=a.debug)


if __name__ == "__main__":
    sys.exit(main())
