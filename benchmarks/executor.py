"""Old vs new MuJoCo executor settings on the same stored plans, in one run.

    python benchmarks/executor.py --sample 400 --seed 0 --workers 2 --json runs/bench/executor.json

Every plan of ``--sample N`` drawn with ``--seed`` from the ``--split`` (the same draw as
``python -m tasks.reorientation.execute``) is executed twice in the same worker process, once
under ``--old`` and once under ``--new`` (named presets of `physics.scene.PRESETS`: ``legacy``
are the settings of the v3.0 outcomes, ``default`` today's), alternating plan by plan so that
both see the same machine load. CPU time is `time.process_time`: of each execution (what the
executor's report calls ``cpu_seconds``) and, apart, of building each object's MuJoCo model
under each settings (the convex decomposition is shared and reported on its own). Prints
executions per CPU second of each, their ratio, and the confusion table of outcome classes
(rows old, columns new) with the plans that disagree; the last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections import Counter

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from tasks.reorientation.physics import batch  # noqa: E402
from tasks.reorientation.physics import scene as sc  # noqa: E402
from tasks.reorientation.physics.run import REASONS  # noqa: E402
from tasks.reorientation.selfassess.tables import SHIPPED  # noqa: E402


def _job(cache: dict, args) -> dict:
    """Both executions of one plan in this worker: ``{"old": outcome, "new": outcome, "build": {...}}``;
    ``cache`` (the worker's state, `batch.worker_state`) keeps each object's models for its next plans."""
    from tasks.reorientation.physics.run import execute
    obj, plan, ident, olds, news = args
    build = {}
    t = time.process_time()
    batch._pieces(obj, cache)
    build["pieces"] = time.process_time() - t
    res = dict(ident, object=obj.name)
    for key, st in (("old", olds), ("new", news)):
        t = time.process_time()
        sim = batch._sim(obj, st, cache)
        build[key] = time.process_time() - t
        res[key] = execute(sim, plan)
    res["build"] = build
    return res


def confusion(old: list[str], new: list[str]) -> dict:
    """``{old reason: {new reason: count}}`` over `REASONS` (zeros left out)."""
    c = Counter(zip(old, new))
    return {a: {b: c[(a, b)] for b in REASONS if c[(a, b)]} for a in REASONS if any(c[(a, b)] for b in REASONS)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--tables", default=SHIPPED)
    p.add_argument("--split", default="test")
    p.add_argument("--sample", type=int, default=40)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--old", default="legacy", choices=sorted(sc.PRESETS))
    p.add_argument("--new", default="default", choices=sorted(sc.PRESETS))
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)
    olds, news = sc.PRESETS[a.old], sc.PRESETS[a.new]
    inp = batch.load_inputs(a.tables, a.split)
    chosen = batch.choose(len(inp["plans"]["plan_index"]), a.sample, a.seed)
    jobs = []
    for q in chosen:
        oid, plan, ident = batch.plan_input(inp, int(q))
        jobs.append((inp["objects"][oid], plan, ident, olds, news))
    jobs.sort(key=lambda j: (j[2]["object_id"], j[2]["plan"]))       # few model builds per worker
    from tasks.commands import workers as wk
    t0 = time.time()
    with wk.start(a.workers, batch.worker_state, (), _job) as run:
        res = [r for _, r in run.map_unordered(jobs)]
    wall = time.time() - t0
    res.sort(key=lambda r: r["plan"])
    n = len(res)
    cpu = {k: float(sum(r[k]["cpu_seconds"] for r in res)) for k in ("old", "new")}
    build = {k: float(sum(r["build"][k] for r in res)) for k in ("pieces", "old", "new")}
    rate = {k: n / cpu[k] for k in ("old", "new")}
    rate_built = {k: n / (cpu[k] + build[k]) for k in ("old", "new")}
    old_r, new_r = [r["old"]["reason"] for r in res], [r["new"]["reason"] for r in res]
    agree = sum(x == y for x, y in zip(old_r, new_r))
    diff = [{"plan": r["plan"], "object": r["object"], "old": r["old"]["reason"], "new": r["new"]["reason"]}
            for r in res if r["old"]["reason"] != r["new"]["reason"]]
    per_obj = {}
    for r in res:
        e = per_obj.setdefault(r["object"], {"plans": 0, "old_cpu_s": 0.0, "new_cpu_s": 0.0})
        e["plans"] += 1
        e["old_cpu_s"] += r["old"]["cpu_seconds"]
        e["new_cpu_s"] += r["new"]["cpu_seconds"]
    for e in per_obj.values():
        e["ratio"] = round(e["old_cpu_s"] / e["new_cpu_s"], 2)
        e["old_cpu_s"], e["new_cpu_s"] = round(e["old_cpu_s"], 1), round(e["new_cpu_s"], 1)
    print(f"{n} plans ({a.split}, --sample {a.sample} --seed {a.seed}), {a.workers} worker(s), {wall:.0f} s wall")
    print(f"old ({a.old}): {rate['old']:.3f} executions per CPU second ({cpu['old']:.1f} CPU s; "
          f"{rate_built['old']:.3f} with its model builds)")
    print(f"new ({a.new}): {rate['new']:.3f} executions per CPU second ({cpu['new']:.1f} CPU s; "
          f"{rate_built['new']:.3f} with its model builds)")
    print(f"ratio new / old: {rate['new'] / rate['old']:.2f}x ({rate_built['new'] / rate_built['old']:.2f}x with model builds; "
          f"convex decomposition, shared: {build['pieces']:.1f} CPU s)")
    print(f"same outcome class: {agree} / {n}")
    print("confusion (rows old, columns new):")
    print(" " * 20 + " ".join(f"{b[:12]:>12}" for b in REASONS))
    for x in REASONS:
        row = [sum(1 for o, q in zip(old_r, new_r) if o == x and q == y) for y in REASONS]
        if any(row):
            print(f"  {x[:18]:<18}" + "".join(f"{v:>13}" for v in row))
    for d in diff:
        print(f"  differs: plan {d['plan']} ({d['object']}): {d['old']} -> {d['new']}")
    rep = {"command": "python benchmarks/executor.py " + " ".join(sys.argv[1:] if argv is None else argv),
           "split": a.split, "sample": a.sample, "seed": a.seed, "workers": a.workers, "plans": n,
           "wall_seconds": round(wall, 1), "settings": {"old": olds.to_dict(), "new": news.to_dict()},
           "cpu_seconds": {k: round(v, 1) for k, v in cpu.items()},
           "model_build_cpu_seconds": {k: round(v, 1) for k, v in build.items()},
           "executions_per_cpu_second": {k: round(v, 4) for k, v in rate.items()},
           "ratio": round(rate["new"] / rate["old"], 3),
           "ratio_with_model_builds": round(rate_built["new"] / rate_built["old"], 3),
           "same_class": agree, "confusion": confusion(old_r, new_r), "differs": diff, "per_object": per_obj,
           "sim_seconds": {k: round(float(sum(r[k]["sim_seconds"] for r in res)), 1) for k in ("old", "new")},
           "outcomes": [{"plan": r["plan"], "object": r["object"], "old": r["old"]["reason"], "new": r["new"]["reason"],
                         "old_cpu_s": round(r["old"]["cpu_seconds"], 3), "new_cpu_s": round(r["new"]["cpu_seconds"], 3)}
                        for r in res]}
    if a.json:
        batch.write_json(a.json, rep)
    print(json.dumps({k: rep[k] for k in ("plans", "executions_per_cpu_second", "ratio", "same_class")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
