"""The shipped run in data/localization: data regenerates bit-identically from its seed, the
checkpoints load against their manifest, and evaluation reproduces the shipped results."""

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from tasks.localization import cli, data, presets, pretrain, task

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = ROOT / "data" / "localization"


def _manifest():
    return cli.load_run(SHIPPED)


def test_test_sequences_regenerate_bit_identically_from_the_seed():
    m = _manifest()
    dcfg, _, _ = presets.from_manifest(m["config"])
    splits = data.make_splits(int(m["config"]["data_seed"]), dcfg, which=data.SEQUENCES)
    for name, split in splits.items():
        assert data.split_hash(split) == m["data_hashes"][name], name


@pytest.mark.slow
def test_training_splits_regenerate_bit_identically_from_the_seed():
    m = _manifest()
    dcfg, _, _ = presets.from_manifest(m["config"])
    splits = data.make_splits(int(m["config"]["data_seed"]), dcfg, which=["pi0", "fa"])
    for name, split in splits.items():
        assert data.split_hash(split) == m["data_hashes"][name], name


def test_shipped_checkpoints_load_and_match_their_hashes():
    m = _manifest()
    dcfg, ncfg, _ = presets.from_manifest(m["config"])
    params0, pm = pretrain.load_pi0(SHIPPED / "pi0.msgpack", ncfg, dcfg.size)
    assert pm["role"] == "pi0"
    size = dcfg.size
    obs0 = {"prior": np.zeros(size * size, np.float32),
            "features": np.zeros((size, size, ncfg.c1), np.float16)}
    assert "k15/FMP-1" in m["heads"]
    for name, info in m["heads"].items():
        k, method = cli._split_head(name)
        path = SHIPPED / info["file"]
        assert hashlib.sha256(path.read_bytes()).hexdigest() == info["sha256"]
        _, params = cli.load_head(SHIPPED, k, method, size, ncfg.c1, obs0,
                                  int(info["num_seeds"]))
        assert all(np.isfinite(np.asarray(x)).all() for x in jax.tree_util.tree_leaves(params))
    assert set(task.FA_METHODS) <= {cli._split_head(h)[1] for h in m["heads"]}


@pytest.mark.slow
def test_out_of_the_box_evaluation_reproduces_the_shipped_results(tmp_path):
    shipped = json.loads((SHIPPED / "results.json").read_text())
    subprocess.run([sys.executable, "evaluate.py", "--task", "localization", "--k", "15",
                    "--out", str(tmp_path)], cwd=ROOT, check=True, capture_output=True)
    new = json.loads((tmp_path / "results.json").read_text())
    for seq, block in shipped["k"]["15"]["sequences"].items():
        for method, s in block["methods"].items():
            got = new["k"]["15"]["sequences"][seq]["methods"][method]
            assert got["tsr"] == pytest.approx(s["tsr"]), (seq, method)
            assert got["tns"] == pytest.approx(s["tns"], nan_ok=True), (seq, method)
