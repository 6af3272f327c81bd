"""``python -m tasks.reorientation.execute``: execute stored reorientation plans in MuJoCo.

    python -m tasks.reorientation.execute [--tables DIR] --split test [--sample N] [--seed S]
        [--workers W] [--json PATH] [--render PATH] [--outcomes DIR]
        [--friction MU] [--grip-force N] [--sweep-friction 0.3,0.5,0.7,1.0 --sweep-force 10,20,40,60 --sweep-sample N]

Every stored passing plan of the split (or ``--sample N`` of them drawn with ``--seed``) is
replayed in MuJoCo (`run` has the outcome rules, `scene` the model and every stated constant)
and classified: success (the object ends within 2 cm and 15 degrees of the target, was never
dropped, touched nothing it should not) or one reason. ``--json`` writes the report (plans,
succeeded, agreement, reasons, per object, grasp closure, per-plan outcomes; timings apart
under ``timing``), ``--outcomes DIR`` ships the outcomes beside a manifest for
``--labels physics`` (resumable: an interrupted run picks up from the last finished chunk
of 64 plans in ``DIR/.<split>.progress.jsonl``), ``--render PATH`` draws a frame strip of one success and one failure.
Needs the ``[sim]`` extra (mujoco); the outcomes do not depend on ``--workers``.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import platform
import sys
import time

import numpy as np

from fapl_jax.errors import UserError

PIP = "pip install -e '.[sim]'"


def _floats(text: str, flag: str) -> list[float]:
    try:
        v = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise UserError(f"{flag} {text!r}: expected comma-separated numbers, e.g. 0.3,0.5,1.0") from None
    if not v or any(x <= 0 for x in v):
        raise UserError(f"{flag} {text!r}: expected positive numbers")
    return v


def _versions() -> dict:
    import importlib.metadata as md
    out = {"python": platform.python_version()}
    for p in ("mujoco", "numpy", "trimesh", "manifold3d", "scipy"):
        try:
            out[p] = md.version(p)
        except md.PackageNotFoundError:
            out[p] = None
    return out


def _strip(o: dict) -> dict:
    """A per-plan outcome without its timing (the deterministic part)."""
    return {k: v for k, v in o.items() if k != "cpu_seconds"}


def parse(argv):
    p = argparse.ArgumentParser(prog="python -m tasks.reorientation.execute", description=__doc__.split("\n\n")[0])
    p.add_argument("--tables", default="data/reorientation/tables", help="folder with manifest.json, <split>.npz, <split>.plans.npz")
    p.add_argument("--split", choices=["train", "test"], default="test")
    p.add_argument("--sample", type=int, default=None, help="execute N plans drawn at random (default: all)")
    p.add_argument("--seed", type=int, default=0, help="seed of the --sample draw")
    p.add_argument("--workers", type=int, default=1, help="processes (outcomes do not depend on it)")
    p.add_argument("--objects", default=None, help="the --objects folder the tables were generated with")
    p.add_argument("--allow-other-geometry", action="store_true",
                   help="only warn when the tables were made on another object set / arm model than this checkout's")
    p.add_argument("--friction", type=float, default=None, help="sliding friction of every contact (default 0.8)")
    p.add_argument("--grip-force", type=float, default=None, help="force limit of each finger (N, default 40)")
    p.add_argument("--json", default=None, help="write the report here")
    p.add_argument("--outcomes", default=None, help="folder: write <split>.outcomes.npz + manifest.json (for --labels physics)")
    p.add_argument("--render", default=None, help="PNG frame strip of one success and one failure among the executed plans")
    p.add_argument("--sweep-friction", default=None, help="comma-separated frictions for a sweep grid")
    p.add_argument("--sweep-force", default=None, help="comma-separated grip forces (N) for a sweep grid")
    p.add_argument("--sweep-sample", type=int, default=40, help="plans (drawn with --seed) the sweep runs per grid point")
    return p.parse_args(argv)


def run(a, argv) -> dict:
    try:
        import mujoco  # noqa: F401
    except ImportError:
        raise UserError(f"mujoco is not installed (needed to execute plans): {PIP}") from None
    from . import batch
    from . import scene as sc
    if a.sample is not None and a.sample < 1:
        raise UserError(f"--sample must be >= 1 (got {a.sample})")
    if a.workers < 1:
        raise UserError(f"--workers must be >= 1 (got {a.workers})")
    if a.sweep_sample < 1:
        raise UserError(f"--sweep-sample must be >= 1 (got {a.sweep_sample})")
    kw = {}
    if a.friction is not None:
        kw["friction"] = _floats(str(a.friction), "--friction")[0]
    if a.grip_force is not None:
        kw["grip_force"] = _floats(str(a.grip_force), "--grip-force")[0]
    st = sc.Settings(**kw)
    if (a.sweep_friction is None) != (a.sweep_force is None):
        raise UserError("--sweep-friction and --sweep-force go together")
    grid = None
    if a.sweep_friction is not None:
        grid = (_floats(a.sweep_friction, "--sweep-friction"), _floats(a.sweep_force, "--sweep-force"))
    inp = batch.load_inputs(a.tables, a.split, a.objects, a.allow_other_geometry)
    for w in inp["geometry_warnings"]:
        print(f"warning: --tables {a.tables}: made on other geometry ({w}); executing anyway "
              f"(--allow-other-geometry)", file=sys.stderr)
    names = [o.name for o in inp["objects"]]
    chosen = batch.choose(len(inp["plans"]["plan_index"]), a.sample, a.seed)
    t0, c0 = time.time(), time.process_time()
    if a.outcomes:  # the long case (a whole split): resumable chunk by chunk
        header = {"split": a.split, "tables_sha256": inp["sha256"], "settings": st.to_dict(),
                  "plans": hashlib.sha256(chosen.astype(np.int64).tobytes()).hexdigest()}
        outcomes = batch.execute_resumable(inp, chosen, st, a.workers, _progress_path(a), header)
    else:
        outcomes = batch.execute_plans(inp, chosen, st, a.workers)
    wall = time.time() - t0
    rep = {"command": "python -m tasks.reorientation.execute " + " ".join(argv), "tables": a.tables, "split": a.split,
           "sample": a.sample, "seed": a.seed, "plans_total": int(len(inp["plans"]["plan_index"])),
           "sha256": inp["sha256"], "object_set_hash": inp["object_set_hash"],
           "arm_model_sha256": inp["arm_model_sha256"], "geometry_warnings": inp["geometry_warnings"],
           "settings": st.to_dict(),
           "tolerance": {"pos_m": 0.02, "rot_deg": 15.0, "slip_m": 0.01, "slip_deg": 10.0, "contact_force_n": 1.0}}
    rep.update(batch.summarize(outcomes, names))
    timing = {"wall_seconds": round(wall, 1), "workers": a.workers,
              "cpu_seconds_executions": rep.pop("cpu_seconds_total"),
              "executions_per_cpu_second": rep.pop("executions_per_cpu_second"),
              "main_process_cpu_seconds": round(time.process_time() - c0, 1)}
    if grid is not None:
        sweep_plans = batch.choose(len(inp["plans"]["plan_index"]), a.sweep_sample, a.seed)
        rows = []
        for mu in grid[0]:
            for f in grid[1]:
                o = batch.execute_plans(inp, sweep_plans, sc.Settings(**dict(kw, friction=mu, grip_force=f)), a.workers)
                s = batch.summarize(o, names)
                rows.append({"friction": mu, "grip_force_n": f, "plans": s["plans"], "succeeded": s["succeeded"],
                             "agreement": s["agreement"], "reasons": s["reasons"]})
        rep["sweep"] = {"plans": [int(p) for p in sweep_plans], "grid": rows}
        timing["wall_seconds_with_sweep"] = round(time.time() - t0, 1)
    rep["outcomes"] = [_strip(o) for o in outcomes]
    rep["timing"] = timing
    rep["versions"] = _versions()
    if a.outcomes:
        _ship(a, inp, chosen, outcomes, rep)
    if a.render:
        from .render import render_pair
        rep["render"] = render_pair(inp, chosen, outcomes, st, a.render)
    return rep


def _progress_path(a) -> str:
    return os.path.join(a.outcomes, f".{a.split}.progress.jsonl")


def _ship(a, inp, chosen, outcomes, rep) -> None:
    """Write ``<split>.outcomes.npz`` and merge its entry into ``manifest.json`` (both atomic)."""
    import json
    from . import batch
    path = os.path.join(a.outcomes, f"{a.split}.outcomes.npz")
    batch.write_outcomes(path, batch.outcome_arrays(inp, chosen, outcomes))
    mpath = os.path.join(a.outcomes, "manifest.json")
    man = {"schema": batch.OUTCOMES_SCHEMA, "splits": {}}
    if os.path.isfile(mpath):
        try:
            with open(mpath) as f:
                old = json.load(f)
            if old.get("schema") == batch.OUTCOMES_SCHEMA:
                man = old
        except (OSError, json.JSONDecodeError):
            pass
    man["reasons"] = list(__import__("tasks.reorientation.physics.run", fromlist=["REASONS"]).REASONS)
    man["splits"][a.split] = {
        "file": os.path.basename(path), "sha256": batch.sha256(path), "command": rep["command"],
        "seed": a.seed, "sample": a.sample, "plans_total": rep["plans_total"], "plans_executed": rep["plans"],
        "succeeded": rep["succeeded"], "agreement": rep["agreement"], "reasons": rep["reasons"],
        "tables_sha256": inp["sha256"], "object_set_hash": inp["object_set_hash"],
        "arm_model_sha256": inp["arm_model_sha256"], "geometry_warnings": inp["geometry_warnings"], "settings": rep["settings"],
        "tolerance": rep["tolerance"], "versions": rep["versions"], "wall_seconds": rep["timing"]["wall_seconds"],
        "workers": a.workers, "cpu_seconds_executions": rep["timing"]["cpu_seconds_executions"],
        "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    batch.write_json(mpath, man)
    if os.path.exists(_progress_path(a)):
        os.unlink(_progress_path(a))


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    a = parse(argv)
    try:
        rep = run(a, argv)
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    from . import batch
    if a.json:
        batch.write_json(a.json, rep)
    short = {k: rep[k] for k in ("plans", "succeeded", "agreement", "reasons")}
    short["executions_per_cpu_second"] = rep["timing"]["executions_per_cpu_second"]
    if "sweep" in rep:
        short["sweep"] = [(r["friction"], r["grip_force_n"], r["succeeded"], r["plans"]) for r in rep["sweep"]["grid"]]
    import json
    print(json.dumps(short))
    return 0


if __name__ == "__main__":
    sys.exit(main())
