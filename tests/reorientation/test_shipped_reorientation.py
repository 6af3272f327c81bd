"""The shipped reorientation checkpoints load, match the code and reproduce their manifest."""

from __future__ import annotations

import dataclasses
import json

import jax
import numpy as np
import pytest

from tasks.reorientation import cli, learning, task

CKPT = cli.SHIPPED
pytestmark = pytest.mark.skipif(not (CKPT / "manifest.json").is_file(),
                                reason="data/reorientation/checkpoints not produced yet "
                                       "(python train.py --task reorientation "
                                       "--out data/reorientation/checkpoints)")


def test_manifest_matches_code_defaults():
    m = json.loads((CKPT / "manifest.json").read_text())
    assert m["task"] == "reorientation"
    # a manifest from before DQNConfig.live_chunk existed ran the only path there was: live_chunk = 0
    cfg = {"live_chunk": 0, **{k: v for k, v in m["config"].items() if k != "progress_every"}}
    want = {k: v for k, v in dataclasses.asdict(task.DEFAULT_DQN).items() if k != "progress_every"}
    assert cfg == want
    assert m["pi0"]["config"] == dataclasses.asdict(task.Pi0Config())
    assert m["num_seeds"] >= 5
    assert m["sp_sim"]["bandwidth"] > 0
    assert (CKPT / "curves.csv").is_file() and (CKPT / "curves.png").is_file()


def test_checkpoints_load_and_pi0_reproduces_its_test_accuracy():
    test, samples, fa, manifest, c_ref = cli._load_run(CKPT, str(learning.TABLES))
    assert len(test["index"]) == 207
    for name in ("fmp1", "fmp2"):
        assert jax.tree_util.tree_leaves(fa[name])[0].shape[0] == manifest["num_seeds"]
    top1 = learning.pi0_top1_pass(samples)
    assert top1 == pytest.approx(manifest["pi0"]["test_top1_pass"], abs=1e-9)
    assert np.isfinite(c_ref) and c_ref > 0


V3_TABLES = learning.REPO / "data" / "reorientation" / "tables_v3"
V3_PHYSICS = learning.REPO / "data" / "reorientation" / "physics_v3"


@pytest.mark.parametrize("tables, physics, split, plans", [
    (V3_TABLES, V3_PHYSICS, "test", 1484), (V3_TABLES, V3_PHYSICS, "train", 22980),
    (learning.TABLES, None, "test", 1402), (learning.TABLES, None, "test2", 1504),
    (learning.TABLES, None, "train", 21544), (learning.TABLES, None, "dqn", 21440)])
def test_shipped_physics_outcomes_load_and_cover_every_plan(tables, physics, split, plans):
    """data/reorientation/physics (generator 4.1) and physics_v3 (the 3.0 tables): each split's
    outcomes match the tables' sha256, cover every passing candidate, and agree with the agreement
    their manifest states."""
    from tasks.reorientation.physics import labels

    folder = physics or learning.REPO / labels.PHYSICS
    entry = json.loads((folder / "manifest.json").read_text())["splits"][split]
    outcomes = labels.load_outcomes(str(folder), split, str(tables))
    table, _ = learning.load_tables(str(tables), split)
    assert entry["plans_total"] == plans and entry["sample"] is None
    phys = labels.physics_labels(table, outcomes)
    assert outcomes["executed"].all() and entry["plans_executed"] == len(outcomes["executed"])
    assert int(phys.sum()) == entry["succeeded"] == int(outcomes["success"].sum())
    assert not (phys & ~table["passed"]).any()
    relabelled = labels.relabel(table, phys)
    assert np.array_equal(np.isfinite(relabelled["cost"]), phys)
