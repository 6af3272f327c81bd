"""The ImageNet-scale classification path, measured: train + evaluate on synthetic 1000-class logits.

    python benchmarks/imagenet.py [--work DIR] [--seed S] [--skip-train] [--num-updates U]
                                  [--untrained] [--baseline OTHER_CHECKOUT]

Writes synthetic logits files (tasks/classification/synthetic.py: 4000 train, 2000 test,
50,000 "val" x 1000 classes, top-1 ~70%, top-5 ~89%), runs the README's commands in child
processes (`train.py --task classification --train-logits ...` with the defaults, then
`evaluate.py --test-logits` on the 2000 test and the 50,000 val file) and reports each step's
wall time, CPU seconds and peak RSS (the child's rusage), the tsr table of the 50,000 file, and whether
SP == top-5 exactly. Last line: JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.child import run_child  # noqa: E402
from tasks.classification import synthetic  # noqa: E402

FILES = {"train": (4000, 0), "test": (2000, 1), "val50k": (50000, 2)}


def write_untrained(ckpt: Path, train_file: Path, num_seeds: int = 3) -> None:
    """A classification run folder whose FMP-2 params [S, ...] are the SP start (no DQN)."""
    import dataclasses

    import jax

    from fapl_jax import artifacts
    from tasks.classification import task

    logits, labels = synthetic.synthetic_logits(1, 1000, 0)
    qf = task.fmp2(1000)
    obs0 = jax.tree_util.tree_map(lambda x: x[0], task.make_samples(logits, labels)["obs"])
    keys = jax.random.split(jax.random.PRNGKey(0), num_seeds)
    params = jax.vmap(task.fmp2_init_near_sp(qf, obs0))(keys)
    manifest = artifacts.make_manifest(
        "classification", 0, dataclasses.asdict(task.LARGE_DQN), time.time(), role="fmp2",
        num_seeds=num_seeds, num_actions=1000, untrained=True,
        source={"kind": "logits", "train_logits": str(train_file)})
    files = {"fmp2.msgpack": artifacts.save_checkpoint(ckpt / "fmp2.msgpack", params, manifest)}
    artifacts.atomic_write_json(ckpt / "manifest.json", manifest | {"files": files})


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    p.add_argument("--work", default="runs/imagenet_bench", help="folder for files and runs")
    p.add_argument("--seed", type=int, default=0, help="train.py/evaluate.py --seed")
    p.add_argument("--skip-train", action="store_true", help="reuse WORK/ckpt")
    p.add_argument("--untrained", action="store_true",
                   help="time evaluation only: WORK/ckpt holds FMP-2 at its SP start (same "
                        "shapes and compute as a trained one; no DQN run)")
    p.add_argument("--baseline", help="another checkout of the project (e.g. `git worktree add "
                   "DIR COMMIT`): its evaluate.py runs the same 50,000 file with the same "
                   "checkpoints first, for a before/after in one run")
    p.add_argument("--num-updates", type=int, help="train.py --num-updates (default: the "
                   "task's default for 1000 labels); a shorter run still times the evaluation")
    args = p.parse_args(argv)
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    report = {"cpu_count": os.cpu_count(), "load_avg_start": os.getloadavg(),
              "num_updates": 0 if args.untrained else args.num_updates or "default"}
    for name, (n, seed) in FILES.items():
        t0 = time.time()
        logits, labels = synthetic.synthetic_logits(n, 1000, seed)
        synthetic.write_npz(str(work / f"{name}.npz"), logits, labels)
        report[f"{name}_file"] = {"samples": n, "seconds": round(time.time() - t0, 1),
                                  "top1": synthetic.topk_accuracy(logits, labels, 1),
                                  "top5": synthetic.topk_accuracy(logits, labels, 5)}
        del logits, labels
    py, ckpt = sys.executable, work / "ckpt"
    if args.untrained:
        write_untrained(ckpt, work / "train.npz")
    elif not args.skip_train:
        report["train"] = run_child([py, "train.py", "--task", "classification", "--seed",
                                     str(args.seed), "--train-logits", str(work / "train.npz"),
                                     "--test-logits", str(work / "test.npz"), "--out", str(ckpt),
                                     "--force"] + ([] if args.num_updates is None else
                                                   ["--num-updates", str(args.num_updates)]))
    runs = [("test", ROOT), ("val50k", ROOT)]
    if args.baseline:
        runs.insert(1, ("val50k_baseline", Path(args.baseline).resolve()))
    for name, root in runs:
        data = name.removesuffix("_baseline")
        report[f"evaluate_{name}"] = run_child(
            [py, "evaluate.py", "--task", "classification", "--seed", str(args.seed),
             "--checkpoints", str(ckpt.resolve()), "--test-logits",
             str((work / f"{data}.npz").resolve()), "--out", str((work / f"eval_{name}").resolve())],
            root)
        results = json.loads((work / f"eval_{name}" / "results.json").read_text())
        m = results["methods"]
        report[f"evaluate_{name}"]["tsr"] = {k: v["tsr"] for k, v in m.items()}
        n = results["num_samples"]  # tsr is a float32 mean: compare sample counts
        report[f"evaluate_{name}"]["sp_equals_top5"] = (
            round(m["SP"]["tsr"] * n) == round(results["pi0"]["top5"] * n))
        print(report[f"evaluate_{name}"]["output"])
    report["load_avg_end"] = os.getloadavg()
    for step in ("train", "evaluate_test", "evaluate_val50k_baseline", "evaluate_val50k"):
        if step in report:
            r = report[step]
            print(f"{step}: {r['wall_s']} s wall, {r['cpu_s']} CPU-s, "
                  f"peak RSS {r['peak_rss_mib']} MiB")
            r.pop("output")
    v = report["evaluate_val50k"]
    if args.baseline:
        same = v["tsr"] == report["evaluate_val50k_baseline"]["tsr"]
        print(f"tsr of every method identical to the baseline's: {same}")
    print(f"50,000 x 1000 evaluate: {v['wall_s'] / 50:.2f} s per 1000 samples; "
          f"SP == top-5: {v['sp_equals_top5']}; FMP-2 - SP = "
          f"{100 * (v['tsr']['FMP-2'] - v['tsr']['SP']):+.2f} points")
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
