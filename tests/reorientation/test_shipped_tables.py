"""The shipped reorientation tables.

``data/reorientation/tables`` is generator 4.1's output (this code): its manifest matches the
code, its plans match its tables, a sample of them re-certifies, and its first test samples
regenerate bit for bit, also under other BLAS kernels and NumPy SIMD levels (the decisions use no
BLAS). ``data/reorientation/tables_v3`` holds the generator 3.0 tables the previous checkpoints were
trained on (kept for one release): they load, their plans match them, and they were made on the
geometry this checkout builds."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from tasks.reorientation.selfassess import feasibility as fz
from tasks.reorientation.selfassess import generate
from tasks.reorientation.selfassess import workcell as wc
from tasks.reorientation.selfassess.tables import load_plans, load_split, plans_path

V4 = "data/reorientation/tables"
V3 = "data/reorientation/tables_v3"


def _manifest(folder: str) -> dict:
    with open(f"{folder}/manifest.json") as f:
        return json.load(f)


V4_SPLITS = sorted(_manifest(V4)["splits"])


def test_v4_manifest_matches_the_code():
    m = _manifest(V4)
    assert m["generator_version"] == generate.GENERATOR_VERSION == "4.1"
    par = m["parameters"]
    assert np.allclose(par["spots"], wc.SPOTS)
    assert {k: np.asarray(v).tolist() for k, v in par["obstacles"].items()} == \
        {k: v.tolist() for k, v in wc.OBSTACLES.items()}
    assert par["plan_margins_m"] == {k: getattr(wc.PLAN, k) for k in wc.PLAN.__dataclass_fields__}
    assert par["cert_margins_m"] == {k: getattr(wc.CERT, k) for k in wc.CERT.__dataclass_fields__}
    assert par["cert_resolution_rad"] == fz.CERT_RESOLUTION
    assert m["reason_codes"] == {str(k): v for k, v in fz.REASONS.items()}
    assert set(V4_SPLITS) == {"train", "test", "test2", "dqn"}


@pytest.mark.parametrize("folder,split", [(V4, s) for s in V4_SPLITS] + [(V3, "test"), (V3, "train")])
def test_split_and_plans_load(folder, split):
    t, _ = load_split(split, folder)
    entry = _manifest(folder)["splits"][split]
    p = load_plans(plans_path(f"{folder}/{split}.npz"), t)            # one plan per passing candidate
    with open(plans_path(f"{folder}/{split}.npz"), "rb") as f:
        assert hashlib.sha256(f.read()).hexdigest() == entry["plans_sha256"]
    assert len(p["plan_index"]) == int(t["passed"].sum())
    assert entry["num_samples"] == len(t["index"])
    assert entry["complete"] == (entry["num_samples"] == entry["num_samples_requested"])


def test_v3_tables_are_generator_3():
    assert _manifest(V3)["generator_version"] == "3.0"


def test_a_sample_of_shipped_plans_recertifies():
    r = subprocess.run([sys.executable, "-m", "tasks.reorientation.verify", "--tables", V4, "--split", "test",
                        "--sample", "3", "--seed", "1"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert json.loads(r.stdout)["plans_with_violations"] == 0


@pytest.mark.parametrize("folder", [V4, V3])
def test_tables_were_made_on_the_geometry_this_checkout_builds(folder):
    from tasks.reorientation.selfassess import robot as rb
    from tasks.reorientation.selfassess.objects import get_objects, object_set_hash
    from tasks.reorientation.selfassess.tables import check_geometry

    m = _manifest(folder)
    assert m["parameters"]["arm_model_sha256"] == rb.ARM_MODEL_SHA256
    assert check_geometry(m, folder, object_set_hash(get_objects()), rb.ARM_MODEL_SHA256) == []


_REGENERATE = """
import sys
import numpy as np
from tasks.reorientation.selfassess import feasibility as fz
from tasks.reorientation.selfassess.objects import get_objects
from tasks.reorientation.selfassess.tables import load_plans, load_split, plans_path, samples_to_plans, samples_to_table
folder, n = sys.argv[1], int(sys.argv[2])
t, _ = load_split("test", folder)
plans = load_plans(plans_path(f"{folder}/test.npz"), t)
store = fz.ObjectStore(get_objects())
samples = [fz.run_sample(0, i, store, split=1) for i in range(n)]
new, new_plans = samples_to_table(samples), samples_to_plans(samples, fz.NUM_SEGMENTS)
for k, v in new.items():
    if k != "cpu_seconds":                                   # timings aside
        np.testing.assert_array_equal(v, t[k][:n], err_msg=k)
keep = plans["plan_index"] < n
for k in ("plan_index", "plan_candidate", "grasp_pose"):
    np.testing.assert_array_equal(new_plans[k], plans[k][keep], err_msg=k)
end = plans["seg_offset"][keep][-1, -1] if keep.any() else 0
np.testing.assert_array_equal(new_plans["waypoints"], plans["waypoints"][:end])
print("equal", n)
"""


def _regenerate(n: int, **env) -> None:
    """Regenerate test samples 0..n-1 (seed 0) in a fresh process with ``env`` set and compare
    every array with the shipped v4 rows."""
    full = dict(os.environ, **env)
    r = subprocess.run([sys.executable, "-c", _REGENERATE, V4, str(n)], capture_output=True, text=True,
                       timeout=1200, env=full)
    assert r.returncode == 0 and f"equal {n}" in r.stdout, (env, r.stdout[-2000:] + r.stderr[-3000:])


def test_first_shipped_test_samples_regenerate_bit_for_bit():
    _regenerate(2)


def test_first_test_sample_regenerates_under_other_blas_and_simd_levels():
    # the decisions use no BLAS and no NumPy SIMD math: a slower OpenBLAS kernel and NumPy without
    # its AVX2 / FMA3 loops give the same bits (this CPU has no AVX-512: SkylakeX cannot be tried)
    _regenerate(1, OPENBLAS_CORETYPE="Nehalem", NPY_DISABLE_CPU_FEATURES="X86_V3")


@pytest.mark.slow
@pytest.mark.parametrize("env", [{}, {"OPENBLAS_CORETYPE": "Haswell"}, {"OPENBLAS_CORETYPE": "Sandybridge"},
                                 {"NUMBA_CPU_NAME": "generic", "NUMBA_CACHE_DIR": "/tmp/fapl-numba-generic"}])
def test_first_24_shipped_test_samples_regenerate_bit_for_bit(env):
    _regenerate(24, **env)
