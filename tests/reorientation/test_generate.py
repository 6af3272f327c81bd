"""Generator: deterministic (workers, restarts), resumable, manifest; inspect CLI; bad input errors."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tasks.reorientation.selfassess import feasibility as fz
from tasks.reorientation.selfassess.generate import main as generate_main
from tasks.reorientation.selfassess.tables import FIELDS, load_split, load_table

N, SHARD = 2, 1
FLAGS = ["--split", "test", "--num-samples", str(N), "--shard-size", str(SHARD), "--seed", "7"]


def _run(args):
    """Run the generator CLI in a subprocess (it ends with os._exit); returns the completed process."""
    return subprocess.run([sys.executable, "-m", "tasks.reorientation.selfassess.generate", *args],
                          capture_output=True, text=True, timeout=600, cwd=os.getcwd())


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("gen")
    cache = str(root / "cache")
    one = _run(FLAGS + ["--workers", "1", "--out", str(root / "one"), "--final-dir", str(root / "final1"),
                        "--cache", cache])
    assert one.returncode == 0, one.stderr[-2000:]
    two = _run(FLAGS + ["--workers", "2", "--out", str(root / "two"), "--final-dir", str(root / "final2"),
                        "--cache", cache, "--max-shards", "1"])          # stops after 1 of 2 shards ...
    assert two.returncode == 0, two.stderr[-2000:]
    partial = sorted(os.listdir(root / "two"))
    again = _run(FLAGS + ["--workers", "2", "--out", str(root / "two"), "--final-dir", str(root / "final2"),
                          "--cache", cache])                            # ... and resumes
    assert again.returncode == 0, again.stderr[-2000:]
    return root, partial


def test_resume_and_workers_give_the_same_table(runs):
    root, partial = runs
    assert sum(f.startswith("shard-") and not f.endswith(".plans.npz") for f in partial) == 1
    a, ma = load_split("test", str(root / "final1"))
    b, mb = load_split("test", str(root / "final2"))
    assert len(a["index"]) == N
    for k in FIELDS:
        if k != "cpu_seconds":
            assert np.array_equal(a[k], b[k]), k
    entry = ma["splits"]["test"]
    assert entry["complete"] and entry["num_samples"] == N and entry["seed"] == 7
    for key in ("command", "wall_seconds", "stats"):
        assert key in entry
    for key in ("object_names", "object_set_hash", "versions", "reason_codes", "generator_version"):
        assert key in ma
    assert len(ma["object_names"]) == 21 and ma["versions"]["ompl"] and ma["versions"]["numba"]


def test_table_semantics(runs):
    root, _ = runs
    t = load_table(str(root / "final1" / "test.npz"))
    assert not t["direct_passed"].any()                                  # accepted samples need a reorientation
    assert np.all(t["initial_pose_idx"] != t["target_pose_idx"])
    assert np.all(np.isfinite(t["cost"]) == t["passed"]) and np.all(t["cost"][t["passed"]] > 0)
    assert np.all((t["grasp1"] >= 0) == t["passed"]) and np.all((t["grasp2"] >= 0) == t["passed"])
    # candidate j sits at spot j // 5 with the (pose, yaw) combination j % 5
    from tasks.reorientation.selfassess.workcell import SPOTS
    xy = t["candidate_pose"][:, :, :2, 3].reshape(N, 5, 5, 2)          # object origin = centre of mass
    assert np.allclose(xy, SPOTS[None, :, None].astype(np.float32), atol=1e-6)
    assert np.allclose(t["candidate_pose_idx"].reshape(N, 5, 5), t["candidate_pose_idx"][:, None, :5])
    # the stable poses drawn: a pair one regrasp can connect, candidates the gripper can pick
    from tasks.reorientation.selfassess.objects import builtin_objects
    objects = fz.ObjectStore(builtin_objects(), str(root / "cache"))
    for i in range(N):
        od = objects.data(int(t["object_id"][i]))
        assert od.bridge[t["initial_pose_idx"][i], t["target_pose_idx"][i]]
        assert od.graspable[t["candidate_pose_idx"][i]].all()


def test_sample_is_a_pure_job(runs):
    """Sample i recomputed alone, in this process, equals the generator's row (depends on (seed, i) only)."""
    root, _ = runs
    t = load_table(str(root / "final1" / "test.npz"))
    from tasks.reorientation.selfassess.objects import builtin_objects
    s = fz.run_sample(7, 1, fz.ObjectStore(builtin_objects(), str(root / "cache")), split=1)
    assert s.object_id == t["object_id"][1]
    assert np.array_equal(s.passed, t["passed"][1]) and np.array_equal(s.reason, t["reason"][1])
    assert np.allclose(s.cost, t["cost"][1])


def test_inspect_prints_and_draws(runs, tmp_path):
    root, _ = runs
    png = str(tmp_path / "s.png")
    r = subprocess.run([sys.executable, "-m", "tasks.reorientation.selfassess.inspect", "--tables", str(root / "final1"),
                        "--split", "test", "--sample", "0", "--png", png, "--seed", "0"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "passed" in r.stdout and os.path.getsize(png) > 10000
    import re
    assert len([ln for ln in r.stdout.splitlines() if re.match(r"^\s*\d+\s+\d+\s+\d+\s", ln)]) == 25
    bad = subprocess.run([sys.executable, "-m", "tasks.reorientation.selfassess.inspect", "--tables", str(root / "final1"),
                          "--split", "test", "--sample", "99"], capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "out of range" in bad.stderr and len(bad.stderr.strip().splitlines()) == 1


def test_bad_input_one_line_errors(tmp_path):
    r = _run(["--split", "test", "--num-samples", "1", "--objects", str(tmp_path / "nope"), "--out", str(tmp_path / "o")])
    assert r.returncode == 2 and "--objects" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    (tmp_path / "o2").mkdir()
    (tmp_path / "o2" / "shard-00000.npz").write_bytes(b"garbage")
    r = _run(["--split", "test", "--num-samples", "1", "--out", str(tmp_path / "o2"), "--final-dir", str(tmp_path / "f")])
    last = r.stderr.strip().splitlines()[-1]            # (the lines before it are the progress bar)
    assert r.returncode == 2 and "shard-00000.npz" in last and "rerun the generator" in last
    # resuming a shard folder with other flags: one line naming the flag, exit 2, nothing planned
    (tmp_path / "o3").mkdir()
    (tmp_path / "o3" / "run.json").write_text(json.dumps({"config": {"seed": 99}, "sessions": []}))
    r = _run(["--split", "test", "--num-samples", "1", "--out", str(tmp_path / "o3"), "--final-dir", str(tmp_path / "f3")])
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "was started with" in r.stderr and "use the same flags or a new --out" in r.stderr


def test_plans_are_stored_and_verify_recertifies_them(runs, tmp_path):
    """Every passing candidate has its certified waypoints beside the table; `verify` (FCL, no
    margin, its own dense check) finds no violation, and flags every corrupted plan it draws."""
    from tasks.reorientation.selfassess.tables import load_plans, plans_path, save_plans
    root, _ = runs
    final = root / "final1"
    t = load_table(str(final / "test.npz"))
    p = load_plans(plans_path(str(final / "test.npz")), t)
    assert len(p["plan_index"]) == int(t["passed"].sum()) > 0
    assert p["seg_offset"].shape[1] == fz.NUM_SEGMENTS + 1 and p["waypoints"].dtype == np.float32
    # the stored path lengths add up to the table's cost
    wp = p["waypoints"].astype(np.float64)
    for k in range(len(p["plan_index"])):
        r = int(np.flatnonzero(t["index"] == p["plan_index"][k])[0])
        j = int(p["plan_candidate"][k])
        segs = [wp[a:b] for a, b in zip(p["seg_offset"][k, :-1], p["seg_offset"][k, 1:])]
        length = sum(float(np.linalg.norm(np.diff(s, axis=0), axis=1).sum()) for s in segs)
        assert abs(length - t["cost"][r, j]) < 1e-3 * t["cost"][r, j]
    cmd = [sys.executable, "-m", "tasks.reorientation.verify", "--tables", str(final), "--split", "test", "--sample", "2"]
    ok = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert ok.returncode == 0, ok.stderr[-2000:]
    rep = json.loads(ok.stdout)
    assert rep["plans_with_violations"] == 0 and rep["states_checked"] > 100
    # drive the arm down through the table in the middle of every plan's first carry: verify must flag
    # each plan it draws
    folder = tmp_path / "bad"
    folder.mkdir()
    (folder / "test.npz").write_bytes((final / "test.npz").read_bytes())
    (folder / "manifest.json").write_bytes((final / "manifest.json").read_bytes())   # verify checks its geometry hashes
    save_plans(str(folder / "test.plans.npz"), _through_the_table(p))
    r = subprocess.run(cmd[:4] + [str(folder), "--split", "test", "--sample", "2"], capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 1, r.stderr[-2000:]
    assert json.loads(r.stdout)["plans_with_violations"] == 2
    ref = Path(__file__).resolve().parents[2].parent / "shared" / "reference" / "ur5"
    if (ref / "wrist2.stl").is_file():                 # the same on the real UR5 meshes
        r = subprocess.run(cmd[:4] + [str(folder), "--split", "test", "--sample", "2", "--meshes", str(ref)],
                           capture_output=True, text=True, timeout=600)
        assert r.returncode == 1 and json.loads(r.stdout)["plans_with_violations"] == 2, r.stderr[-2000:]


def _through_the_table(p: dict) -> dict:
    """The plans ``p`` with one waypoint more in the middle of each plan's segment 3 (its first
    carry), a joint state that drives the arm down through the table."""
    wp, off = p["waypoints"], p["seg_offset"]
    assert off[0, 0] == 0 and off[-1, -1] == len(wp) and (off[1:, 0] == off[:-1, -1]).all()
    bad = np.array([[0.0, -0.1, 2.2, 0.6, -np.pi / 2, 0.0]], wp.dtype)
    pieces, new_off = [], np.empty_like(off)
    for k in range(len(off)):
        a = off[k, 3]
        pieces += [wp[off[k, 0]:a + 1], bad, wp[a + 1:off[k, -1]]]
        new_off[k] = off[k] + k + (np.arange(off.shape[1]) >= 4)   # k waypoints added before it
    return dict(p, waypoints=np.concatenate(pieces), seg_offset=new_off)


def test_near_duplicate_combos_take_the_spread_draws():
    """--candidates near: the draws of spread (the rng ends in the same state, so the rest of the
    sample -- object, placements -- is the same task), then combos 1 and 3 are combos 0 and 2
    turned by NEAR_YAW_DEG; both sorted by (pose, yaw)."""
    prob = np.array([0.4, 0.3, 0.2, 0.05, 0.03, 0.02])
    for allowed in (None, np.array([1, 1, 0, 1, 1, 1], bool)):
        r1, r2 = np.random.default_rng(3), np.random.default_rng(3)
        sp, sy = fz.candidate_combos(r1, prob, allowed)
        npo, ny = fz.candidate_combos(r2, prob, allowed, "near")
        assert r1.uniform() == r2.uniform()
        assert len(npo) == len(ny) == fz.COMBOS_PER_SPOT
        assert np.all(np.lexsort((ny, npo)) == np.arange(fz.COMBOS_PER_SPOT))
        gaps = [np.rad2deg(np.mod(b - a, 2 * np.pi)) for i, (pa, a) in enumerate(zip(npo, ny))
                for pb, b in zip(npo[i + 1:], ny[i + 1:]) if pa == pb]
        assert sum(abs(g - fz.NEAR_YAW_DEG) < 1e-9 or abs(g - (360 - fz.NEAR_YAW_DEG)) < 1e-9
                   for g in gaps) >= 2
        assert set(npo) <= set(sp)
    with pytest.raises(ValueError, match="use one of"):
        fz.candidate_combos(np.random.default_rng(0), prob, None, "close")


def test_a_final_dir_of_other_combos_is_refused(tmp_path):
    final = tmp_path / "final"
    final.mkdir()
    (final / "manifest.json").write_text(json.dumps({"parameters": {"num_candidates": 25}, "splits": {}}))
    r = _run(["--split", "test", "--num-samples", "1", "--candidates", "near", "--out", str(tmp_path / "o"),
              "--final-dir", str(final)])
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "--candidates spread" in r.stderr and "another --final-dir" in r.stderr


def test_a_near_sample_is_the_spread_sample_with_near_duplicate_candidates(runs):
    """The same task (object, initial and target placements) under both --candidates; the near
    sample's candidates come as pairs NEAR_YAW_DEG apart, each planned on its own."""
    from tasks.reorientation.selfassess.objects import builtin_objects
    root, _ = runs
    store = fz.ObjectStore(builtin_objects(), str(root / "cache"))
    a = fz.run_sample(7, 1, store, split=1)
    b = fz.run_sample(7, 1, store, split=1, combos="near")
    assert (a.object_id, a.init_pose, a.target_pose) == (b.object_id, b.init_pose, b.target_pose)
    assert np.array_equal(a.initial, b.initial) and np.array_equal(a.target, b.target)
    spot = slice(0, fz.COMBOS_PER_SPOT)
    assert len(set(zip(b.cand_pose_idx[spot], np.round(b.cand_yaw[spot], 9)))) == fz.COMBOS_PER_SPOT
    assert not np.array_equal(a.cand_yaw, b.cand_yaw)
