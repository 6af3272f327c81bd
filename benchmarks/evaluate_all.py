"""`evaluate.py --task all`, this checkout against another, in one run: wall, CPU-s, peak RSS.

    python benchmarks/evaluate_all.py --baseline OTHER_CHECKOUT [--repeats R] [--seed S]

Runs ``python evaluate.py --task all --seed S`` R times in each checkout, alternating (the
baseline first), each in a fresh process with its own code first on the path, and checks
that every task's results.json equals the baseline's field for field (manifests and timings
aside). Prints each run, the medians and their ratio; the last line is one JSON object.
Make a baseline with e.g. ``git worktree add --detach ../base COMMIT``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.child import run_child  # noqa: E402

TASKS = ("classification", "reorientation", "localization")
TIMINGS = {"manifest", "eval_seconds", "seconds", "wall_seconds"}


def _results(out: Path) -> dict:
    """Every task's results.json with manifests and timings removed."""
    def strip(x):
        if isinstance(x, dict):
            return {k: strip(v) for k, v in x.items() if k not in TIMINGS}
        return [strip(v) for v in x] if isinstance(x, list) else x

    return {t: strip(json.loads((out / t / "results.json").read_text())) for t in TASKS}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    p.add_argument("--baseline", required=True, help="another checkout of the project")
    p.add_argument("--repeats", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--work", default="runs/evaluate_all_bench", help="the runs' --out folders")
    args = p.parse_args(argv)
    work = Path(args.work).resolve()
    roots = {"baseline": Path(args.baseline).resolve(), "this": ROOT}
    report = {"cpu_count": os.cpu_count(), "load_avg_start": os.getloadavg(),
              "baseline": str(roots["baseline"]), "runs": []}
    reference = None
    for rep in range(args.repeats):
        for name, root in roots.items():
            out = work / f"{name}_{rep}"
            run = run_child([sys.executable, "evaluate.py", "--task", "all", "--seed",
                             str(args.seed), "--out", str(out)], root)
            run.pop("output")
            results = _results(out)
            reference = reference or results
            run.update(name=name, identical={t: results[t] == reference[t] for t in TASKS})
            report["runs"].append(run)
            print(f"{name} #{rep}: {run['wall_s']} s wall, {run['cpu_s']} CPU-s, peak RSS "
                  f"{run['peak_rss_mib']} MiB; results identical to the baseline's: "
                  f"{all(run['identical'].values())}", flush=True)
    med = {n: {f: statistics.median(r[f] for r in report["runs"] if r["name"] == n)
               for f in ("wall_s", "cpu_s", "peak_rss_mib")} for n in roots}
    report.update(median=med, load_avg_end=os.getloadavg(),
                  wall_ratio=round(med["baseline"]["wall_s"] / med["this"]["wall_s"], 2),
                  identical=all(all(r["identical"].values()) for r in report["runs"]))
    print(f"median wall {med['baseline']['wall_s']} -> {med['this']['wall_s']} s "
          f"({report['wall_ratio']}x), CPU-s {med['baseline']['cpu_s']} -> "
          f"{med['this']['cpu_s']}; every results.json identical: {report['identical']}")
    print(json.dumps(report))
    return 0 if report["identical"] else 1


if __name__ == "__main__":
    sys.exit(main())
