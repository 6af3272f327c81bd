"""A task from outside tasks/: `--task examples.ring` trains and evaluates through train.py."""

from __future__ import annotations

import json

import numpy as np

from examples.ring import task
from fapl_jax import curves


def test_ring_failures_are_informative():
    s = task.make_split("test")
    passed = np.asarray(s["assess"]["passed"])
    assert passed.shape == (2000, 24) and passed.sum(1).min() >= 3 and passed.sum(1).max() <= 5
    # passing actions form one arc: exactly two pass/fail boundaries around the ring
    assert ((passed != np.roll(passed, 1, axis=1)).sum(1) == 2).all()


def test_ring_trains_and_evaluates_from_the_command_line(tmp_path, train_script,
                                                         evaluate_script, capsys):
    out = tmp_path / "ring"
    assert train_script.main(["--task", "examples.ring", "--num-updates", "4", "--seeds", "2",
                              "--chunk-updates", "2", "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == [
        "curves.csv", "curves.png", "fmp1.msgpack", "fmp2.msgpack", "manifest.json"]
    rows = curves.read_curves(out / "curves.csv")
    assert sorted({(r["head"], r["update"]) for r in rows}) == [
        ("fmp1", 2), ("fmp1", 4), ("fmp2", 2), ("fmp2", 4)]
    assert evaluate_script.main(["--task", "examples.ring", "--checkpoints", str(out),
                                 "--out", str(tmp_path / "eval")]) == 0
    results = json.loads((tmp_path / "eval" / "results.json").read_text())
    assert results["task"] == "examples.ring" and results["num_actions"] == 24
    assert len(results["methods"]["FMP-1"]["seeds"]) == 2
    assert "FMP-2" in capsys.readouterr().out
