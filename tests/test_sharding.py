"""fapl_jax.sharding: seeds and samples over 2 host devices give the results of 1 device."""

import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from fapl_jax import sharding

ROOT = Path(__file__).resolve().parents[1]


def _start_case(tmp_path, devices: int) -> tuple[subprocess.Popen, Path]:
    flags = [f for f in os.environ.get("XLA_FLAGS", "").split() if "device_count" not in f]
    env = dict(os.environ, JAX_PLATFORMS="cpu",
               XLA_FLAGS=" ".join(flags + [f"--xla_force_host_platform_device_count={devices}"]))
    out = tmp_path / f"case{devices}.npz"
    proc = subprocess.Popen([sys.executable, str(ROOT / "tests" / "sharding_case.py"), str(out)],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=ROOT)
    return proc, out


def _run_cases(tmp_path, *device_counts: int) -> list[dict]:
    """sharding_case.py once per device count, the processes side by side (each is mostly
    single-threaded compiles): its arrays per run."""
    started = [_start_case(tmp_path, d) for d in device_counts]
    results = []
    for proc, out in started:
        _, stderr = proc.communicate(timeout=900)
        assert proc.returncode == 0, stderr[-3000:]
        with np.load(out) as z:
            results.append({k: z[k] for k in z.files})
    return results


# Heads whose trained parameters are bit-identical on 1 and 2 devices. The others differ by
# rounding (1e-8 on weights of size 0.3; up to 4e-4 on biases the output is invariant to, e.g.
# before a softmax, which only rounding moves): XLA compiles a device's batch of one seed with
# other dot/reduction kernels than a batch of two. Their evaluations are still bit-identical.
EXACT_PARAMS = {"classification-fmp2"}


def test_two_host_devices_give_identical_training_and_evaluation(tmp_path):
    one, two = _run_cases(tmp_path, 1, 2)
    placed = {k: int(v) for k, v in two.items() if k.startswith("devices:")}     # resumed state too
    assert placed and all(v == 2 for v in placed.values()), placed        # really laid out on 2
    assert all(int(v) == 1 for k, v in one.items() if k.startswith("devices:"))
    for r in (one, two):                                                   # stop + resume: bit for bit
        resumed = [k for k in r if k.startswith("resumed:")]
        params = [k for k in r if k.startswith("classification-fmp2[0]")]
        assert sorted(k.removeprefix("resumed:") for k in resumed) == sorted(params) and params
        assert [k for k in resumed if r[k].tobytes() != r[k.removeprefix("resumed:")].tobytes()] == []
    keys = [k for k in one if not k.startswith(("devices:", "resumed:"))]
    assert sorted(keys) == sorted(k for k in two if not k.startswith(("devices:", "resumed:")))
    tasks = {k.split("[")[0] for k in keys}
    assert tasks == {"classification-fmp2", "reorientation-fmp1", "reorientation-fmp2", "localization-fmp1"}
    rollouts = [k for k in keys if k.split("[", 1)[1].startswith("2]")]   # (params, history, rollouts)
    assert len(rollouts) == 4 * 3 * 4                                     # tasks x methods x fields
    assert [k for k in rollouts if one[k].tobytes() != two[k].tobytes()] == []   # tsr, tns, 100/pc exact
    for k in set(keys) - set(rollouts):
        if k.split("[")[0] in EXACT_PARAMS:
            assert one[k].dtype == two[k].dtype and one[k].tobytes() == two[k].tobytes(), k
        else:
            np.testing.assert_allclose(one[k], two[k], rtol=1e-4, atol=1e-3, err_msg=k)


def test_mesh_uses_the_most_devices_that_divide_the_axis():
    devs = ["a", "b", "c", "d"]
    assert sharding.mesh_for(8, devs).size == 4
    assert sharding.mesh_for(6, devs).size == 3
    assert sharding.mesh_for(5, devs) is None                           # prime: one device
    assert sharding.mesh_for(3, devs[:2]) is None


def test_one_device_leaves_inputs_alone():
    x = {"a": np.arange(4.0)}
    if len(jax.devices()) == 1:
        assert sharding.mesh_for(4) is None
    assert sharding.shard(x, None) is x and sharding.replicate(x, None) is x
