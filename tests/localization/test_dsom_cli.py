"""DSOM folders through the commands: train.py --dsom-train on a tiny folder, and the shipped
checkpoints evaluated on a folder written AdaM_MCL's way from the project's own test scenes."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

import adam_writer as aw  # (pytest puts this folder on sys.path)
from tasks.localization import cli, data, dsom, pi0, presets, pretrain

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = ROOT / "data" / "localization"
TINY_SENSOR = (0.0, 2 * np.pi / 90, 90, 20.0)  # 90 beams, 20 native px = 10 cells


def _run(args, timeout=1500):  # generous: a loaded 2-core machine runs these 10x slower
    res = subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True,
                         timeout=timeout)
    assert res.returncode == 0, res.stderr[-2000:]
    return res.stdout


def test_dsom_train_end_to_end(tmp_path):
    root = tmp_path / "Data_Transformed" / "1"
    for sub, seed in (("train", 0), ("val", 1)):
        rng = np.random.default_rng(seed)
        grid = aw.rooms(64, 56, rng)  # 2 native pixels per cell of the tiny 32 x 32 grid
        aw.write_folder(root / sub, grid, aw.draw_poses(grid, 16 if sub == "train" else 8,
                                                        rng, lattice=2), TINY_SENSOR, seed)
    out, ev = tmp_path / "run", tmp_path / "eval"
    log = _run(["train.py", "--task", "localization", "--preset", "tiny", "--k", "5",
                "--methods", "FMP-1", "--num-updates", "2", "--dsom-train", str(root),
                "--out", str(out), "--seed", "1"])
    assert "read data" in log and "cost per sample" in log
    m = json.loads((out / "manifest.json").read_text())
    assert m["dsom"]["train"] == [str(root / "train")] and m["dsom"]["fa"].endswith("/val")
    assert m["dsom"]["native_shapes"] == [[64, 56]]
    assert m["dsom"]["native_pixels_per_cell"] == [2]
    assert set(m["data_hashes"]) == {"pi0", "fa"} and set(m["heads"]) == {"k5/FMP-1"}
    assert m["config"]["dsom"]["pi0_sha256"] == m["data_hashes"]["pi0"]
    assert m["cost_per_sample"]["read_ms"] > 0 and not (out / cli.TEST_DATA).exists()
    _run(["evaluate.py", "--task", "localization", "--checkpoints", str(out), "--out", str(ev),
          "--dsom", str(root), "--k", "5", "--eval-seeds", "1"])
    res = json.loads((ev / "results.json").read_text())
    [(name, seq)] = res["k"]["5"]["sequences"].items()
    assert name == "1/val" and seq["num_samples"] == 8
    assert set(seq["methods"]) == {"LPRE", "SP", "SP-k", "FMP-1"}
    assert res["manifest"]["dsom_files"][0]["numbers"] == list(range(8))


def test_shipped_checkpoints_on_an_adam_mcl_folder_of_the_projects_scenes(tmp_path):
    """Every 5th pose of S-3 written AdaM_MCL's way (radians, robot-frame scans, 2 native
    pixels per cell, our lidar's 10% beam dropout): the reader recovers the map exactly and the
    poses; the shipped pi0's top-1 within k = 15 is the one on the project's own scans to a few
    samples (measured 0.50 own vs 0.58 here); evaluate.py runs every shipped head on it."""
    m = cli.load_run(SHIPPED)
    s3 = data.load_splits(SHIPPED / cli.TEST_DATA, m["data_hashes"], names=("S-3",))["S-3"]
    idx = np.arange(0, 130, 5)
    own = {"maps": s3["maps"], "map_index": s3["map_index"][idx], "poses": s3["poses"][idx],
           "scans": s3["scans"][idx]}
    native, poses, sensor = aw.native_scene(s3["maps"][0], own["poses"], 2)
    folder = tmp_path / "S-3"
    aw.write_folder(folder, native, poses, sensor, seed=0, dropout=0.1)
    split, _ = dsom.read_folder(folder, 128)
    np.testing.assert_array_equal(split["maps"][0], s3["maps"][0])
    np.testing.assert_array_equal(split["poses"], own["poses"])
    dcfg, ncfg, _ = presets.from_manifest(m["config"])
    params, _ = pretrain.load_pi0(SHIPPED / "pi0.msgpack", ncfg, dcfg.size)
    hits = []
    for sp in (own, split):
        _, logits = pi0.features_and_logits(params, ncfg, sp)
        hits.append(pi0.within_k(logits.argmax(1), sp["poses"], 128, 15))
    n = len(idx)
    assert hits[0].mean() >= 0.35 and abs(hits[0].mean() - hits[1].mean()) <= 4 / n, hits
    assert (hits[0] == hits[1]).mean() >= 0.8
    ev = tmp_path / "eval"
    log = _run(["evaluate.py", "--task", "localization", "--dsom", str(folder), "--k", "15",
                "--eval-seeds", "1", "--out", str(ev)])
    res = json.loads((ev / "results.json").read_text())["k"]["15"]["sequences"]["S-3"]
    assert res["pi0"]["top1_within_k"] == float(hits[1].mean()) and "FMP-1.5" in log
    assert res["methods"]["SP-k"]["tsr"] >= res["methods"]["SP"]["tsr"]
