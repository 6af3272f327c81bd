"""``--labels physics`` end to end on synthetic tables and outcomes (no mujoco needed): the
check becomes "plan exists and executes", and the kinematic evaluation gains *executed*."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import synthetic_tables  # noqa: E402

from tasks.reorientation import learning  # noqa: E402
from tasks.reorientation.physics import labels  # noqa: E402


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    root = tmp_path_factory.mktemp("phys")
    tables_dir = synthetic_tables.write_folder(str(root / "tables"), 48, 16)
    return tables_dir, synthetic_tables.write_outcomes(str(root / "outcomes"), tables_dir)


def _physics_passed(tables_dir: str, outcomes: str, split: str) -> np.ndarray:
    table, _ = learning.load_tables(tables_dir, split)
    return labels.physics_labels(table, labels.load_outcomes(outcomes, split, tables_dir))


def test_train_and_evaluate_under_physics_labels(folders, tmp_path):
    import evaluate
    import train

    tables_dir, outcomes = folders
    out, ev = tmp_path / "ckpt", tmp_path / "ev"
    assert train.main(["--task", "reorientation", "--tables", tables_dir, "--out", str(out), "--fa-split", "train",
                       "--pi0-epochs", "1", "--num-updates", "2", "--seeds", "1",
                       "--labels", "physics", "--physics", outcomes]) == 0
    man = json.loads((out / "manifest.json").read_text())
    assert man["labels"] == "physics" and set(man["physics"]) == {"train", "test"}
    assert evaluate.main(["--task", "reorientation", "--tables", tables_dir, "--checkpoints",
                          str(out), "--out", str(ev), "--eval-seeds", "2", "--labels", "physics",
                          "--physics", outcomes]) == 0
    res = json.loads((ev / "results.json").read_text())
    assert res["labels"] == res["trained_labels"] == "physics"
    want = _physics_passed(tables_dir, outcomes, "test").any(1).mean()
    assert res["methods"]["Oracle"]["tsr"] == pytest.approx(float(want))
    assert all("executed" not in m for m in res["methods"].values())  # it would equal tsr

    # the same checkpoints under the kinematic check: every method gains its executed column
    assert evaluate.main(["--task", "reorientation", "--tables", tables_dir, "--checkpoints",
                          str(out), "--out", str(ev), "--eval-seeds", "2", "--physics", outcomes]) == 0
    res = json.loads((ev / "results.json").read_text())
    assert res["labels"] == "kinematic" and res["trained_labels"] == "physics"
    for name, m in res["methods"].items():
        ex = m["executed"]
        assert len(ex["per_seed"]) == len(m["seeds"]), name
        assert 0.0 <= ex["mean"] <= m["tsr"] + 1e-9, name
    kin, _ = learning.load_tables(tables_dir, "test")
    phys = _physics_passed(tables_dir, outcomes, "test")
    cheapest = np.argmin(np.where(kin["passed"], kin["cost"], np.inf), 1)
    oracle_exec = np.where(kin["passed"].any(1), phys[np.arange(len(cheapest)), cheapest], False)
    assert res["methods"]["Oracle"]["executed"]["mean"] == pytest.approx(float(oracle_exec.mean()))


def test_physics_flags_are_checked_before_any_work(folders, tmp_path, capsys):
    import train

    tables_dir, outcomes = folders
    base = ["--task", "reorientation", "--tables", tables_dir, "--out", str(tmp_path / "x"), "--fa-split", "train"]
    assert train.main(base + ["--physics", outcomes]) == 2  # without --labels physics
    assert "--labels physics" in capsys.readouterr().err
    assert train.main(base + ["--labels", "physics", "--physics", str(tmp_path / "none")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "python -m tasks.reorientation.execute" in err[0]
    assert not (tmp_path / "x").exists()
