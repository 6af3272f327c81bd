"""The shipped localization checkpoints on the project's own test scenes, two ways:

  own   S-1..S-3 as evaluate.py reads them (world-aligned 128 x 128 scans from data/);
  dsom  the same maps and poses written AdaM_MCL's way by tests/localization/adam_writer.py
        (--factor native pixels per cell, robot-frame scans, headings in radians uniform in
        [-pi, pi], blurred pmaps, numbered files; our lidar's 360 beams, 40-cell range and 10%
        beam dropout), then read back by tasks/localization/dsom.py via evaluate.py --dsom.

Prints pi0's top-1 within k and every method's tsr side by side, per sequence and k, and the
reader's cost per sample on UPO-size (880 x 830) and Bicocca-size (450 x 400) folders.

    python benchmarks/localization_dsom.py [--factor 4] [--k all] [--out runs/localization_dsom]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests" / "localization")]

import adam_writer  # noqa: E402
import evaluate  # noqa: E402
from tasks.localization import cli, data, dsom  # noqa: E402


def write_scenes(root: Path, factor: int, seed: int) -> float:
    """S-1..S-3 of the shipped run as AdaM_MCL sample folders root/S-1 ... Returns seconds."""
    started = time.time()
    manifest = cli.load_run(cli.SHIPPED)
    splits = data.load_splits(cli.SHIPPED / cli.TEST_DATA, manifest["data_hashes"])
    for i, (name, s) in enumerate(splits.items()):
        native, poses, sensor = adam_writer.native_scene(s["maps"][0], s["poses"], factor)
        adam_writer.write_folder(root / name, native, poses, sensor, seed + i, dropout=0.1)
    return time.time() - started


def reader_cost(root: Path, n: int = 20) -> dict:
    """Milliseconds per sample of dsom.read_folder on n-sample folders of the real sizes."""
    out = {}
    for name, shape, sensor in (("UPO", (880, 830), "UPO"), ("Bicocca", (450, 400), "Bicocca")):
        rng = np.random.default_rng(0)
        grid = adam_writer.rooms(*shape, rng)
        folder = root / name
        adam_writer.write_folder(folder, grid, adam_writer.draw_poses(grid, n, rng), sensor, 1)
        t0 = time.perf_counter()
        dsom.read_folder(folder, 128)
        out[name] = round(1000 * (time.perf_counter() - t0) / n, 2)
    return out


def side_by_side(own: dict, dsom: dict) -> str:
    lines = []
    for k, block in sorted(own["k"].items(), key=lambda kv: int(kv[0])):
        seqs = list(block["sequences"])
        lines.append(f"k = {k}: own / dsom  ({', '.join(seqs)}, avg)")
        rows = {"pi0 top-1": [(block["sequences"][s]["pi0"]["top1_within_k"],
                               dsom["k"][k]["sequences"][s]["pi0"]["top1_within_k"])
                              for s in seqs]}
        for m in block["sequences"][seqs[0]]["methods"]:
            rows[f"{m} tsr"] = [(block["sequences"][s]["methods"][m]["tsr"],
                                 dsom["k"][k]["sequences"][s]["methods"][m]["tsr"])
                                for s in seqs]
        for label, pairs in rows.items():
            pairs.append(tuple(float(np.mean([p[j] for p in pairs])) for j in (0, 1)))
            lines.append(f"  {label:<12}" + "".join(f"  {100 * a:6.2f} / {100 * b:6.2f}"
                                                    for a, b in pairs))
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--factor", type=int, default=4, help="native pixels per 128-grid cell")
    p.add_argument("--k", default="all")
    p.add_argument("--seed", type=int, default=0, help="headings, noise and dropout")
    p.add_argument("--out", default="runs/localization_dsom")
    args = p.parse_args()
    out = Path(args.out)
    folder = out / "adam_mcl"
    write_s = write_scenes(folder, args.factor, args.seed)
    print(f"wrote {folder} ({args.factor} native pixels per cell) in {write_s:.0f} s")
    results = {}
    for name, extra in (("own", []), ("dsom", ["--dsom", str(folder)])):
        t0 = time.time()
        rc = evaluate.main(["--task", "localization", "--k", args.k, "--seed", str(args.seed),
                            "--out", str(out / name), *extra])
        if rc:
            raise SystemExit(rc)
        results[name] = json.loads((out / name / "results.json").read_text())
        print(f"{name}: evaluated in {time.time() - t0:.0f} s")
    table = side_by_side(results["own"], results["dsom"])
    cost = reader_cost(out / "reader_cost")
    table += "\nreader ms per sample: " + ", ".join(f"{k} {v}" for k, v in cost.items())
    print(table)
    (out / "side_by_side.txt").write_text(table + "\n")


if __name__ == "__main__":
    main()
