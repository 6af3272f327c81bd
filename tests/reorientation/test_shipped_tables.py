"""The shipped reorientation tables: they load, their plans match them, they were made by this
code (generator version and parameters), and a sample of their plans re-certifies."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from tasks.reorientation.selfassess import feasibility as fz
from tasks.reorientation.selfassess import generate
from tasks.reorientation.selfassess import workcell as wc
from tasks.reorientation.selfassess.tables import load_plans, load_split, plans_path

FOLDER = "data/reorientation/tables"


@pytest.fixture(scope="module")
def manifest():
    return json.load(open(f"{FOLDER}/manifest.json"))


def test_manifest_matches_the_code(manifest):
    assert manifest["generator_version"] == generate.GENERATOR_VERSION
    par = manifest["parameters"]
    assert np.allclose(par["spots"], wc.SPOTS)
    assert {k: np.asarray(v).tolist() for k, v in par["obstacles"].items()} == \
        {k: v.tolist() for k, v in wc.OBSTACLES.items()}
    assert par["plan_margins_m"] == {k: getattr(wc.PLAN, k) for k in wc.PLAN.__dataclass_fields__}
    assert par["cert_margins_m"] == {k: getattr(wc.CERT, k) for k in wc.CERT.__dataclass_fields__}
    assert par["cert_resolution_rad"] == fz.CERT_RESOLUTION
    assert manifest["reason_codes"] == {str(k): v for k, v in fz.REASONS.items()}


@pytest.mark.parametrize("split", ["test", "train"])
def test_split_and_plans_load(manifest, split):
    t, _ = load_split(split, FOLDER)
    entry = manifest["splits"][split]
    p = load_plans(plans_path(f"{FOLDER}/{split}.npz"), t)            # one plan per passing candidate
    import hashlib
    assert hashlib.sha256(open(plans_path(f"{FOLDER}/{split}.npz"), "rb").read()).hexdigest() == entry["plans_sha256"]
    assert len(p["plan_index"]) == int(t["passed"].sum())
    assert entry["num_samples"] == len(t["index"])
    assert entry["complete"] == (entry["num_samples"] == entry["num_samples_requested"])


def test_a_sample_of_shipped_plans_recertifies():
    r = subprocess.run([sys.executable, "-m", "tasks.reorientation.verify", "--tables", FOLDER, "--split", "test",
                        "--sample", "3", "--seed", "1"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert json.loads(r.stdout)["plans_with_violations"] == 0
