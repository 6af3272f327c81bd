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


def test_tables_were_made_on_the_geometry_this_checkout_builds(manifest):
    from tasks.reorientation.selfassess import robot as rb
    from tasks.reorientation.selfassess.objects import get_objects, object_set_hash
    from tasks.reorientation.selfassess.tables import check_geometry

    assert manifest["parameters"]["arm_model_sha256"] == rb.ARM_MODEL_SHA256
    assert check_geometry(manifest, FOLDER, object_set_hash(get_objects()), rb.ARM_MODEL_SHA256) == []


def _regenerated_equal_shipped(n: int):
    """Regenerate test samples 0..n-1 (seed 0) and compare every array with the shipped rows."""
    from tasks.reorientation.selfassess.objects import get_objects
    from tasks.reorientation.selfassess.tables import samples_to_plans, samples_to_table

    t, _ = load_split("test", FOLDER)
    plans = load_plans(plans_path(f"{FOLDER}/test.npz"), t)
    objects = get_objects()
    samples = [fz.run_sample(0, i, objects, split=1) for i in range(n)]
    new, new_plans = samples_to_table(samples), samples_to_plans(samples, fz.NUM_SEGMENTS)
    for k, v in new.items():
        if k != "cpu_seconds":                                   # timings aside
            np.testing.assert_array_equal(v, t[k][:n], err_msg=k)
    keep = plans["plan_index"] < n
    for k in ("plan_index", "plan_candidate", "grasp_pose"):
        np.testing.assert_array_equal(new_plans[k], plans[k][keep], err_msg=k)
    end = plans["seg_offset"][keep][-1, -1] if keep.any() else 0
    np.testing.assert_array_equal(new_plans["waypoints"], plans["waypoints"][:end])


def test_first_shipped_test_samples_regenerate_bit_for_bit():
    _regenerated_equal_shipped(2)


@pytest.mark.slow
def test_first_24_shipped_test_samples_regenerate_bit_for_bit():
    _regenerated_equal_shipped(24)
